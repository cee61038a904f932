"""Scripted MiniKitchen experts: `SubtaskExpert` completes one subtask from any feasible state.

An expert reads only observations: what is held is recovered with `holding_from_observation`, so
it works from any reachable state. Its script (phases): open the grip if closed ("release"), move
to a waypoint near the handle ("approach"), settle on the handle ("reach"), close the grip
("grasp"), move the handle along its path to a target between the goal threshold and the joint
limit ("move"), open the grip ("letgo"), back off ("retreat"). The light switch uses the same
phases with a fist instead of a grasp: settle just +x of the lever knob (an open gripper passes
through the lever, so the way there does not matter), close, push toward -x, open, back off to +x.
Velocity commands invert the gripper's inertia (deadbeat control toward a capped P-controller
velocity) and get Gaussian noise. Phases can go back (a failed grasp re-approaches).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skilltree.envs.minikitchen import world as mk

PHASES: tuple[str, ...] = (
    "release",
    "approach",
    "reach",
    "grasp",
    "move",
    "letgo",
    "retreat",
    "done",
)
"""Expert phases; `SubtaskExpert.phase_id` indexes this tuple (-1 is used for idle steps)."""
DEFAULT_NOISE = 0.3
"""Default std of the Gaussian noise added to the expert's x/y action."""


@dataclass(frozen=True)
class ExpertStyle:
    """How one trajectory's expert moves; sampled per trajectory for varied demonstrations."""

    speed: float = 0.9
    """Cruise speed as a fraction of the gripper's maximum speed."""
    gain: float = 0.65
    """Proportional gain (per step) from position error to commanded velocity."""
    noise: float = DEFAULT_NOISE
    """Std of Gaussian noise on the x/y action components."""
    approach_offset: float = 0.04
    """Distance of the pre-grasp waypoint from the handle (its direction is random per subtask)."""
    overshoot: float = 0.4
    """Where to stop on the path: 0 = just past the goal threshold, 1 = at the joint limit."""
    grasp_wait: int = 0
    """Extra steps to hold still after the grasp closes."""
    retreat_steps: int = 2
    """Steps of backing off after release."""
    retreat_distance: float = 0.04
    """How far to back off."""

    @classmethod
    def sample(cls, rng: np.random.Generator, noise: float = DEFAULT_NOISE) -> ExpertStyle:
        """A random style; `noise` scales the per-trajectory noise (x U[0.5, 1.5])."""
        return cls(
            speed=float(rng.uniform(0.8, 1.0)),
            gain=float(rng.uniform(0.5, 0.8)),
            noise=float(noise * rng.uniform(0.5, 1.5)),
            approach_offset=float(rng.uniform(0.0, 0.05)),
            overshoot=float(rng.uniform(0.1, 0.7)),
            grasp_wait=int(rng.integers(0, 2)),
            retreat_steps=int(rng.integers(1, 5)),
            retreat_distance=float(rng.uniform(0.02, 0.06)),
        )


def _as_observation(state_or_obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
    """(N, D) float64 observations from observations or a `BatchedMiniKitchen.get_state()`."""
    if isinstance(state_or_obs, dict):
        s = state_or_obs
        return np.concatenate(
            [s["gripper_pos"], s["gripper_vel"], np.asarray(s["grip"])[:, None], s["objects"]],
            axis=1,
        )
    obs = np.asarray(state_or_obs, dtype=np.float64)
    return obs.reshape(1, -1) if obs.ndim == 1 else obs


def feasible(state_or_obs: np.ndarray | dict[str, np.ndarray], subtask: str) -> bool | np.ndarray:
    """Whether `subtask` can be completed from this state: its goal does not hold yet and it is not
    blocked (burner knob under the kettle; slide cabinet behind the open hinge door).

    One observation gives a bool; (N, D) observations or a batched state give an (N,) array.
    """
    single = not isinstance(state_or_obs, dict) and np.asarray(state_or_obs).ndim == 1
    obs = _as_observation(state_or_obs)
    i = mk.SUBTASKS.index(subtask)
    q = obs[:, 5:]
    ok = ~mk.subtask_conditions(q, mk.holding_from_observation(obs))[:, i]
    if i != mk.LIGHT:  # the lever is never grasped, so its "blocked" flag does not apply
        ok &= ~mk.blocked_mask(q)[:, i]
    return bool(ok[0]) if single else ok


class SubtaskExpert:
    """A noisy scripted controller that completes one subtask from any feasible state."""

    def __init__(
        self,
        subtask: str,
        rng: np.random.Generator,
        style: ExpertStyle | None = None,
        max_steps: int = 150,
    ) -> None:
        self.subtask = subtask
        self.index = mk.SUBTASKS.index(subtask)
        self.rng = rng
        self.style = style if style is not None else ExpertStyle()
        self.max_steps = int(max_steps)
        direction = rng.uniform(0.0, 2 * np.pi)
        unit = np.array([np.cos(direction), np.sin(direction)])
        self._offset = self.style.approach_offset * unit
        if self.index == mk.LIGHT:  # approach the push point from the +x side
            self._offset = np.abs(self._offset)
        if self.index == mk.KETTLE:
            self._goal = mk.KETTLE_GOAL + rng.uniform(0, 0.02) * unit
        else:
            th, lim = mk.GOAL_THRESHOLD[self.index], mk.JOINT_MAX[self.index]
            self._goal = th + (0.04 + 0.92 * self.style.overshoot) * (lim - th)
        self.phase = "release"
        self.steps = 0
        self.gave_up = False
        self._counter = 0
        self._retreat_target = np.zeros(2)
        self._best = -np.inf
        self._stall = 0

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def phase_id(self) -> int:
        return PHASES.index(self.phase)

    # ---- control helpers -----------------------------------------------------------------
    def _drive(self, p: np.ndarray, v: np.ndarray, target: np.ndarray) -> np.ndarray:
        """x/y action that makes the next velocity a capped P-control step toward `target`
        (inverting the gripper's inertia), plus noise."""
        vd = self.style.gain * (target - p)
        norm = float(np.hypot(*vd))
        cap = self.style.speed * mk.VMAX
        if norm > cap:
            vd *= cap / norm
        a = (vd - (1 - mk.K_VEL) * v) / (mk.K_VEL * mk.VMAX)
        return a + self.rng.normal(0.0, self.style.noise, 2)

    @staticmethod
    def _action(xy: np.ndarray, grip: float) -> np.ndarray:
        return np.clip(np.array([xy[0], xy[1], grip]), -1.0, 1.0).astype(np.float32)

    def _progress(self, obs: np.ndarray) -> float:
        """What the move phase drives up to `self._goal` (minus the distance, for the kettle)."""
        if self.index == mk.KETTLE:
            return -float(np.hypot(*(obs[6:8] - self._goal)))
        return float(obs[5 + _Q_COLUMN[self.index]])

    def _contact_point(self, obs: np.ndarray, handles: np.ndarray) -> np.ndarray:
        """Where the gripper closes: the handle, or for the light just +x of the lever knob."""
        if self.index == mk.LIGHT:
            return np.array([mk.LIGHT_X0 - obs[5 + mk.Q_LIGHT] + 0.04, mk.LIGHT_Y])
        return handles[self.index]

    def _engaged(self, obs: np.ndarray, holding: int) -> bool:
        """Grip closed on the handle (for the light: a closed, empty fist at the lever's row)."""
        if self.index == mk.LIGHT:
            return obs[4] > 0.5 and holding < 0 and abs(obs[1] - mk.LIGHT_Y) < 0.02
        return holding == self.index

    # ---- the script ----------------------------------------------------------------------
    def act(
        self, obs: np.ndarray, holding: int | None = None, handles: np.ndarray | None = None
    ) -> np.ndarray:
        """Action (3,) float32 for observation (D,); advances `phase`.

        `holding` (`holding_from_observation`) and `handles` ((7, 2) `handle_positions`) may be
        passed precomputed for a whole batch; they are derived from `obs` otherwise.
        """
        obs = np.asarray(obs, dtype=np.float64)
        self.steps += 1
        if self.steps > self.max_steps and self.phase != "done":
            self.gave_up = True
            self.phase = "done"
        if self.phase == "done":
            return self._action(np.zeros(2), -1.0)
        p, v, g = obs[:2], obs[2:4], obs[4]
        if holding is None:
            holding = int(mk.holding_from_observation(obs[None])[0])
        if handles is None:
            handles = mk.handle_positions(obs[None, 5:])[0]
        engaged = self._engaged(obs, holding)
        contact = self._contact_point(obs, handles)
        stop = self._drive(p, v, p)

        if self.phase in ("release", "approach", "reach"):
            if engaged and self.index != mk.LIGHT:
                self.phase = "move"
                self._best, self._stall = self._progress(obs), 0
            elif g > 0.5:
                self.phase = "release"
        if self.phase == "release":
            if g > 0.5:
                return self._action(stop, -1.0)
            self.phase = "approach"
        if self.phase == "approach":
            waypoint = contact + self._offset
            if np.hypot(*(p - waypoint)) < 0.015 or np.hypot(*(p - contact)) < 0.03:
                self.phase = "reach"
            else:
                return self._action(self._drive(p, v, waypoint), -1.0)
        if self.phase == "reach":
            if np.hypot(*(p - contact)) < 0.01 and np.hypot(*v) < 0.006:
                self.phase = "grasp"
                self._counter = 0
            else:
                return self._action(self._drive(p, v, contact), -1.0)
        if self.phase == "grasp":
            if g <= 0.5:
                return self._action(self._drive(p, v, contact), 1.0)
            if not engaged:  # closed on nothing or on something else: open and retry
                self.phase = "release"
                return self._action(stop, -1.0)
            if self._counter < self.style.grasp_wait:
                self._counter += 1
                return self._action(stop, 1.0)
            self.phase = "move"
            self._best, self._stall = self._progress(obs), 0
        if self.phase == "move":
            if not engaged:  # lost it (rare): start over
                self.phase = "release" if g > 0.5 else "approach"
                return self._action(stop, -1.0)
            action = self._move(obs, p, v)
            if action is not None:
                return action
            self.phase = "letgo"
        if self.phase == "letgo":
            if g > 0.5:
                return self._action(stop, -1.0)
            if not mk.subtask_conditions(obs[None, 5:], np.array([holding]))[0, self.index]:
                self.phase = "approach"  # released short of the goal: try again
                return self._action(stop, -1.0)
            angle = self.rng.uniform(0, 2 * np.pi)
            direction = np.array([np.cos(angle), np.sin(angle)])
            if self.index == mk.LIGHT:  # back off to the +x side, never through the lever
                direction = np.abs(direction)
            target = p + self.style.retreat_distance * direction
            self._retreat_target = np.clip(target, 0.02, 0.98)
            self._counter = 0
            self.phase = "retreat"
        # retreat
        self._counter += 1
        if self._counter >= self.style.retreat_steps:
            self.phase = "done"
        return self._action(self._drive(p, v, self._retreat_target), -1.0)

    def _move(self, obs: np.ndarray, p: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """Drive the engaged handle along its path; None once the target is reached."""
        value = self._progress(obs)
        if value > self._best + 1e-4:
            self._best, self._stall = value, 0
        else:
            self._stall += 1
        i = self.index
        if i == mk.KETTLE:
            if (np.hypot(*(p - self._goal)) < 0.006 and np.hypot(*v) < 0.004) or self._stall > 8:
                return None
            return self._action(self._drive(p, v, self._goal), 1.0)
        if value >= self._goal - 0.005 or self._stall > 8:
            return None
        if i == mk.LIGHT:
            ahead = np.array([mk.LIGHT_X0 - self._goal + mk.LIGHT_CONTACT - 0.02, mk.LIGHT_Y])
        else:
            q = obs[None, 5:].copy()
            lead = {mk.SLIDE: 0.06, mk.MICROWAVE: 0.25, mk.HINGE: 0.25}.get(i, 0.6)
            q[0, _Q_COLUMN[i]] = min(value + lead, self._goal)
            ahead = mk.handle_positions(q)[0, i]
        return self._action(self._drive(p, v, ahead), 1.0)


_Q_COLUMN = (
    mk.Q_MICROWAVE,
    mk.Q_KETTLE_X,
    mk.Q_BOTTOM,
    mk.Q_TOP,
    mk.Q_LIGHT,
    mk.Q_SLIDE,
    mk.Q_HINGE,
)
"""Object-state column of each subtask's joint (kettle: its x, unused)."""
