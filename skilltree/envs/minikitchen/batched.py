"""`BatchedMiniKitchen`: N MiniKitchen episodes stepped together with array operations.

The rules it implements are those of `skilltree.envs.minikitchen.world`; this is the simulator
every stage runs (the RL path), so one step of N episodes is a handful of NumPy operations.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from skilltree.envs.minikitchen.world import (
    ACT_DIM,
    FEATURE_NAMES,
    GRIP_RATE,
    IS_ROT,
    K_VEL,
    KETTLE,
    LIGHT_CONTACT,
    LIGHT_HALF_WIDTH,
    LIGHT_MAX,
    LIGHT_X0,
    LIGHT_Y,
    MAX_EPISODE_STEPS,
    OBS_DIM,
    Q_KETTLE_X,
    Q_KETTLE_Y,
    Q_LIGHT,
    Q_SLIDE,
    ROT_COL,
    ROT_MAX,
    ROT_PHI0,
    ROT_PIVOT,
    ROT_RADIUS,
    ROT_SIGN,
    SLIDE,
    SLIDE_MAX,
    SLIDE_X0,
    SLIDE_Y,
    SUBTASKS,
    VMAX,
    grasp_candidate,
    handle_positions,
    holding_from_observation,
    sample_start_observations,
    subtask_conditions,
)
from skilltree.envs.tasks import OrderedTaskTracker, env_mask
from skilltree.subtasks import MKBL


def _clip(x, lo, hi):
    """np.clip without its dispatch overhead (a large share of a small batch's step time)."""
    return np.minimum(np.maximum(x, lo), hi)


def _wrap(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2 * np.pi) - np.pi


class BatchedMiniKitchen:
    """N independent MiniKitchen episodes stepped together with array operations (the RL path).

    There is no auto-reset: call `reset(mask=...)` for the episodes that ended.
    """

    STATE_KEYS = ("gripper_pos", "gripper_vel", "grip", "objects", "held", "elapsed")

    def __init__(
        self,
        num_envs: int,
        tasks: Sequence[str] = MKBL,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        seed: int | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.obs_dim = OBS_DIM
        self.act_dim = ACT_DIM
        self.feature_names = FEATURE_NAMES
        self.subtasks = SUBTASKS
        self.tasks = tuple(tasks)
        self.max_episode_steps = int(max_episode_steps)
        self.tracker = OrderedTaskTracker(SUBTASKS, self.tasks, self.num_envs)
        self._rng = np.random.default_rng(seed)
        n = self.num_envs
        self._rows = np.arange(n)
        self.p = np.zeros((n, 2))
        self.v = np.zeros((n, 2))
        self.g = np.zeros(n)
        self.q = np.zeros((n, 8))
        self.held = np.full(n, -1, dtype=np.int64)
        self.elapsed = np.zeros(n, dtype=np.int64)
        self.reset_to_observations(sample_start_observations(self._rng, n))

    # ---- state ---------------------------------------------------------------------------
    def observations(self) -> np.ndarray:
        """(N, obs_dim) float32 observations of the current state (a fresh array)."""
        obs = np.concatenate([self.p, self.v, self.g[:, None], self.q], axis=1)
        return obs.astype(np.float32)

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        """Start new episodes (all, or where `mask` is True); return all observations.

        `seed` re-seeds the reset generator first; rows are drawn in env order from it.
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        mask = self._mask(mask)
        obs = self.observations()
        obs[mask] = sample_start_observations(self._rng, int(mask.sum()))
        return self.reset_to_observations(obs, mask)

    def reset_to_observations(self, obs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Recreate the states that observations (N, obs_dim) describe, with elapsed 0 and fresh
        task bookkeeping (all rows, or where `mask` is True); return all observations.

        Whether something is held is recovered from the observation (nothing, for any first
        observation of an episode, whose grip is open). A subtask whose condition already holds
        in `obs` completes at the first step.
        """
        obs = np.asarray(obs)
        if obs.shape != (self.num_envs, OBS_DIM):
            raise ValueError(f"obs must have shape {(self.num_envs, OBS_DIM)}, got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("obs must be finite")
        mask = self._mask(mask)
        src = obs[mask].astype(np.float64)
        self.p[mask] = src[:, 0:2]
        self.v[mask] = src[:, 2:4]
        self.g[mask] = src[:, 4]
        self.q[mask] = src[:, 5:]
        self.held[mask] = holding_from_observation(src)
        self.elapsed[mask] = 0
        self.tracker.reset(mask)
        return self.observations()

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the full simulator and task state (for exact restoration)."""
        state = {
            "gripper_pos": self.p.copy(),
            "gripper_vel": self.v.copy(),
            "grip": self.g.copy(),
            "objects": self.q.copy(),
            "held": self.held.copy(),
            "elapsed": self.elapsed.copy(),
        }
        state.update(self.tracker.get_state())
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `get_state` result (shapes must match this batch)."""
        arrays = (self.p, self.v, self.g, self.q, self.held, self.elapsed)
        for key, current in zip(self.STATE_KEYS, arrays, strict=True):
            value = np.asarray(state[key], dtype=current.dtype)
            if value.shape != current.shape:
                raise ValueError(f"state[{key!r}]: shape {value.shape}, expected {current.shape}")
            current[...] = value
        self.tracker.set_state(state)

    def _mask(self, mask: np.ndarray | None) -> np.ndarray:
        return env_mask(mask, self.num_envs)

    # ---- dynamics ------------------------------------------------------------------------
    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every episode one step; see `world` for the rules."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, ACT_DIM):
            raise ValueError(f"actions must have shape {(self.num_envs, ACT_DIM)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        a = _clip(a, -1.0, 1.0)
        rows, q = self._rows, self.q

        # Grip: opening releases whatever is held.
        self.g += GRIP_RATE * ((a[:, 2] > 0) - self.g)
        closed = self.g > 0.5
        held = np.where(closed, self.held, -1)

        # Intended motion.
        self.v += K_VEL * (a[:, :2] * VMAX - self.v)
        p_old = self.p
        new_p = _clip(p_old + self.v, 0.0, 1.0)

        # Held rotating joint: project the intended position onto the arc, clamp at the limits.
        h = np.maximum(held, 0)
        on_arc = (held >= 0) & IS_ROT[h]
        col = ROT_COL[h]
        angle = q[rows, col]
        d = new_p - ROT_PIVOT[h]
        raw = ROT_SIGN[h] * (np.arctan2(d[:, 1], d[:, 0]) - ROT_PHI0[h])
        new_angle = _clip(angle + _wrap(raw - angle), 0.0, ROT_MAX[h])
        phi = ROT_PHI0[h] + ROT_SIGN[h] * new_angle
        arc_p = ROT_PIVOT[h] + ROT_RADIUS[h][:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
        q[rows, col] = np.where(on_arc, new_angle, angle)
        new_p = np.where(on_arc[:, None], arc_p, new_p)

        # Held slide cabinet: straight track along +x.
        on_track = held == SLIDE
        slide = _clip(new_p[:, 0] - SLIDE_X0, 0.0, SLIDE_MAX)
        q[:, Q_SLIDE] = np.where(on_track, slide, q[:, Q_SLIDE])
        new_p[on_track, 0] = SLIDE_X0 + slide[on_track]
        new_p[on_track, 1] = SLIDE_Y

        # Light lever: pushed sideways by a closed free gripper (or one carrying the kettle).
        free = closed & ~(on_arc | on_track)
        knob = LIGHT_X0 - q[:, Q_LIGHT]
        gx = new_p[:, 0]
        in_band = np.abs(new_p[:, 1] - LIGHT_Y) < LIGHT_HALF_WIDTH
        push = free & in_band & (p_old[:, 0] >= knob + LIGHT_CONTACT - 1e-9)
        push &= gx < knob + LIGHT_CONTACT
        pull = free & in_band & (p_old[:, 0] <= knob - LIGHT_CONTACT + 1e-9)
        pull &= gx > knob - LIGHT_CONTACT
        lo = LIGHT_X0 - LIGHT_MAX
        new_knob = np.where(push, _clip(gx - LIGHT_CONTACT, lo, LIGHT_X0), knob)
        new_knob = np.where(pull, _clip(gx + LIGHT_CONTACT, lo, LIGHT_X0), new_knob)
        gx = np.where(push, np.maximum(gx, new_knob + LIGHT_CONTACT), gx)
        gx = np.where(pull, np.minimum(gx, new_knob - LIGHT_CONTACT), gx)
        new_p[:, 0] = gx
        q[:, Q_LIGHT] = np.where(push | pull, LIGHT_X0 - new_knob, q[:, Q_LIGHT])

        # Carried kettle follows the gripper.
        carried = held == KETTLE
        q[carried, Q_KETTLE_X : Q_KETTLE_Y + 1] = new_p[carried]

        self.v = _clip(new_p - p_old, -VMAX, VMAX)
        self.p = new_p

        # Sticky grasp: a closed, empty gripper takes the nearest unblocked handle in reach.
        try_grasp = closed & (held < 0)
        if try_grasp.any():
            grab = np.where(try_grasp, grasp_candidate(new_p, q), -1)
            got = grab >= 0
            if got.any():
                handles = handle_positions(q[got])
                self.p[got] = handles[np.arange(int(got.sum())), grab[got]]
                self.v[got] = 0.0
                held = np.where(got, grab, held)
        self.held = held

        reward, _ = self.tracker.update(subtask_conditions(q, held))
        self.elapsed += 1
        terminated = self.tracker.all_done.copy()
        truncated = self.elapsed >= self.max_episode_steps
        info = {
            "num_completed": self.tracker.progress.copy(),
            "subtask_done": self.tracker.subtask_done.copy(),
            "completed_in_order": self.tracker.completed_in_order.copy(),
            "out_of_order": self.tracker.out_of_order.copy(),
            "elapsed": self.elapsed.copy(),
            "held": held.copy(),
        }
        return self.observations(), reward, terminated, truncated, info
