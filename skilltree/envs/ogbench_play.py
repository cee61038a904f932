"""Task-agnostic play data for the OGBench families, driven by OGBench's shipped oracles.

Like the paper's play data (CALVIN's and Office's), each trajectory does a few subtasks in a
random order and never the evaluation chain: starting from the family's random play start, the
generator draws 2-4 distinct subtasks one at a time among those feasible in the current state
(`env.feasible_subtasks()`: e.g. a locked drawer cannot be opened, a cube under another cannot
be picked), sets the target of the matching Markov oracle (`ogbench.manipspace.oracles.markov`:
cube pick-and-place, button, drawer, window) from `env.oracle_target`, and runs it until the
oracle reports done (it backs off to a random pose after the subtask, or to one home pose with
`backoff="home"`) or its step budget ends.

Variety per trajectory (`PlayStyle`): motion speed (the oracle's displacement and yaw commands
scaled by 0.5-1.0), Gaussian action noise on them, idle pauses of 0-8 steps between subtasks and
0-7 at the end. The oracle's current subtask is recorded at every step as the expert label
(`Episode.subtasks`, index into the family's subtasks, -1 when idle), with the completion events
in `extras["subtask_done"]` (T, S). A trajectory with a simulator fault, fewer than 2 completion
events, or one that completes the evaluation chain in order is redrawn (up to `MAX_ATTEMPTS`).

Trajectories are generated in spawned worker processes, one deterministic seed per trajectory,
so the data is the same whatever the number of workers.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Literal, get_args

import numpy as np
from ogbench.manipspace.oracles.markov.button_markov import ButtonMarkovOracle
from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle
from ogbench.manipspace.oracles.markov.drawer_markov import DrawerMarkovOracle
from ogbench.manipspace.oracles.markov.window_markov import WindowMarkovOracle

from skilltree.data.episode import Episode
from skilltree.envs.cube import OFFICE, CubeTaskEnv
from skilltree.envs.manipspace import ManipSpaceTaskEnv
from skilltree.envs.scene import CALVIN, SceneTaskEnv
from skilltree.envs.tasks import OrderedTaskTracker
from skilltree.progress import progress_bar

ORACLES = {
    "cube": CubeMarkovOracle,
    "button": ButtonMarkovOracle,
    "drawer": DrawerMarkovOracle,
    "window": WindowMarkovOracle,
}
ORACLE_MAX_STEPS = 160
"""Step budget of one oracle run (pick-and-place takes ~60-100 steps at full speed)."""
DEFAULT_NOISE = 0.1
"""Standard deviation of the action noise at style noise 1 (OGBench's own data uses 0.1)."""
Backoff = Literal["random", "home"]
"""Where an oracle backs off to after its subtask (`collect.oracle_backoff`)."""
HOME_POSE = (np.array([0.425, 0.0, 0.275]), 0.0)
"""The `home` back-off: effector position (the centre of OGBench's arm-sampling box) and yaw."""
MAX_ATTEMPTS = 6


@dataclass(frozen=True)
class PlayFamily:
    """What the generator needs to know about a family."""

    name: str
    make_env: Callable[[int], ManipSpaceTaskEnv]
    """max_episode_steps -> the family's play env (no task, random play start)."""
    evaluation: tuple[str, ...]
    """The evaluation chain play data never completes in order."""
    max_steps: int
    """Cap on a play trajectory's length."""


FAMILIES: dict[str, PlayFamily] = {
    "scene": PlayFamily("scene", lambda steps: SceneTaskEnv((), max_episode_steps=steps),
                        CALVIN, 520),
    "cube": PlayFamily("cube", lambda steps: CubeTaskEnv((), max_episode_steps=steps),
                       OFFICE, 520),
}


@dataclass(frozen=True)
class PlayStyle:
    """Per-trajectory variety of the oracle's execution."""

    speed: float
    """Scale of the oracle's displacement and yaw commands."""
    noise: float
    """Standard deviation of the Gaussian noise added to those commands."""
    pause_max: int
    """Idle steps before each subtask are drawn in [0, pause_max]."""

    @classmethod
    def sample(cls, rng: np.random.Generator, noise: float = DEFAULT_NOISE) -> PlayStyle:
        return cls(speed=float(rng.uniform(0.5, 1.0)),
                   noise=float(noise * rng.uniform(0.3, 1.5)),
                   pause_max=int(rng.integers(0, 9)))

    def _scaled(self, action: np.ndarray) -> np.ndarray:
        out = np.asarray(action, dtype=np.float64).copy()
        out[:4] = out[:4] * self.speed
        return out

    def apply(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = self._scaled(action)
        out[:4] += rng.normal(0.0, self.noise, 4)
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def clean(self, action: np.ndarray) -> np.ndarray:
        """`apply` without its noise: the command the oracle meant, at this style's speed."""
        return np.clip(self._scaled(action), -1.0, 1.0).astype(np.float32)


@contextlib.contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    """The oracles draw their back-off pose from NumPy's global generator: seed it for the
    call and restore the caller's state afterwards."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


@dataclass(frozen=True)
class PlayResult:
    """One generated play trajectory and what its oracles achieved."""

    episode: Episode
    chain: tuple[str, ...]
    """The subtasks the oracles attempted, in order."""
    completed: tuple[bool, ...]
    """Per attempted subtask: did its completion event happen during the trajectory?"""
    steps: tuple[int, ...]
    """Per attempted subtask: env steps labelled with it (approach to back-off)."""
    events: tuple[str, ...]
    """Every completion event of the trajectory in time order (accidents included)."""
    evaluation_done: bool
    """Whether the trajectory completes the family's evaluation chain in order."""
    fault: str | None = None

    @property
    def valid(self) -> bool:
        """At least 2 completion events, not the evaluation chain, no simulator fault."""
        return self.fault is None and len(self.events) >= 2 and not self.evaluation_done


_ENVS: dict[tuple[str, int], ManipSpaceTaskEnv] = {}


def _play_env(family: str, max_steps: int) -> ManipSpaceTaskEnv:
    """One play env per family and horizon per process, reused across trajectories (building
    the MuJoCo model costs more than a short trajectory; every reset re-creates the scene)."""
    key = (family, max_steps)
    if key not in _ENVS:
        _ENVS[key] = FAMILIES[family].make_env(max_steps)
    return _ENVS[key]


def run_play_episode(family: str, seed: int, noise: float = DEFAULT_NOISE,
                     chain: Sequence[str] | None = None, max_steps: int | None = None,
                     start: dict | None = None, clean_actions: bool = False,
                     backoff: Backoff = "random") -> PlayResult:
    """Generate one play trajectory of `family`, fully from `seed`.

    `chain` fixes the subtasks (they must be feasible when their turn comes); by default 2-4
    random feasible ones. `start` overrides the family's random play start. The trajectory is
    marked truncated at its last step. With `clean_actions` the episode's actions are the
    oracle's commands before their noise while the noisy ones are executed (DART-style labels),
    the executed ones in `extras["executed_actions"]`; the draws are the same either way.
    `backoff`: where an oracle goes after its subtask, `random` (OGBench's pose, drawn per
    subtask) or `home` (`HOME_POSE`); the random draw is made either way.
    """
    if backoff not in get_args(Backoff):
        raise ValueError(f"backoff must be one of {get_args(Backoff)}, got {backoff!r}")
    spec = FAMILIES[family]
    max_steps = spec.max_steps if max_steps is None else int(max_steps)
    rng = np.random.default_rng(seed)
    style = PlayStyle.sample(rng, noise)
    count = len(chain) if chain is not None else int(rng.integers(2, 5))
    env = _play_env(family, max_steps)
    names = env.subtasks
    observations, actions, labels, done_rows, executed = [], [], [], [], []
    attempted: list[str] = []
    fault = None

    def record(obs, action, label, info, clean=None) -> bool:
        """Append one step (`clean`: the label, where it is not the executed action); True
        when the trajectory must end."""
        nonlocal fault
        observations.append(obs)
        actions.append(action if clean is None or not clean_actions else clean)
        executed.append(action)
        labels.append(label)
        done_rows.append([info["subtask_done"][n] for n in names])
        if "fault" in info:
            fault = info["fault"]
        return "fault" in info or len(actions) >= max_steps

    options = {} if start is None else {"start": start}
    reset_seed = int(rng.integers(2**31))
    obs, _ = env.reset(seed=reset_seed, options=options)
    observations.append(obs)
    idle = np.zeros(5, dtype=np.float32)
    ended = False
    while len(attempted) < count and not ended:
        if chain is not None:
            name = chain[len(attempted)]
        else:
            done = set(np.array(names)[env.subtask_done])
            options_now = [n for n in env.feasible_subtasks()
                           if n not in attempted and n not in done]
            if not options_now:
                break
            name = options_now[int(rng.integers(len(options_now)))]
        attempted.append(name)
        for _ in range(int(rng.integers(0, style.pause_max + 1))):
            obs, _, _, _, step_info = env.step(idle)
            if (ended := record(obs, idle, -1, step_info)):
                break
        if ended:
            break
        kind, targets = env.oracle_target(name, rng)
        oracle = ORACLES[kind](env=env.sim, max_step=ORACLE_MAX_STEPS)
        info = {**env.sim.compute_ob_info(), **targets}
        with _global_numpy_seed(int(rng.integers(2**31))):
            oracle.reset(obs, info)
        if backoff == "home":  # the oracles read these two attributes in their last phase
            oracle._final_pos = HOME_POSE[0].copy()
            oracle._final_yaw = HOME_POSE[1]
        label = names.index(name)
        for _ in range(ORACLE_MAX_STEPS):
            command = oracle.select_action(obs, info)
            action = style.apply(command, rng)
            obs, _, _, _, step_info = env.step(action)
            if (ended := record(obs, action, label, step_info, style.clean(command))):
                break
            if oracle.done:
                break
            info = {**env.sim.compute_ob_info(), **targets}
    for _ in range(0 if ended else int(rng.integers(0, 8))):
        obs, _, _, _, step_info = env.step(idle)
        if record(obs, idle, -1, step_info):
            break
    # A fixed `start` is a reset option, which the reset seed alone does not reproduce.
    return _result(env, spec, observations, actions, labels, done_rows, attempted, fault,
                   reset_seed if start is None else None, executed if clean_actions else None)


def _result(env, spec: PlayFamily, observations, actions, labels, done_rows, attempted,
            fault, reset_seed: int | None = None, executed=None) -> PlayResult:
    names = env.subtasks
    length = len(actions)
    labels_arr = np.asarray(labels, dtype=np.int64)
    done_arr = np.asarray(done_rows, dtype=bool).reshape(length, len(names))
    truncations = np.zeros(length, dtype=bool)
    if length:
        truncations[-1] = True
    episode = Episode(
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32).reshape(length, 5),
        rewards=np.zeros(length, dtype=np.float32),
        terminations=np.zeros(length, dtype=bool),
        truncations=truncations,
        subtasks=labels_arr,
        extras={"subtask_done": done_arr} if executed is None else {
            "subtask_done": done_arr,
            "executed_actions": np.asarray(executed, dtype=np.float32).reshape(length, 5)},
        reset_seed=reset_seed,
    )
    first = np.where(done_arr.any(axis=0), done_arr.argmax(axis=0), length)
    events = tuple(names[i] for i in np.argsort(first, kind="stable") if first[i] < length)
    tracker = OrderedTaskTracker(names, spec.evaluation, num_envs=1)
    previous = np.zeros(len(names), dtype=bool)
    for row in done_arr:
        tracker.update((row & ~previous)[None])
        previous = row
    return PlayResult(
        episode=episode,
        chain=tuple(attempted),
        completed=tuple(name in events for name in attempted),
        steps=tuple(int(np.sum(labels_arr == names.index(n))) for n in attempted),
        events=events,
        evaluation_done=bool(tracker.all_done[0]),
        fault=fault,
    )


def episode_seed(seed: int, index: int, attempt: int = 0) -> int:
    """The seed of attempt `attempt` at play episode `index`: a function of these alone, so an
    episode is the same whatever the number of episodes or workers."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


def _play_worker(args: tuple[str, int, int, float, bool, bool, Backoff]) -> PlayResult:
    family, seed, index, noise, redraw, clean_actions, backoff = args
    for attempt in range(MAX_ATTEMPTS if redraw else 1):
        result = run_play_episode(family, episode_seed(seed, index, attempt), noise,
                                  clean_actions=clean_actions, backoff=backoff)
        if result.valid:
            break
    return result


def generate_play_results(
    family: str,
    num_episodes: int,
    seed: int,
    workers: int = 2,
    progress: bool | Callable[[int], None] = False,
    noise: float = DEFAULT_NOISE,
    redraw: bool = True,
    clean_actions: bool = False,
    backoff: Backoff = "random",
) -> list[PlayResult]:
    """`run_play_episode` for episodes 0..num_episodes-1 in `workers` spawned processes,
    results in episode order (a script calling this with workers > 1 needs the usual
    `if __name__ == "__main__":` guard). `progress`: True shows the project's progress bar, a
    callable receives the count done. redraw=False keeps every first draw (for measuring the
    oracles); redraw=True replaces an invalid trajectory by a new draw (for datasets).
    `clean_actions`, `backoff`: see `run_play_episode`."""
    if family not in FAMILIES:
        raise ValueError(f"unknown OGBench family {family!r}; known: {', '.join(FAMILIES)}")
    jobs = [(family, seed, i, noise, redraw, clean_actions, backoff) for i in range(num_episodes)]
    results: list[PlayResult] = []
    label = f"play {family} ({workers} worker{'s' if workers > 1 else ''})"
    with progress_bar(label, num_episodes, enabled=progress is True) as bar:
        def done(result: PlayResult) -> None:
            results.append(result)
            bar.update(completed=len(results))
            if callable(progress):
                progress(len(results))

        if workers <= 1 or num_episodes <= 1:
            for job in jobs:
                done(_play_worker(job))
            return results
        context = multiprocessing.get_context("spawn")
        with context.Pool(processes=min(workers, num_episodes)) as pool:
            for result in pool.imap(_play_worker, jobs, chunksize=1):
                done(result)
    return results


def _episodes(results: list[PlayResult]) -> list[Episode]:
    return [replace(r.episode, id=i) for i, r in enumerate(results)]


def generate_scene_play_episodes(num_episodes: int, seed: int, workers: int = 2,
                                 progress: bool | Callable[[int], None] = False,
                                 noise: float = DEFAULT_NOISE,
                                 clean_actions: bool = False,
                                 backoff: Backoff = "random") -> list[Episode]:
    """CALVIN-like play data on `Scene-v0` (see the module docstring)."""
    return _episodes(generate_play_results("scene", num_episodes, seed, workers, progress, noise,
                                           clean_actions=clean_actions, backoff=backoff))


def generate_cube_play_episodes(num_episodes: int, seed: int, workers: int = 2,
                                progress: bool | Callable[[int], None] = False,
                                noise: float = DEFAULT_NOISE,
                                clean_actions: bool = False,
                                backoff: Backoff = "random") -> list[Episode]:
    """Office-like play data on `Cube-v0` (see the module docstring)."""
    return _episodes(generate_play_results("cube", num_episodes, seed, workers, progress, noise,
                                           clean_actions=clean_actions, backoff=backoff))
