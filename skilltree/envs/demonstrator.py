"""Scripted MiniKitchen experts and the task-agnostic "play" data they generate.

Why: the skills are learned from locally generated play trajectories (so a run needs no
download) that, like Kitchen's human "mixed" data, each do 2 to 4 subtasks in varied orders,
speeds and styles, and never the evaluation sequence (MKBL or MLSH) itself.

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

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from skilltree.data.episode import Episode
from skilltree.envs import minikitchen as mk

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
FORBIDDEN_SEQUENCES: tuple[tuple[str, ...], ...] = (mk.MKBL, mk.MLSH)
"""Play data never completes exactly these subtask sequences."""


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


# ---- chains of subtasks (tests, examples) --------------------------------------------------
@dataclass(frozen=True)
class ChainResult:
    """What `run_expert_chain` did, one entry per requested subtask."""

    success: tuple[bool, ...]
    """Whether the subtask's completion event happened while its expert ran."""
    steps: tuple[int, ...]
    """Env steps its expert used (0 when the chain had already ended)."""
    total_reward: float
    terminated: bool
    truncated: bool
    observations: np.ndarray
    """(T + 1, D) observations of the whole chain."""
    actions: np.ndarray
    """(T, 3) actions."""


def run_expert_chain(
    env: mk.BatchedMiniKitchen | mk.MiniKitchenEnv,
    subtasks: Sequence[str],
    rng: np.random.Generator,
    style: ExpertStyle | None = None,
    max_steps_per_subtask: int = 150,
) -> ChainResult:
    """Run one expert per subtask, in order, from the env's current state (a one-env batch or a
    `MiniKitchenEnv`), until the chain ends or the episode terminates / truncates."""
    if isinstance(env, mk.BatchedMiniKitchen):
        if env.num_envs != 1:
            raise ValueError("run_expert_chain needs a BatchedMiniKitchen with num_envs == 1")
        obs = env.observations()[0]
        done = env.tracker.subtask_done[0].copy()

        def step(a: np.ndarray) -> tuple[np.ndarray, float, bool, bool, np.ndarray]:
            o, r, te, tr, info = env.step(a[None])
            return o[0], float(r[0]), bool(te[0]), bool(tr[0]), info["subtask_done"][0]
    else:
        core = env.unwrapped.core
        obs = core.observations()[0]
        done = core.tracker.subtask_done[0].copy()

        def step(a: np.ndarray) -> tuple[np.ndarray, float, bool, bool, np.ndarray]:
            o, r, te, tr, info = env.step(a)
            return o, r, te, tr, np.array([info["subtask_done"][n] for n in mk.SUBTASKS])

    style = style if style is not None else ExpertStyle()
    observations, actions = [obs], []
    success, steps = [], []
    total, terminated, truncated = 0.0, False, False
    for name in subtasks:
        i = mk.SUBTASKS.index(name)
        expert = SubtaskExpert(name, rng, style, max_steps=max_steps_per_subtask)
        was_done, used = bool(done[i]), 0
        while not (expert.done or terminated or truncated):
            a = expert.act(obs)
            if expert.done:
                break
            obs, r, terminated, truncated, done = step(a)
            observations.append(obs)
            actions.append(a)
            total += r
            used += 1
        success.append(bool(done[i]) and not was_done)
        steps.append(used)
    return ChainResult(
        success=tuple(success),
        steps=tuple(steps),
        total_reward=total,
        terminated=terminated,
        truncated=truncated,
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32).reshape(-1, mk.ACT_DIM),
    )


# ---- play data -----------------------------------------------------------------------------
_PLAY_WEIGHT = (1.0, 1.0, 3.0, 1.0, 1.0, 1.0, 1.0)
"""Relative odds of picking each feasible subtask next. The bottom burner is feasible only after
the kettle has moved, so without extra weight it would be rare in the data."""


class _PlayScript:
    """One play trajectory's plan: 2-4 random feasible subtasks, idle moments, a short tail."""

    def __init__(self, rng: np.random.Generator, noise: float, max_steps_per_subtask: int) -> None:
        self.rng = rng
        self.style = ExpertStyle.sample(rng, noise)
        self.start = mk.sample_start_observations(rng, 1)[0]
        self.n_target = int(rng.integers(2, 5))
        self.idle_prob = float(rng.uniform(0.0, 0.4))
        self.max_steps_per_subtask = max_steps_per_subtask
        self.completed: list[int] = []
        self.pursued = 0
        self.expert: SubtaskExpert | None = None
        self.idle_left = int(rng.integers(3, 12)) if rng.random() < self.idle_prob else 0
        self.tail_left = -1  # -1: not in the tail yet
        self.wander = np.zeros(2)
        self.ended = False
        self.observations = [self.start]
        self.actions: list[np.ndarray] = []
        self.labels: list[int] = []
        self.phases: list[int] = []

    def _next_subtask(self, obs: np.ndarray, done: np.ndarray) -> int | None:
        if len(self.completed) >= self.n_target or self.pursued >= self.n_target + 2:
            return None
        names = [mk.SUBTASKS[i] for i in self.completed]
        options, weights = [], []
        for i, name in enumerate(mk.SUBTASKS):
            ok = (not done[i]) and bool(feasible(obs[None], name)[0])
            if ok and tuple(names + [name]) not in FORBIDDEN_SEQUENCES:
                options.append(i)
                weights.append(_PLAY_WEIGHT[i])
        if not options:
            return None
        return int(self.rng.choice(options, p=np.asarray(weights) / sum(weights)))

    def act(
        self, obs: np.ndarray, done: np.ndarray, holding: int, handles: np.ndarray
    ) -> np.ndarray:
        """The next action for this trajectory; records it with its label and phase."""
        new = [i for i in range(len(mk.SUBTASKS)) if done[i] and i not in self.completed]
        self.completed.extend(new)
        label, phase = -1, -1
        if self.expert is not None and self.expert.done:
            self.expert = None
            if self.rng.random() < self.idle_prob:
                self.idle_left = int(self.rng.integers(3, 12))
        if self.expert is None and self.idle_left <= 0 and self.tail_left < 0:
            nxt = self._next_subtask(obs, done)
            if nxt is None:
                self.tail_left = int(self.rng.integers(0, 11))
            else:
                self.pursued += 1
                self.expert = SubtaskExpert(
                    mk.SUBTASKS[nxt], self.rng, self.style, self.max_steps_per_subtask
                )
        if self.expert is not None:
            action = self.expert.act(obs, holding, handles)
            label, phase = self.expert.index, self.expert.phase_id
        else:
            if self.tail_left == 0:
                self.ended = True
            self.idle_left -= 1
            self.tail_left -= 1 if self.tail_left > 0 else 0
            # Idle / wander: slowly varying small motions with the grip open.
            self.wander = 0.7 * self.wander + 0.3 * self.rng.uniform(-0.5, 0.5, 2)
            action = np.array([*self.wander, -1.0], dtype=np.float32)
        self.labels.append(label)
        self.phases.append(phase)
        self.actions.append(action)
        return action

    def episode(self, index: int) -> Episode:
        t = len(self.actions)
        trunc = np.zeros(t, dtype=bool)
        trunc[-1] = True
        return Episode(
            observations=np.asarray(self.observations, dtype=np.float32),
            actions=np.asarray(self.actions, dtype=np.float32),
            rewards=np.zeros(t, dtype=np.float32),
            terminations=np.zeros(t, dtype=bool),
            truncations=trunc,
            subtasks=np.asarray(self.labels, dtype=np.int64),
            id=index,
            extras={"phase": np.asarray(self.phases, dtype=np.int64)},
        )


def completed_sequence(episode: Episode) -> tuple[str, ...]:
    """Subtasks whose completion events happen in a MiniKitchen episode, in event order,
    recomputed by replaying its actions from its first observation."""
    env = mk.BatchedMiniKitchen(1, tasks=())
    env.reset_to_observations(episode.observations[:1])
    order: list[str] = []
    for a in episode.actions:
        _, _, _, _, info = env.step(a[None])
        for i in np.flatnonzero(info["subtask_done"][0]):
            if mk.SUBTASKS[i] not in order:
                order.append(mk.SUBTASKS[i])
    return tuple(order)


def generate_play_episodes(
    num_episodes: int,
    seed: int,
    noise: float = DEFAULT_NOISE,
    progress: Callable[[int], None] | None = None,
    num_envs: int = 32,
    max_episode_steps: int = mk.MAX_EPISODE_STEPS,
    max_steps_per_subtask: int = 120,
) -> list[Episode]:
    """Task-agnostic play trajectories on the play env (`tasks=()`), like Kitchen's mixed data.

    Each does 2-4 random feasible subtasks in random order (never exactly MKBL or MLSH), with a
    per-trajectory style, optional idle/wander moments and a short random tail; it ends after that
    tail or at `max_episode_steps` and is marked truncated at its last step. `subtasks` labels
    the subtask the expert pursued at each step (-1 when idle); `extras["phase"]` its phase.
    A trajectory whose completion events (accidents included) are not 2-4 subtasks, or form a
    forbidden sequence, is redrawn. Episode i depends only on (seed, i), not on `num_envs`.
    """
    env = mk.BatchedMiniKitchen(num_envs, tasks=(), max_episode_steps=max_episode_steps)
    pending = [(i, 0) for i in range(num_episodes)][::-1]
    slots: list[tuple[int, int, _PlayScript] | None] = [None] * num_envs
    done = np.zeros((num_envs, len(mk.SUBTASKS)), dtype=bool)
    results: dict[int, Episode] = {}
    obs = env.observations()

    def fill() -> None:
        nonlocal obs
        mask = np.zeros(num_envs, dtype=bool)
        start = obs.copy()
        for s in range(num_envs):
            if slots[s] is None and pending:
                index, attempt = pending.pop()
                rng = np.random.default_rng([seed, index, attempt])
                script = _PlayScript(rng, noise, max_steps_per_subtask)
                slots[s] = (index, attempt, script)
                start[s] = script.start
                mask[s] = True
        if mask.any():
            obs = env.reset_to_observations(start, mask)
            done[mask] = False

    fill()
    while any(slot is not None for slot in slots):
        actions = np.zeros((num_envs, mk.ACT_DIM), dtype=np.float32)
        holding = mk.holding_from_observation(obs).tolist()
        handles = mk.handle_positions(obs[:, 5:].astype(np.float64))
        obs64 = obs.astype(np.float64)
        for s, slot in enumerate(slots):
            if slot is not None:
                actions[s] = slot[2].act(obs64[s], done[s], holding[s], handles[s])
        obs, _, _, truncated, info = env.step(actions)
        done = info["subtask_done"]
        for s, slot in enumerate(slots):
            if slot is None:
                continue
            index, attempt, script = slot
            script.observations.append(obs[s])
            if not (script.ended or truncated[s]):
                continue
            episode = script.episode(index)
            order = tuple(mk.SUBTASKS[i] for i in script.completed)
            new = [i for i in np.flatnonzero(done[s]) if i not in script.completed]
            order += tuple(mk.SUBTASKS[i] for i in new)
            if 2 <= len(order) <= 4 and order not in FORBIDDEN_SEQUENCES:
                results[index] = episode
                if progress is not None:
                    progress(len(results))
            else:
                pending.append((index, attempt + 1))
            slots[s] = None
        fill()
    return [results[i] for i in range(num_episodes)]
