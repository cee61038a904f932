"""Franka Kitchen play data: random subtask chains performed by the scripted expert.

`generate_kitchen_play_episodes` records 2-4 random subtasks per trajectory, with a
per-trajectory `ExpertStyle`, on the play env (`Kitchen-v0`, no task), in worker processes, one
deterministic seed per episode, so that a dataset is the same whatever the number of workers.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from skilltree.data.episode import Episode
from skilltree.envs.franka.expert import KitchenExpert
from skilltree.envs.franka.feedback import FeedbackDriver, FeedbackStyle
from skilltree.envs.franka.plans import ExpertStyle
from skilltree.envs.kitchen import MKBL, MLSH, SUBTASKS, FrankaKitchenEnv

DEFAULT_NOISE = 0.05
"""Default scale of the expert's action noise (std, in action units; sampled 0.5-1.5x)."""
PLAY_MAX_STEPS = 520
"""Hard cap on a play trajectory's length, above the longest 4-subtask chain."""
DEMONSTRATORS: tuple[str, ...] = ("plan", "feedback")
"""`plan`: `KitchenExpert`, which tracks a per-subtask plan over time; `feedback`:
`FeedbackDriver`, whose action is a function of the observation, the subtask and the style."""
FORBIDDEN_SEQUENCES = (MKBL, MLSH)
"""Play trajectories never perform exactly an evaluation task's sequence."""


BLOCKED_BY: dict[str, tuple[str, ...]] = {
    "slide cabinet": ("hinge cabinet",),
    "top burner": ("hinge cabinet",),
    "light switch": ("hinge cabinet",),
}
"""Physical order rules: the open right hinge door (z 2.4-2.8, swung towards the robot) hangs in
front of the slide cabinet's handle and just above the top-burner knob and the light switch,
where the wrist has to be, so play chains do those before the hinge cabinet (as MLSH does)."""


def feasible_order(chain: Sequence[str]) -> bool:
    """No subtask comes after a subtask that blocks it (see BLOCKED_BY)."""
    done: set[str] = set()
    for name in chain:
        if done.intersection(BLOCKED_BY.get(name, ())):
            return False
        done.add(name)
    return True


def sample_play_subtasks(rng: np.random.Generator) -> tuple[str, ...]:
    """2 to 4 distinct random subtasks in a random feasible order, never exactly MKBL or MLSH."""
    while True:
        count = int(rng.integers(2, 5))
        order = rng.permutation(len(SUBTASKS))[:count]
        chain = tuple(SUBTASKS[i] for i in order)
        if chain not in FORBIDDEN_SEQUENCES and feasible_order(chain):
            return chain


PHASES: tuple[str, ...] = (
    "idle", "pause", "transit", "approach", "close", "operate", "settle", "release", "retreat",
    "exit", "lift", "carry", "lower",
)
"""Expert phase names; `extras["phase"]` of a play episode holds indices into this tuple."""


@dataclass(frozen=True)
class PlayResult:
    """One generated play trajectory and what its expert achieved."""

    episode: Episode
    chain: tuple[str, ...]
    """The subtasks the expert attempted, in order."""
    completed: tuple[bool, ...]
    """Per attempted subtask: did its completion event happen during the trajectory?"""
    steps: tuple[int, ...]
    """Per attempted subtask: env steps labelled with it (transit to back-off, retries too)."""
    events: tuple[str, ...]
    """Every completion event of the trajectory in time order (accidents included)."""
    fault: str | None = None

    @property
    def valid(self) -> bool:
        """2-4 completion events, not exactly an evaluation sequence, no simulator fault."""
        return self.fault is None and 2 <= len(self.events) <= 4 and (
            self.events not in FORBIDDEN_SEQUENCES
        )


def run_play_episode(
    seed: int,
    noise: float = DEFAULT_NOISE,
    obs_layout: str = "named",
    chain: Sequence[str] | None = None,
    max_steps: int = PLAY_MAX_STEPS,
    demonstrator: str = "plan",
    clean_actions: bool = False,
) -> PlayResult:
    """Generate one play trajectory on the play env (no task, no reward), fully from `seed`.

    It ends a random 0-7 idle steps after the expert's last subtask (or at `max_steps`) and is
    marked truncated at its last step. `demonstrator` is one of DEMONSTRATORS (`feedback` reads
    the named observation layout). With `clean_actions` the episode's actions are the expert's
    actions before their noise while the noisy ones are executed (DART-style labels: the noise
    widens the visited states, each labelled with the expert's correction); the executed
    actions are then in `extras["executed_actions"]`, so a replay still retraces the episode.
    """
    if demonstrator not in DEMONSTRATORS:
        raise ValueError(f"unknown Kitchen demonstrator '{demonstrator}'; valid: "
                         f"{', '.join(DEMONSTRATORS)}")
    rng = np.random.default_rng(seed)
    chain = tuple(chain) if chain is not None else sample_play_subtasks(rng)
    feedback = demonstrator == "feedback"
    style = FeedbackStyle.sample(rng, noise) if feedback else ExpertStyle.sample(rng, noise)
    env = FrankaKitchenEnv(tasks=(), obs_layout=obs_layout, max_episode_steps=max_steps)
    try:
        reset_seed = int(rng.integers(2**31))
        obs, _ = env.reset(seed=reset_seed)
        tail = int(rng.integers(0, 8))
        if isinstance(style, FeedbackStyle):
            expert: KitchenExpert | FeedbackDriver = FeedbackDriver(env, chain, rng, style)
        else:
            expert = KitchenExpert(env, chain, rng, style)
        observations, actions, labels, phases, done_rows = [obs], [], [], [], []
        executed: list[np.ndarray] = []
        fault = None
        while len(actions) < max_steps:
            action = expert.act(obs) if isinstance(expert, FeedbackDriver) else expert.act()
            if expert.done:
                if tail == 0:
                    break
                tail -= 1
            obs, _, _, truncated, info = env.step(action)
            observations.append(obs)
            actions.append(expert.clean_action.copy() if clean_actions else action)
            executed.append(action)
            labels.append(expert.label)
            phases.append(PHASES.index(expert.phase.split(":")[-1]))
            done_rows.append([info["subtask_done"][n] for n in SUBTASKS])
            if "fault" in info:
                fault = info["fault"]
                break
            if truncated:
                break
    finally:
        env.close()
    length = len(actions)
    labels_arr = np.asarray(labels, dtype=np.int64)
    done_arr = np.asarray(done_rows, dtype=bool).reshape(length, len(SUBTASKS))
    truncations = np.zeros(length, dtype=bool)
    truncations[-1] = True
    extras = {"subtask_done": done_arr, "phase": np.asarray(phases, dtype=np.int64)}
    if clean_actions:
        extras["executed_actions"] = np.asarray(executed, dtype=np.float32)
    episode = Episode(
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.zeros(length, dtype=np.float32),
        terminations=np.zeros(length, dtype=bool),
        truncations=truncations,
        subtasks=labels_arr,
        extras=extras,
        reset_seed=reset_seed,
    )
    first = np.where(done_arr.any(axis=0), done_arr.argmax(axis=0), length)
    events = tuple(SUBTASKS[i] for i in np.argsort(first, kind="stable") if first[i] < length)
    completed = tuple(name in events for name in chain)
    steps = tuple(int(np.sum(labels_arr == SUBTASKS.index(n))) for n in chain)
    return PlayResult(episode, chain, completed, steps, events, fault)


MAX_ATTEMPTS = 6
"""Draws per play episode before an invalid trajectory is kept anyway (see PlayResult.valid)."""


def episode_seed(seed: int, index: int, attempt: int = 0) -> int:
    """The seed of attempt `attempt` at play episode `index`: a function of these alone, so an
    episode is the same whatever the number of episodes or workers."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


def _play_worker(args: tuple[int, int, float, str, int, bool, str, bool]) -> PlayResult:
    """One play episode from (seed, index, noise, obs_layout, max_steps, redraw, demonstrator,
    clean_actions): the first valid of up to MAX_ATTEMPTS draws when redraw, else the first
    draw (a pool job, picklable)."""
    seed, index, noise, obs_layout, max_steps, redraw, demonstrator, clean_actions = args
    for attempt in range(MAX_ATTEMPTS if redraw else 1):
        result = run_play_episode(
            episode_seed(seed, index, attempt), noise, obs_layout, max_steps=max_steps,
            demonstrator=demonstrator, clean_actions=clean_actions,
        )
        if result.valid:
            break
    return result


def generate_kitchen_play_results(
    num_episodes: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
    workers: int = 2,
    noise: float = DEFAULT_NOISE,
    obs_layout: str = "named",
    max_steps: int = PLAY_MAX_STEPS,
    redraw: bool = False,
    demonstrator: str = "plan",
    clean_actions: bool = False,
) -> list[PlayResult]:
    """`run_play_episode` for episodes 0..num_episodes-1, in `workers` processes, results in
    episode order. The processes are spawned (the caller's threads and torch state are not
    forked), so a script that calls this with workers > 1 needs the usual
    `if __name__ == "__main__":` guard.

    redraw=False keeps every first draw (what the demonstrator achieves, for measuring);
    redraw=True replaces an invalid trajectory by a new draw (for datasets).
    """
    jobs = [
        (seed, i, noise, obs_layout, max_steps, redraw, demonstrator, clean_actions)
        for i in range(num_episodes)
    ]
    results: list[PlayResult] = []
    if workers <= 1 or num_episodes <= 1:
        for job in jobs:
            results.append(_play_worker(job))
            if progress is not None:
                progress(len(results))
        return results
    context = multiprocessing.get_context("spawn")
    with context.Pool(processes=min(workers, num_episodes)) as pool:
        for result in pool.imap(_play_worker, jobs, chunksize=1):
            results.append(result)
            if progress is not None:
                progress(len(results))
    return results


def generate_kitchen_play_episodes(
    num_episodes: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
    workers: int = 2,
    noise: float = DEFAULT_NOISE,
    obs_layout: str = "named",
    demonstrator: str = "plan",
    clean_actions: bool = False,
) -> list[Episode]:
    """Task-agnostic Franka Kitchen play data, like the human "kitchen-mixed" data.

    Each trajectory does 2-4 random subtasks in a random feasible order (never exactly MKBL or
    MLSH; see BLOCKED_BY) with a per-trajectory style, on the play env (no reward). A trajectory
    whose completion events are not 2-4 subtasks or form an evaluation sequence is redrawn.
    `Episode.subtasks` labels each step with the subtask being pursued (index into SUBTASKS, -1
    idle); `extras["subtask_done"]` (T, 7) holds the completion events after each step and
    `extras["phase"]` (T,) the expert's phase (index into PHASES). Deterministic for a seed,
    whatever `workers`; `progress(n_done)` is called after each trajectory. `demonstrator`:
    see DEMONSTRATORS; `clean_actions`: see `run_play_episode`.
    """
    results = generate_kitchen_play_results(
        num_episodes, seed, progress, workers, noise, obs_layout, redraw=True,
        demonstrator=demonstrator, clean_actions=clean_actions,
    )
    return [replace(r.episode, id=i) for i, r in enumerate(results)]
