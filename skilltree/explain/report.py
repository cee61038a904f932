"""The `explain` stage: measurements behind the figures, and the figures themselves.

- the skill x subtask matrix (the paper's): fix the high-level policy to one skill for whole
  episodes and measure each subtask's success rate, for every skill;
- demonstrator-label counts: which subtask the scripted expert was doing in the dataset windows
  that the encoder assigns to each skill (labels are only read here, never trained on);
- one recorded episode: the skill chosen at each high-level step, with subtask completions;
- decision paths of the distilled tree for chosen states, in words.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree.data.episode import Episode
from skilltree.data.windows import window_at
from skilltree.errors import SkillTreeError
from skilltree.rl.rollout import Selector, fixed_selector, run_episodes


def skill_subtask_matrix(
    env: Any,
    decode: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    codebook: torch.Tensor,
    episodes_per_skill: int,
    horizon: int,
    seed: int,
) -> np.ndarray:
    """(K, S) success rate of every subtask when the policy always picks skill k.

    `env` should be the task-free play environment so that every subtask counts, in any order.
    """
    rows = []
    for k in range(len(codebook)):
        eps = run_episodes(env, decode, codebook, fixed_selector(k), episodes_per_skill,
                           horizon, seed=seed)
        rows.append(np.mean([e.subtask_done for e in eps], axis=0))
    return np.stack(rows).astype(np.float64)


@torch.no_grad()
def demonstrator_label_counts(
    skill_model: Any, episodes: Sequence[Episode], num_subtasks: int, max_windows: int
) -> np.ndarray:
    """(K, S) how often windows whose majority expert label is subtask s were coded as skill k.

    Windows are the non-overlapping h-step windows of each episode (t = 0, h, 2h, ...).
    """
    h = skill_model.config.horizon
    obs_w, act_w, lab_w = [], [], []
    for ep in episodes:
        if ep.subtasks is None:
            continue
        for t in range(0, ep.length - h + 1, h):
            obs, act = window_at(ep, t, skill_model.config.encoder_window)
            obs_w.append(obs)
            act_w.append(act)
            lab_w.append(ep.subtasks[t : t + h])
            if len(obs_w) >= max_windows:
                break
        if len(obs_w) >= max_windows:
            break
    k = int(skill_model.codebook.shape[0])
    counts = np.zeros((k, num_subtasks), dtype=np.int64)
    if not obs_w:
        return counts
    obs = torch.as_tensor(np.stack(obs_w), dtype=torch.float32)
    act = torch.as_tensor(np.stack(act_w), dtype=torch.float32)
    skills = skill_model.skill_index(obs, act).numpy()
    for skill, labels in zip(skills, lab_w, strict=True):
        valid = labels[labels >= 0]
        if valid.size:
            counts[skill, np.bincount(valid, minlength=num_subtasks).argmax()] += 1
    return counts


@dataclass(frozen=True)
class RecordedEpisode:
    """One episode seen at the high level."""

    states: np.ndarray
    """(T, D) state at each high-level step."""
    skills: np.ndarray
    """(T,) skill chosen at each high-level step."""
    completions: list[tuple[int, str]]
    """(high-level step during which it happened, subtask name), in order."""
    num_completed: int
    """Subtasks completed in the task's order (the episode's ACS)."""
    env_steps: np.ndarray
    """(T + 1,) env steps before each high-level step; the last entry is the episode's
    length."""
    snapshots: list[dict[str, np.ndarray]] | None = None
    """With `snapshots=True`: the env's `get_state()` at the start of each high-level step
    and at the end (T + 1 entries), for drawing the episode (`explain.filmstrip`)."""


@torch.no_grad()
def record_episode(
    env: Any,
    decode: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    codebook: torch.Tensor,
    select: Selector,
    horizon: int,
    seed: int,
    snapshots: bool = False,
) -> RecordedEpisode:
    """Run one episode in a 1-env batched environment, recording every high-level decision
    (and, with `snapshots`, the simulator state at each, from `env.get_state()`)."""
    obs = env.reset(seed=seed)
    names = list(env.subtasks)
    done_before = np.zeros(len(names), dtype=bool)
    states, skills, completions, env_steps = [], [], [], []
    shots: list[dict[str, np.ndarray]] = []
    num_completed, finished, hl_step, t = 0, False, 0, 0

    def snapshot() -> None:
        if snapshots:
            shots.append({k: np.asarray(v)[0].copy() for k, v in env.get_state().items()})

    while not finished:
        k = int(np.asarray(select(obs))[0])
        states.append(obs[0].copy())
        skills.append(k)
        env_steps.append(t)
        snapshot()
        z = codebook[torch.tensor([k])]
        for _ in range(horizon):
            action = decode(torch.as_tensor(obs, dtype=torch.float32), z).numpy()
            obs, _, terminated, truncated, info = env.step(action)
            t += 1
            now = np.asarray(info["subtask_done"][0], dtype=bool)
            for j in np.flatnonzero(now & ~done_before):
                completions.append((hl_step, names[j]))
            done_before = now
            num_completed = int(info["num_completed"][0])
            if terminated[0] or truncated[0]:
                finished = True
                break
        hl_step += 1
    env_steps.append(t)
    snapshot()
    return RecordedEpisode(np.stack(states), np.array(skills), completions, num_completed,
                           np.array(env_steps), shots if snapshots else None)


def load_states_file(path: Path, obs_dim: int) -> np.ndarray:
    """States (N, obs_dim) from .npy (no pickle), .csv (header optional) or .json (lists)."""
    path = Path(path)
    if not path.exists():
        raise SkillTreeError(f"{path}: states file not found")
    try:
        if path.suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif path.suffix == ".json":
            arr = np.asarray(json.loads(path.read_text()), dtype=np.float64)
        else:
            text = path.read_text().splitlines()
            skip = 1 if text and any(c.isalpha() for c in text[0]) else 0
            arr = np.loadtxt(path, delimiter=",", skiprows=skip, ndmin=2)
    except Exception as exc:
        raise SkillTreeError(f"{path}: cannot read states ({exc})") from None
    arr = np.atleast_2d(np.asarray(arr, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != obs_dim:
        raise SkillTreeError(f"{path}: field 'states': expected shape (N, {obs_dim}), got "
                             f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SkillTreeError(f"{path}: field 'states': contains NaN or inf")
    return arr
