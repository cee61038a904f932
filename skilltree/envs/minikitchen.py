"""MiniKitchen: a small, fast, pure-NumPy analogue of Franka Kitchen.

Why it exists: the whole SkillTree pipeline (skills, tree policy, distillation) must run in minutes
on two CPU cores and in CI, on a problem that keeps what makes the paper's benchmark hard: a long
horizon (280 steps), a sparse ordered reward, continuous actions, subtasks that each need a
multi-step motion (reach, grasp, move along a path, release), an observation with the gripper and
all object states, and physical order dependencies.

World (top-down, workspace [0, 1]^2, y up). A point gripper with velocity control and inertia::

    a = clip(action, -1, 1);  v <- v + K (a[:2] VMAX - v);  p <- clip(p + v, 0, 1)
    g <- g + GRIP_RATE (1[a[2] > 0] - g);  the grip is "closed" when g > 0.5 (2 steps to close)

Seven appliances with Kitchen's names. Every grasped handle is a point; grasping is sticky:
whenever the grip is closed, nothing is held, and an unblocked handle lies within GRASP_RADIUS of
the gripper, the nearest one is grasped and the gripper snaps onto it (velocity zeroed). Opening the
grip releases. While held, the handle follows the gripper's intended position projected onto the
appliance's path (an arc about a pivot, or a straight track, clamped at the joint limits) and the
gripper is pulled onto the handle, so a held handle and the gripper coincide. Because of this, what
is held is a function of the observation (`holding_from_observation`), and the observation is the
full physical state.

- microwave: door handle on an arc of radius 0.22 about the hinge (0.05, 0.80), closed at angle 0
  (handle (0.27, 0.80)), opening clockwise (toward -y) up to 1.5 rad; done: angle > 0.8.
- kettle: carried (it follows the gripper while held); done: released within 0.05 of the goal
  spot (0.62, 0.58). It starts near (0.45, 0.33), on the bottom burner.
- bottom burner / top burner: knob handles on a small arm (radius 0.05) about the knob centres
  (0.45, 0.30) / (0.62, 0.30), pointing -y at angle 0, twisted counter-clockwise up to 2.0 rad;
  done: angle > 1.2.
- light switch: a lever knob at (0.42 - pos, 0.60) that is pushed by a closed gripper (a fist),
  never grasped; an open gripper's fingers pass around it. A closed, free gripper (or one carrying
  the kettle) within 0.03 of the lever's y that crosses x = knob + 0.02 coming from the +x side
  pushes it toward -x (pos up to 0.15); one crossing x = knob - 0.02 from the -x side pushes it
  back; at a travel limit the lever stops the gripper in x. Done: pos > 0.10.
- slide cabinet: handle on a straight track (0.40 + pos, 0.85), pos in [0, 0.25] along +x;
  done: pos > 0.18.
- hinge cabinet: door handle on an arc of radius 0.22 about the hinge (0.98, 0.85), closed at
  (0.76, 0.85), opening toward -y up to 1.6 rad; done: angle > 0.9.

Order dependencies (both consistent with the paper's MKBL and MLSH sequences):

1. a burner knob cannot be grasped while the kettle's centre is within 0.10 of the knob's centre:
   at its start the kettle covers the bottom-burner knob, so the kettle must be moved first;
2. the slide cabinet cannot be grasped while the hinge-cabinet door is open more than 0.3 rad
   (the open door stands in front of the slide door's track): slide first, then hinge.

Reset randomises only quantities that appear in the observation (gripper start, kettle start,
small initial joint offsets), rounded to float32, so the first observation determines the state
exactly and `BatchedMiniKitchen.reset_to_observations` recreates it.

Tasks are ordered subtask lists (`tasks`, any order of any subset; () is play: reward 0, never
terminates). Completion events, in-order reward and termination: `skilltree.envs.tasks`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from skilltree.envs.tasks import KITCHEN_SUBTASKS, MKBL, MLSH, OrderedTaskTracker  # noqa: F401 (re-exported)

SUBTASKS: tuple[str, ...] = KITCHEN_SUBTASKS

FEATURE_NAMES: tuple[str, ...] = (
    "gripper_x",
    "gripper_y",
    "gripper_vx",
    "gripper_vy",
    "gripper_grip",
    "microwave_angle",
    "kettle_x",
    "kettle_y",
    "bottom_burner_angle",
    "top_burner_angle",
    "light_switch_pos",
    "slide_cabinet_pos",
    "hinge_cabinet_angle",
)
"""Observation layout. Columns 5: are the object states `q` (one per subtask, kettle has two)."""
OBS_DIM = len(FEATURE_NAMES)
ACT_DIM = 3
MAX_EPISODE_STEPS = 280

# Subtask indices.
MICROWAVE, KETTLE, BOTTOM, TOP, LIGHT, SLIDE, HINGE = range(7)
# Object-state columns (q = obs[:, 5:]).
Q_MICROWAVE, Q_KETTLE_X, Q_KETTLE_Y, Q_BOTTOM, Q_TOP, Q_LIGHT, Q_SLIDE, Q_HINGE = range(8)

# Gripper dynamics.
K_VEL = 0.5
VMAX = 0.02
GRIP_RATE = 0.5
GRASP_RADIUS = 0.035

# Rotating joints, indexed by subtask (rows for kettle, light, slide are unused placeholders).
# handle = pivot + radius * (cos(phi0 + sign * angle), sin(phi0 + sign * angle)), angle in [0, max].
ROT_PIVOT = np.array(
    [[0.05, 0.80], [0, 0], [0.45, 0.30], [0.62, 0.30], [0, 0], [0, 0], [0.98, 0.85]]
)
ROT_RADIUS = np.array([0.22, 1.0, 0.05, 0.05, 1.0, 1.0, 0.22])
ROT_PHI0 = np.array([0.0, 0.0, -np.pi / 2, -np.pi / 2, 0.0, 0.0, np.pi])
ROT_SIGN = np.array([-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
ROT_MAX = np.array([1.5, 1.0, 2.0, 2.0, 1.0, 1.0, 1.6])
ROT_COL = np.array([Q_MICROWAVE, 0, Q_BOTTOM, Q_TOP, 0, 0, Q_HINGE])
IS_ROT = np.array([True, False, True, True, False, False, True])
GRASPABLE = np.array([True, True, True, True, False, True, True])

KETTLE_START = np.array([0.45, 0.33])
KETTLE_GOAL = np.array([0.62, 0.58])
KETTLE_GOAL_RADIUS = 0.05
KETTLE_BLOCK_RADIUS = 0.10
LIGHT_X0, LIGHT_Y, LIGHT_MAX = 0.42, 0.60, 0.15
LIGHT_HALF_WIDTH, LIGHT_CONTACT = 0.03, 0.02
SLIDE_X0, SLIDE_Y, SLIDE_MAX = 0.40, 0.85, 0.25
HINGE_BLOCKS_SLIDE = 0.3

GOAL_THRESHOLD = np.array([0.8, np.nan, 1.2, 1.2, 0.10, 0.18, 0.9])
"""Per-subtask done threshold on its joint (the kettle uses KETTLE_GOAL_RADIUS instead)."""
JOINT_MAX = np.array([1.5, np.nan, 2.0, 2.0, LIGHT_MAX, SLIDE_MAX, 1.6])
"""Per-subtask joint limit (for experts aiming between the threshold and the limit)."""

OBS_LOW = np.array([0, 0, -VMAX, -VMAX, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float32)
OBS_HIGH = np.array(
    [1, 1, VMAX, VMAX, 1, 1.5, 1, 1, 2.0, 2.0, LIGHT_MAX, SLIDE_MAX, 1.6], dtype=np.float32
)

# Reset distribution: low + U[0,1) * span for (gripper x, y, kettle x, y, 5 joints).
_START_LOW = np.array([0.40, 0.40, 0.435, 0.315, 0.0, 0.0, 0.0, 0.0, 0.0])
_START_SPAN = np.array([0.20, 0.12, 0.03, 0.03, 0.05, 0.10, 0.10, 0.01, 0.01])
_START_COLS = np.array([0, 1, 6, 7, 5, 8, 9, 10, 11])  # where each draw lands (hinge below)


def _clip(x, lo, hi):
    """np.clip without its dispatch overhead (a large share of a small batch's step time)."""
    return np.minimum(np.maximum(x, lo), hi)


def _wrap(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2 * np.pi) - np.pi


def sample_start_observations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, OBS_DIM) float32 start observations; row i uses the rng's i-th block of 10 draws."""
    u = rng.random((n, 10))
    obs = np.zeros((n, OBS_DIM))
    obs[:, _START_COLS] = _START_LOW + u[:, :9] * _START_SPAN
    obs[:, 12] = 0.05 * u[:, 9]
    return obs.astype(np.float32)


def handle_positions(q: np.ndarray) -> np.ndarray:
    """(N, 7, 2) handle positions from object states q (N, 8); light = its lever knob."""
    n = q.shape[0]
    out = np.empty((n, 7, 2))
    angle = q[:, ROT_COL]  # (N, 7), meaningful on rotating joints
    phi = ROT_PHI0 + ROT_SIGN * angle
    out[:, :, 0] = ROT_PIVOT[:, 0] + ROT_RADIUS * np.cos(phi)
    out[:, :, 1] = ROT_PIVOT[:, 1] + ROT_RADIUS * np.sin(phi)
    out[:, KETTLE] = q[:, Q_KETTLE_X : Q_KETTLE_Y + 1]
    out[:, LIGHT, 0] = LIGHT_X0 - q[:, Q_LIGHT]
    out[:, LIGHT, 1] = LIGHT_Y
    out[:, SLIDE, 0] = SLIDE_X0 + q[:, Q_SLIDE]
    out[:, SLIDE, 1] = SLIDE_Y
    return out


def blocked_mask(q: np.ndarray) -> np.ndarray:
    """(N, 7) True where a handle cannot be grasped now (order rules 1 and 2; the light lever)."""
    kettle = q[:, Q_KETTLE_X : Q_KETTLE_Y + 1]
    out = np.zeros((q.shape[0], 7), dtype=bool)
    out[:, BOTTOM] = np.hypot(*(kettle - ROT_PIVOT[BOTTOM]).T) < KETTLE_BLOCK_RADIUS
    out[:, TOP] = np.hypot(*(kettle - ROT_PIVOT[TOP]).T) < KETTLE_BLOCK_RADIUS
    out[:, SLIDE] = q[:, Q_HINGE] > HINGE_BLOCKS_SLIDE
    out[:, LIGHT] = True
    return out


def _grasp_candidate(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N,) index of the nearest unblocked handle within GRASP_RADIUS of p, or -1."""
    d = np.hypot(*(handle_positions(q) - p[:, None, :]).transpose(2, 0, 1))
    d[blocked_mask(q)] = np.inf
    nearest = np.argmin(d, axis=1)
    ok = d[np.arange(len(p)), nearest] < GRASP_RADIUS
    return np.where(ok, nearest, -1)


def holding_from_observation(obs: np.ndarray) -> np.ndarray:
    """(N,) index of the held subtask object (-1 for none), recovered from observations (N, D).

    It equals the simulator's own record: a held handle coincides with the gripper, and a closed
    grip with an unblocked handle in reach would already have grasped it.
    """
    obs = np.asarray(obs, dtype=np.float64)
    closed = obs[:, 4] > 0.5
    return np.where(closed, _grasp_candidate(obs[:, :2], obs[:, 5:]), -1)


def subtask_conditions(q: np.ndarray, held: np.ndarray) -> np.ndarray:
    """(N, 7) bool: which subtask goal conditions hold (Kitchen's ||q - goal|| < eps analogue)."""
    cond = q[:, ROT_COL] > GOAL_THRESHOLD  # fills microwave, burners, hinge (others overwritten)
    kettle = q[:, Q_KETTLE_X : Q_KETTLE_Y + 1]
    cond[:, KETTLE] = (held != KETTLE) & (np.hypot(*(kettle - KETTLE_GOAL).T) < KETTLE_GOAL_RADIUS)
    cond[:, LIGHT] = q[:, Q_LIGHT] > GOAL_THRESHOLD[LIGHT]
    cond[:, SLIDE] = q[:, Q_SLIDE] > GOAL_THRESHOLD[SLIDE]
    return cond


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
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape ({self.num_envs},), got {mask.shape}")
        return mask

    # ---- dynamics ------------------------------------------------------------------------
    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every episode one step; see the module docstring for the rules."""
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
            grab = np.where(try_grasp, _grasp_candidate(new_p, q), -1)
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


# ---- rendering ---------------------------------------------------------------------------
_BG = np.array([235, 232, 222], dtype=np.uint8)
_COLORS = {
    "todo": np.array([70, 90, 160], dtype=np.uint8),
    "done": np.array([40, 160, 70], dtype=np.uint8),
    "part": np.array([120, 120, 120], dtype=np.uint8),
    "goal": np.array([230, 170, 40], dtype=np.uint8),
    "open": np.array([200, 50, 50], dtype=np.uint8),
    "closed": np.array([40, 40, 40], dtype=np.uint8),
}


def _draw_segment(img: np.ndarray, a: np.ndarray, b: np.ndarray, width: float, color) -> None:
    """Paint points within width/2 of segment ab (world coordinates) onto img."""
    size = img.shape[0]
    lo = np.floor((np.minimum(a, b) - width) * size).astype(int).clip(0, size - 1)
    hi = np.ceil((np.maximum(a, b) + width) * size).astype(int).clip(0, size - 1)
    xs = (np.arange(lo[0], hi[0] + 1) + 0.5) / size
    ys = (np.arange(lo[1], hi[1] + 1) + 0.5) / size
    px, py = np.meshgrid(xs, ys)
    ab = b - a
    t = np.clip(((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / max(float(ab @ ab), 1e-12), 0, 1)
    dist = np.hypot(px - (a[0] + t * ab[0]), py - (a[1] + t * ab[1]))
    rows = size - 1 - np.arange(lo[1], hi[1] + 1)  # image row 0 is the top (y = 1)
    region = img[rows[:, None], np.arange(lo[0], hi[0] + 1)[None, :]]
    region[dist <= width / 2] = color
    img[rows[:, None], np.arange(lo[0], hi[0] + 1)[None, :]] = region


def render_observation(obs: np.ndarray, size: int = 256) -> np.ndarray:
    """A (size, size, 3) uint8 top-down picture of one observation (no plotting library)."""
    obs = np.asarray(obs, dtype=np.float64).reshape(OBS_DIM)
    q = obs[5:][None]
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = _BG
    handles = handle_positions(q)[0]
    done = subtask_conditions(q, np.array([holding_from_observation(obs[None])[0]]))[0]
    state = [_COLORS["done"] if d else _COLORS["todo"] for d in done]
    dot = 0.012
    # Kettle goal ring and the kettle.
    _draw_segment(img, KETTLE_GOAL, KETTLE_GOAL, 2 * KETTLE_GOAL_RADIUS, _COLORS["goal"])
    _draw_segment(img, KETTLE_GOAL, KETTLE_GOAL, 2 * KETTLE_GOAL_RADIUS - 0.01, _BG)
    # Doors (microwave, hinge) and knobs: pivot-to-handle bars.
    for i in (MICROWAVE, HINGE, BOTTOM, TOP):
        width = 0.015 if i in (MICROWAVE, HINGE) else 0.008
        _draw_segment(img, ROT_PIVOT[i], handles[i], width, state[i])
        _draw_segment(img, ROT_PIVOT[i], ROT_PIVOT[i], 0.02, _COLORS["part"])
    # Slide track and door, light lever track.
    slide_end = np.array([SLIDE_X0 + SLIDE_MAX, SLIDE_Y])
    _draw_segment(img, np.array([SLIDE_X0, SLIDE_Y]), slide_end, 0.004, _COLORS["part"])
    _draw_segment(img, handles[SLIDE] - [0.12, 0], handles[SLIDE], 0.015, state[SLIDE])
    light_lo = np.array([LIGHT_X0 - LIGHT_MAX, LIGHT_Y])
    _draw_segment(img, light_lo, np.array([LIGHT_X0, LIGHT_Y]), 0.004, _COLORS["part"])
    _draw_segment(img, handles[LIGHT] - [0, 0.03], handles[LIGHT] + [0, 0.03], 0.012, state[LIGHT])
    _draw_segment(img, handles[KETTLE], handles[KETTLE], 0.06, state[KETTLE])
    for i in (MICROWAVE, BOTTOM, TOP, SLIDE, HINGE):
        _draw_segment(img, handles[i], handles[i], dot, _COLORS["part"])
    grip = _COLORS["closed"] if obs[4] > 0.5 else _COLORS["open"]
    _draw_segment(img, obs[:2], obs[:2], 0.03, grip)
    return img


# ---- Gymnasium environment ---------------------------------------------------------------
class MiniKitchenEnv(gym.Env):
    """One MiniKitchen episode with the Gymnasium API (wraps `BatchedMiniKitchen(1)`).

    It truncates itself at `max_episode_steps`; register it without a TimeLimit.
    `reset(options={"observation": obs})` starts from a given observation instead of a random one.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12}

    def __init__(
        self,
        tasks: Sequence[str] = (),
        max_episode_steps: int = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
        image_size: int = 256,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.core = BatchedMiniKitchen(1, tasks=tuple(tasks), max_episode_steps=max_episode_steps)
        self.tasks = self.core.tasks
        self.subtasks = SUBTASKS
        self.feature_names = FEATURE_NAMES
        self.render_mode = render_mode
        self.image_size = int(image_size)
        self.observation_space = gym.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), dtype=np.float32)
        self._obs = self.core.observations()[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and "observation" in options:
            start = np.asarray(options["observation"], dtype=np.float32).reshape(1, OBS_DIM)
        else:
            start = sample_start_observations(self.np_random, 1)
        self._obs = self.core.reset_to_observations(start)[0]
        return self._obs.copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, _ = self.core.step(
            np.asarray(action, dtype=np.float32).reshape(1, ACT_DIM)
        )
        self._obs = obs[0]
        done = bool(terminated[0]), bool(truncated[0])
        return obs[0].copy(), float(reward[0]), done[0], done[1], self._info()

    def _info(self) -> dict[str, Any]:
        tracker = self.core.tracker
        return {
            "tasks_completed": tracker.completed_names(0),
            "tasks_out_of_order": tracker.out_of_order_names(0),
            "num_completed": int(tracker.progress[0]),
            "subtask_done": {
                name: bool(tracker.subtask_done[0, i]) for i, name in enumerate(SUBTASKS)
            },
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_observation(self._obs, self.image_size)
