"""Hierarchical rollouts over a batched environment: pick a skill every h steps, decode h actions.

Every high-level step the caller's ``select(obs) -> k`` picks one skill per env from the raw
observations, ``z = codebook[k]``, and the frozen decoder acts for h env steps, batched: one
``decode`` call per env step for all N envs. An env that terminates or truncates inside the skill
stops accumulating (it is still stepped with the others, its results are ignored) and the
transition ends at the state where it stopped. The same collector serves training (auto-reset,
transitions into the replay) and evaluation (no reset, one episode per env, any selector: soft
sample, argmax, hard tree, a distilled CART, a fixed skill).

Environment protocol (``BatchedMiniKitchen`` implements it): ``num_envs``;
``reset(seed=None, mask=None) -> obs (N, D)`` resetting only the masked envs when a mask is
given; ``step(actions (N, A)) -> obs, reward (N,), terminated (N,), truncated (N,), info`` with
``info["num_completed"]`` (N,) and ``info["subtask_done"]`` (N, S); no auto-reset; stepping an
env that has already ended must not raise. Optional ``get_state() / set_state(dict)`` make a
checkpoint of an in-flight rollout exact, and ``subtasks`` names the S subtasks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
import torch

from skilltree.errors import SkillTreeError
from skilltree.models.soft_tree import HardRule, SoftDecisionTree
from skilltree.rl.replay import Batch
from skilltree.seeding import numpy_rng_state, restore_numpy_rng

Decoder = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""``decode(obs_raw (N, D), z (N, Dz)) -> actions (N, A)``: the frozen low-level policy."""
Selector = Callable[[np.ndarray], np.ndarray]
"""``select(obs_raw (N, D)) -> skill indices (N,)``: the high-level policy being run."""


class VectorEnv(Protocol):
    num_envs: int

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray: ...

    def step(self, actions: np.ndarray) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]: ...


@dataclass(frozen=True)
class EpisodeStats:
    """The outcome of one finished episode."""

    num_completed: int
    """Subtasks completed in the task's order: this episode's ACS contribution."""
    length: int
    """Env steps the episode ran."""
    episode_return: float
    """Sum of env rewards."""
    terminated: bool
    """True if the task ended it (all subtasks done), False if it hit the time limit."""
    subtask_done: np.ndarray
    """(S,) bool: which subtasks were completed at all during the episode."""


class HierarchicalCollector:
    """Steps N envs one skill (h env steps) at a time and returns the N high-level transitions.

    ``auto_reset=True`` (training): an env that ended is reset at the next skill boundary with a
    seed drawn from this collector's Generator, so the whole stream is a function of ``seed``.
    ``auto_reset=False`` (evaluation): an ended env stays out until `reset`.
    """

    def __init__(self, env: VectorEnv, decode: Decoder, horizon: int = 10, seed: int = 0,
                 auto_reset: bool = True):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.env = env
        self.decode = decode
        self.horizon = int(horizon)
        self.auto_reset = auto_reset
        self.rng = np.random.default_rng(seed)
        self.num_envs = int(env.num_envs)
        self.obs: np.ndarray | None = None
        self.alive = np.zeros(self.num_envs, dtype=bool)
        self.ep_return = np.zeros(self.num_envs, dtype=np.float64)
        self.ep_length = np.zeros(self.num_envs, dtype=np.int64)

    def _seed(self) -> int:
        return int(self.rng.integers(0, 2**31 - 1))

    def reset(self) -> np.ndarray:
        """Reset every env (a fresh seed from the collector's Generator)."""
        self.obs = np.asarray(self.env.reset(seed=self._seed()), dtype=np.float32).copy()
        self.alive[:] = True
        self.ep_return[:] = 0.0
        self.ep_length[:] = 0
        return self.obs

    @torch.no_grad()
    def step(self, select: Selector, codebook: torch.Tensor) -> tuple[Batch, list[EpisodeStats]]:
        """Run one skill in every live env; return its transitions and the episodes that ended.

        ``codebook`` (K, Dz) maps skill indices to decoder inputs (the fine-tuned codebook in
        RL). Transitions are returned only for envs that were live at the skill's start.
        """
        if self.obs is None:
            self.reset()
        n_env, live = self.num_envs, self.alive.copy()
        obs0 = self.obs.copy()
        skill = np.asarray(select(obs0)).astype(np.int64).reshape(n_env)
        if skill.min() < 0 or skill.max() >= len(codebook):
            raise SkillTreeError(f"selector returned skill indices outside [0, {len(codebook)})")
        z = codebook.detach()[torch.from_numpy(skill)]

        running = live.copy()
        reward = np.zeros(n_env, dtype=np.float64)
        n_steps = np.zeros(n_env, dtype=np.int32)
        terminated = np.zeros(n_env, dtype=bool)
        truncated = np.zeros(n_env, dtype=bool)
        next_obs = obs0.copy()
        final_completed = np.zeros(n_env, dtype=np.int64)
        final_subtasks: np.ndarray | None = None
        for _ in range(self.horizon):
            if not running.any():
                break
            action = self.decode(torch.from_numpy(next_obs.copy()), z)
            action = action.detach().cpu().numpy().astype(np.float32)
            obs2, r, te, tr, info = self.env.step(action)
            obs2 = np.asarray(obs2, dtype=np.float32)
            te, tr = np.asarray(te, dtype=bool), np.asarray(tr, dtype=bool)
            reward[running] += np.asarray(r, dtype=np.float64)[running]
            n_steps[running] += 1
            next_obs[running] = obs2[running]
            ended = running & (te | tr)
            terminated |= running & te
            truncated |= running & tr
            if ended.any():
                done_now = np.asarray(info.get("subtask_done", np.zeros((n_env, 0), bool)), bool)
                if final_subtasks is None:
                    final_subtasks = np.zeros_like(done_now)
                final_subtasks[ended] = done_now[ended]
                completed = np.asarray(info.get("num_completed", np.zeros(n_env)), np.int64)
                final_completed[ended] = completed[ended]
            running &= ~(te | tr)

        self.ep_return[live] += reward[live]
        self.ep_length[live] += n_steps[live]
        ended = live & (terminated | truncated)
        episodes = [
            EpisodeStats(int(final_completed[i]), int(self.ep_length[i]), float(self.ep_return[i]),
                         bool(terminated[i]), final_subtasks[i].copy())
            for i in np.flatnonzero(ended)
        ]
        batch = Batch(obs0[live], skill[live], reward[live].astype(np.float32), next_obs[live],
                      terminated[live], truncated[live], n_steps[live])

        self.obs = next_obs
        if ended.any():
            if self.auto_reset:
                fresh = np.asarray(self.env.reset(seed=self._seed(), mask=ended), np.float32)
                self.obs[ended] = fresh[ended]
                self.ep_return[ended] = 0.0
                self.ep_length[ended] = 0
            else:
                self.alive[ended] = False
        return batch, episodes

    # -- checkpointing --------------------------------------------------------------------------
    @property
    def exact_state(self) -> bool:
        """Whether `state` captures in-flight episodes exactly (the env exposes its state)."""
        return hasattr(self.env, "get_state") and hasattr(self.env, "set_state")

    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, JSON) of the rollout in progress, env state included when available."""
        if self.obs is None:
            self.reset()
        arrays = {"obs": self.obs, "alive": self.alive, "ep_return": self.ep_return,
                  "ep_length": self.ep_length}
        meta: dict[str, Any] = {"rng": numpy_rng_state(self.rng), "exact": self.exact_state,
                                "env_json": {}}
        if self.exact_state:
            for key, value in self.env.get_state().items():
                if isinstance(value, np.ndarray):
                    arrays[f"env.{key}"] = value
                else:
                    meta["env_json"][key] = value
        return {k: np.array(v) for k, v in arrays.items()}, meta

    def load_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore `state` output. Without env state the envs are reset (documented inexact)."""
        self.rng = restore_numpy_rng(meta["rng"])
        if meta.get("exact") and self.exact_state:
            env_state = {k[4:]: v for k, v in arrays.items() if k.startswith("env.")}
            env_state.update(meta.get("env_json", {}))
            self.env.set_state(env_state)
            self.obs = np.array(arrays["obs"], dtype=np.float32)
            self.alive = np.array(arrays["alive"], dtype=bool)
            self.ep_return = np.array(arrays["ep_return"], dtype=np.float64)
            self.ep_length = np.array(arrays["ep_length"], dtype=np.int64)
        else:
            self.reset()


# -- evaluation ---------------------------------------------------------------------------------
def run_episodes(env: VectorEnv, decode: Decoder, codebook: torch.Tensor, select: Selector,
                 num_episodes: int, horizon: int = 10, seed: int = 0,
                 max_high_steps: int = 100_000) -> list[EpisodeStats]:
    """Exactly ``num_episodes`` episodes, in rounds of N envs started together.

    Whole rounds (not first-finished episodes) keep the sample unbiased: short (successful)
    episodes would otherwise be over-represented. The same ``seed`` gives the same start states.
    """
    collector = HierarchicalCollector(env, decode, horizon, seed=seed, auto_reset=False)
    episodes: list[EpisodeStats] = []
    while len(episodes) < num_episodes:
        collector.reset()
        done: list[tuple[int, EpisodeStats]] = []
        for _ in range(max_high_steps):
            if not collector.alive.any():
                break
            live_idx = np.flatnonzero(collector.alive)
            _, ended = collector.step(select, codebook)
            ended_idx = [i for i in live_idx if not collector.alive[i]]
            done += list(zip(ended_idx, ended, strict=True))
        else:
            raise SkillTreeError(f"evaluation episodes did not end within {max_high_steps} "
                                 f"high-level steps; does the env truncate?")
        episodes += [ep for _, ep in sorted(done, key=lambda t: t[0])]
    return episodes[:num_episodes]


def summarize(episodes: Sequence[EpisodeStats],
              subtask_names: Sequence[str] | None = None) -> dict[str, float]:
    """ACS mean/std, per-subtask success rates, mean length and return, as flat scalars."""
    acs = np.array([e.num_completed for e in episodes], dtype=np.float64)
    out = {"acs_mean": float(acs.mean()), "acs_std": float(acs.std()),
           "length_mean": float(np.mean([e.length for e in episodes])),
           "return_mean": float(np.mean([e.episode_return for e in episodes])),
           "terminated_rate": float(np.mean([e.terminated for e in episodes])),
           "episodes": float(len(episodes))}
    done = np.stack([e.subtask_done for e in episodes]).astype(np.float64)
    names = list(subtask_names) if subtask_names is not None else [
        str(i) for i in range(done.shape[1])]
    if len(names) != done.shape[1]:
        raise ValueError(f"{len(names)} subtask names for {done.shape[1]} subtask columns")
    for j, name in enumerate(names):
        out[f"success/{name}"] = float(done[:, j].mean())
    return out


# -- selectors ----------------------------------------------------------------------------------
def sample_categorical(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of ``probs`` (N, K), by inverse CDF with one uniform per row."""
    cdf = np.cumsum(probs.astype(np.float64), axis=1)
    u = rng.random(len(probs))[:, None] * cdf[:, -1:]
    return np.minimum((cdf <= u).sum(1), probs.shape[1] - 1).astype(np.int64)


Routing = Literal["sample", "argmax", "hard"]


def tree_selector(tree: SoftDecisionTree, normalize: Callable[[torch.Tensor], torch.Tensor],
                  routing: Routing, rng: np.random.Generator | None = None,
                  rule: HardRule = "most_probable") -> Selector:
    """A selector acting with a soft tree on normalised observations.

    ``sample``: k ~ the soft mixture (training, "soft" evaluation; needs ``rng``); ``argmax``:
    the soft mixture's most likely skill; ``hard``: route to one leaf by ``rule`` and take that
    leaf's most likely skill (the explainable deterministic tree).
    """
    if routing == "sample" and rng is None:
        raise ValueError("routing='sample' needs an rng")
    if routing not in ("sample", "argmax", "hard"):
        raise ValueError(f"routing must be 'sample', 'argmax' or 'hard', got {routing!r}")

    @torch.no_grad()
    def select(obs: np.ndarray) -> np.ndarray:
        x = normalize(torch.as_tensor(obs, dtype=torch.float32))
        if routing == "hard":
            return tree.hard_log_probs(x, rule).argmax(1).numpy()
        probs = tree.probs(x)
        if routing == "argmax":
            return probs.argmax(1).numpy()
        return sample_categorical(probs.numpy(), rng)

    return select


def mixture_selector(policy: SoftDecisionTree, prior: SoftDecisionTree,
                     normalize: Callable[[torch.Tensor], torch.Tensor], prior_mix: float,
                     rng: np.random.Generator) -> Selector:
    """Training exploration: k ~ (1 - prior_mix) * policy(k | s) + prior_mix * prior(k | s),
    one uniform per row as `tree_selector`'s ``sample`` (`TrainConfig.prior_mix`)."""
    if not 0.0 <= prior_mix < 1.0:
        raise ValueError(f"prior_mix must be in [0, 1), got {prior_mix}")

    @torch.no_grad()
    def select(obs: np.ndarray) -> np.ndarray:
        x = normalize(torch.as_tensor(obs, dtype=torch.float32))
        probs = (1.0 - prior_mix) * policy.probs(x) + prior_mix * prior.probs(x)
        return sample_categorical(probs.numpy(), rng)

    return select


def fixed_selector(skill: int) -> Selector:
    """Always the same skill (the skill x subtask matrix)."""
    return lambda obs: np.full(len(obs), skill, dtype=np.int64)
