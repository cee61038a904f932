"""The online RL loop shared by Stage 2 and the RL baselines: collect, update, evaluate, keep
the best, checkpoint, resume.

`train_online` drives any `OnlineLearner` (an agent with its replay buffer): SkillTree's tree
policy and VQ-SPiRL's MLP policy (`skilltree.rl.sac.SkillSACLearner`), SPiRL and BC+SAC
(`skilltree.baselines.spirl.ContinuousLearner`). One loop means one cadence for every method:
``warmup_transitions`` collected in the learner's warm-up mode before any update, then
``updates_per_step`` updates per high-level transition (fractions accumulate); evaluation at
step 0, every ``eval_every`` env steps and at the end, on envs and start states seeded apart
from training (`skilltree.protocol`'s validation offsets), in each of the learner's evaluation
modes; ``keep_best`` model selection on those evaluations; checkpoints of everything a resumed
run needs (learner, collector with its envs, the `LoopState`, the best policy, RNGs) through
`skilltree.checkpoint`, so that a run killed after a checkpoint and resumed ends bitwise as an
uninterrupted one on CPU.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from skilltree import protocol
from skilltree.checkpoint import Checkpoint, CheckpointStore
from skilltree.config.train import TrainConfig
from skilltree.errors import ArtifactError
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.progress import progress_bar
from skilltree.rl.replay import Batch
from skilltree.rl.rollout import HierarchicalCollector, Selector, run_episodes, summarize
from skilltree.runs import MetricsLogger, RunDir

EnvFactory = Callable[[int, int], Any]
"""``env_factory(num_envs, seed)`` -> the batched task env."""


class OnlineLearner(Protocol):
    """An agent + replay as `train_online` drives it.

    ``selector(mode, num_envs, rng)`` returns a collector selector and the codebook it indexes;
    modes are ``warmup_mode``, ``train_mode`` and the values of ``eval_modes``, whose keys are
    metric-prefix suffixes ("" for ``eval/``, "soft" for ``eval_soft/``, ...). A learner may
    also define ``progress_info() -> str`` for the progress bar.
    """

    decode: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    horizon: int
    warmup_mode: str
    train_mode: str
    eval_modes: dict[str, str]

    def selector(self, mode: str, num_envs: int, rng: np.random.Generator
                 ) -> tuple[Selector, torch.Tensor]: ...

    def store(self, batch: Batch, codebook: torch.Tensor) -> None: ...

    def learn(self, batch_size: int) -> dict[str, float]: ...

    def policy_state(self) -> dict[str, torch.Tensor]:
        """The acting policy's tensors (what `keep_best` keeps and restores)."""
        ...

    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None: ...

    def save(self, ckpt: Checkpoint) -> None:
        """Add networks, optimisers, replay and RNGs to ``ckpt`` (`skilltree.checkpoint`)."""
        ...

    def load(self, ckpt: Checkpoint) -> None:
        """Restore what `save` added."""
        ...


@contextmanager
def closing_envs(*envs: Any) -> Iterator[None]:
    """Close the envs (those that have `close`) when the block ends, however it ends: worker
    processes of a parallel env stop with the loop that used them."""
    try:
        yield
    finally:
        for env in envs:
            getattr(env, "close", lambda: None)()


def evaluate_modes(learner: OnlineLearner, env: Any, episodes: int, seed: int
                   ) -> dict[str, dict[str, float]]:
    """`summarize` scalars of every evaluation mode, each on the same start states (`seed`) with
    its own sampling Generator, so evaluating never perturbs the training streams."""
    names = getattr(env, "subtasks", None)
    out = {}
    for suffix, mode in learner.eval_modes.items():
        select, codebook = learner.selector(mode, env.num_envs, np.random.default_rng(seed))
        eps = run_episodes(env, learner.decode, codebook, select, episodes, learner.horizon,
                           seed=seed)
        out[suffix] = summarize(eps, names)
    return out


def log_eval(logger: MetricsLogger, step: int, result: dict[str, dict[str, float]]) -> None:
    """One evaluation's scalars under ``eval/`` (mode "") or ``eval_<mode>/``."""
    for suffix, scalars in result.items():
        logger.log(step, scalars, prefix="eval/" if suffix == "" else f"eval_{suffix}/")


def selection_score(result: dict[str, dict[str, float]]) -> float:
    """What `keep_best` maximises: the mean ACS over one evaluation's modes."""
    return float(np.mean([scalars["acs_mean"] for scalars in result.values()]))


def resume_fingerprint(config: TrainConfig) -> str:
    """Fingerprint of what a resumed run must share; the budget may be extended on resume."""
    return fingerprint(fingerprint_fields(config, "resume"))


def check_resume_fingerprint(path: Path, found: str, expected: str) -> None:
    """Refuse to resume a checkpoint written under another train configuration."""
    if found != expected:
        raise ArtifactError(f"{path}: checkpoint was written under another train configuration "
                            f"(fingerprint {found} != {expected}); start without --resume or "
                            f"use another run directory")


@dataclass
class LoopState:
    """The counters and running sums of `train_online`, checkpointed as JSON."""

    steps: int = 0
    """Env steps collected."""
    transitions: int = 0
    """High-level transitions collected (one per skill execution)."""
    updates: int = 0
    credit: float = 0.0
    """Fractional updates earned by ``updates_per_step`` and not yet made."""
    sums: dict[str, float] = field(default_factory=dict)
    """Sums of the update scalars since the last log row."""
    count: int = 0
    """Updates summed in `sums`."""
    next_eval: int = 0
    next_log: int = 0
    next_checkpoint: int = 0
    recent: list[int] = field(default_factory=list)
    """Subtasks completed by the last (up to 20) training episodes, for the progress bar."""
    final: dict[str, dict[str, float]] | None = None
    """The latest evaluation."""
    best_score: float | None = None
    best_step: int | None = None
    best_eval: dict[str, dict[str, float]] | None = None


def train_online(learner: OnlineLearner, config: TrainConfig, env_factory: EnvFactory,
                 run_dir: RunDir, progress: bool = True, stage: str = "train",
                 resume: bool = False,
                 on_last: Callable[[OnlineLearner], None] | None = None) -> dict[str, Any]:
    """Collect with the learner for `config.total_env_steps` env steps, updating as it goes.

    With ``config.keep_best`` the learner ends holding the policy of the best periodic
    evaluation after step 0 (score: `selection_score`; ties: the later), so the caller saves
    that one; ``eval`` is its evaluation and ``eval_last`` the final policy's. The step-0
    evaluation is logged but not a candidate: it is the initialisation, not a trained policy.
    ``on_last(learner)``, if given, is called while the learner still holds the final policy.

    Every `checkpoint_every` env steps (and at the end) the whole state is checkpointed under
    ``checkpoints/<stage>``; ``resume=True`` continues from the newest readable checkpoint, and
    a fresh run removes the old ones.
    """
    env = env_factory(config.num_envs, config.seed)
    eval_env = env_factory(config.num_envs, config.seed + protocol.VALIDATION_ENV_OFFSET)
    eval_seed = config.seed + protocol.VALIDATION_OFFSET
    collector = HierarchicalCollector(env, learner.decode, learner.horizon, seed=config.seed + 1)
    rng = np.random.default_rng(config.seed + 3)
    store = CheckpointStore(run_dir.checkpoints / stage)
    config_fp = resume_fingerprint(config)
    st = LoopState(next_eval=config.eval_every, next_log=config.log_every,
                   next_checkpoint=config.checkpoint_every)
    best_state: dict[str, torch.Tensor] | None = None
    info_of = getattr(learner, "progress_info", None)
    began = time.time()
    ckpt = store.load() if resume else None
    with MetricsLogger(run_dir, stage) as logger, closing_envs(env, eval_env):
        if ckpt is not None:
            st, rng, best_state = _restore(ckpt, learner, collector, config_fp)
            logger.truncate_after(st.steps)
        else:
            store.clear()
            logger.truncate_after(-1)  # a fresh run replaces this stage's old rows
            collector.reset()
            st.final = evaluate_modes(learner, eval_env, config.eval_episodes, eval_seed)
            log_eval(logger, 0, st.final)
        start, start_steps = time.time(), st.steps  # charts/env_steps_per_s: this loop's rate
        with progress_bar(stage, config.total_env_steps, progress, completed=st.steps) as bar:
            while st.steps < config.total_env_steps:
                warm = st.transitions < config.warmup_transitions
                mode = learner.warmup_mode if warm else learner.train_mode
                select, codebook = learner.selector(mode, config.num_envs, rng)
                batch, episodes = collector.step(select, codebook)
                learner.store(batch, codebook)
                st.steps += int(batch.n_steps.sum())
                st.transitions += len(batch.skill)
                steps = st.steps
                for ep in episodes:
                    st.recent = (st.recent + [ep.num_completed])[-20:]
                    logger.log(steps, {"acs": ep.num_completed, "return": ep.episode_return,
                                       "length": ep.length}, prefix="episode/")
                if not warm:  # transitions collected by the policy each earn updates_per_step
                    st.credit += len(batch.skill) * config.updates_per_step
                    n_updates = int(st.credit)
                    st.credit -= n_updates
                    for _ in range(n_updates):  # the sums are checkpointed: logs resume exactly
                        for key, value in learner.learn(config.batch_size).items():
                            st.sums[key] = st.sums.get(key, 0.0) + value
                    st.count += n_updates
                    st.updates += n_updates
                finished = steps >= config.total_env_steps
                if steps >= st.next_log or finished:
                    if st.count:
                        logger.log(steps, {k: v / st.count for k, v in st.sums.items()})
                    logger.log(steps, {"charts/transitions": st.transitions,
                                       "charts/updates": st.updates,
                                       "charts/env_steps_per_s": (steps - start_steps)
                                       / max(time.time() - start, 1e-9)})
                    st.sums, st.count = {}, 0
                    st.next_log = (steps // config.log_every + 1) * config.log_every
                if steps >= st.next_eval or finished:
                    st.final = evaluate_modes(learner, eval_env, config.eval_episodes, eval_seed)
                    log_eval(logger, steps, st.final)
                    score = selection_score(st.final)
                    if st.best_score is None or score >= st.best_score:
                        best_state = learner.policy_state()
                        st.best_score, st.best_step, st.best_eval = score, steps, st.final
                    logger.log(steps, {"selection_score": score, "best_step": st.best_step},
                               prefix="eval/")
                    st.next_eval = (steps // config.eval_every + 1) * config.eval_every
                if steps >= st.next_checkpoint or finished:
                    st.next_checkpoint = ((steps // config.checkpoint_every + 1)
                                          * config.checkpoint_every)
                    store.save(_checkpoint(learner, collector, rng, st, best_state, config_fp))
                info = info_of() if info_of is not None else ""
                if st.recent:
                    info += f"  acs(last {len(st.recent)}) {np.mean(st.recent):.2f}"
                bar.update(completed=min(steps, config.total_env_steps), info=info)
    final = st.final
    if on_last is not None:
        on_last(learner)
    chosen, chosen_step = final, st.steps
    if config.keep_best and best_state is not None:
        learner.load_policy_state(best_state)
        chosen, chosen_step = st.best_eval, st.best_step
    return {"env_steps": st.steps, "transitions": st.transitions,
            "updates": st.updates, "eval": chosen, "eval_last": final,
            "selected_step": chosen_step,
            "selection": "best periodic evaluation" if config.keep_best else "last",
            "wall_time_s": time.time() - began}


def _checkpoint(learner: OnlineLearner, collector: HierarchicalCollector,
                rng: np.random.Generator, st: LoopState,
                best_state: dict[str, torch.Tensor] | None, config_fp: str) -> Checkpoint:
    ckpt = Checkpoint(step=st.steps, meta={"config_fingerprint": config_fp})
    learner.save(ckpt)
    arrays, collector_meta = collector.state()
    ckpt.put_arrays("collector", arrays)
    ckpt.meta |= {"loop": asdict(st), "collector": collector_meta}
    ckpt.put_generator("loop", rng)
    ckpt.put_torch_rng()
    ckpt.put_tensors("best", best_state or {})
    return ckpt


def _restore(ckpt: Checkpoint, learner: OnlineLearner, collector: HierarchicalCollector,
             config_fp: str) -> tuple[LoopState, np.random.Generator,
                                      dict[str, torch.Tensor] | None]:
    check_resume_fingerprint(ckpt.path or Path("."), ckpt.meta["config_fingerprint"], config_fp)
    learner.load(ckpt)
    collector.load_state(ckpt.get_arrays("collector"), ckpt.meta["collector"])
    ckpt.restore_torch_rng()
    best = ckpt.get_tensors("best")
    return LoopState(**ckpt.meta["loop"]), ckpt.numpy_generator("loop"), best or None
