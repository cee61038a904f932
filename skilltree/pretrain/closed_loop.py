"""The closed-loop check of Stage 1: do the learned skills, executed by the decoder in the
environment, redo what the demonstrations did?

Reconstruction loss scores the decoder on demonstration states only; executing the skills from
the demonstrations' own start states also exposes compounding errors, which is what Stage 2's
policy will face.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from skilltree.data.episode import Episode
from skilltree.data.windows import window_at
from skilltree.envs.minikitchen import SUBTASKS, BatchedMiniKitchen
from skilltree.errors import DatasetError
from skilltree.models.skill_model import SkillModel

MAX_ENVS = 64
"""Demonstrations replayed together at most: each needs its own env, and a MuJoCo env's memory
is that of a whole scene."""


def _default_env_factory(num_envs: int, max_steps: int) -> Any:
    return BatchedMiniKitchen(num_envs=num_envs, tasks=(), max_episode_steps=max_steps, seed=0)


def _subtask_names(n: int) -> list[str]:
    if len(SUBTASKS) == n:
        return list(SUBTASKS)
    return [f"subtask_{j}" for j in range(n)]


def _has_seeded_reset(env: Any) -> bool:
    """Whether `env.reset_to_seeds` works: a `ParallelEnv` has it only for families seeded
    per env."""
    seeding = getattr(env, "seeding", None)
    if seeding is not None and not hasattr(seeding, "plan_reset_to_seeds"):
        return False
    return callable(getattr(env, "reset_to_seeds", None))


Policy = Callable[[np.ndarray, int, slice], np.ndarray]
"""`policy(obs, t, rows) -> actions`: the (len(rows), act_dim) actions at step t of the
demonstrations `rows` (a slice into the list given to `closed_loop_replay`), from their envs'
current observations."""


def _checked_demos(episodes: Sequence[Episode], horizon: int) -> list[Episode]:
    return [ep for ep in episodes if ep.length >= horizon]


def seeded_starts(episodes: Sequence[Episode], horizon: int) -> int:
    """How many of the demonstrations `closed_loop_check` replays record a reset seed (so can
    be restarted exactly): a report made from a copy of the data with another count is stale."""
    return sum(ep.reset_seed is not None for ep in _checked_demos(episodes, horizon))


@torch.no_grad()
def closed_loop_check(
    skill_model: SkillModel,
    episodes: Sequence[Episode],
    env_factory: Callable[[int, int], Any] | None = None,
    subtask_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Re-execute demonstrations as skill sequences and count the subtasks done again.

    For each demonstration (T actions): encode the consecutive windows t = 0, h, 2h, ... (the last,
    partial one is encoded from the window ending at T; each with the encoder's context), then
    run the decoder from the demonstration's first state for T steps, switching skill every h
    steps, all demonstrations batched, and score it with `closed_loop_replay`, whose report this
    is, plus the number of distinct skills the demonstrations were encoded with (`skills_used`).

    `env_factory(num_envs, max_episode_steps)` must return a batched env with
    `reset_to_observations(obs)`, `step(actions) -> (obs, r, term, trunc, info)` and
    `info["subtask_done"]` (N, S); default: MiniKitchen in play mode.
    """
    h = skill_model.config.horizon
    demos = _checked_demos(episodes, h)
    if not demos:
        raise DatasetError(f"closed_loop_check: no episode with at least h={h} actions")
    n = len(demos)
    lengths = np.array([ep.length for ep in demos])

    # Skill index of every executed segment j of every demo, encoded in one batch.
    n_seg = (lengths + h - 1) // h
    starts = [
        min(j * h, int(length) - h)
        for length, s in zip(lengths, n_seg, strict=True)
        for j in range(int(s))
    ]
    owners = np.repeat(np.arange(n), n_seg)
    c = skill_model.config.encoder_window
    windows = [window_at(demos[i], t, c) for i, t in zip(owners, starts, strict=True)]
    obs_w = np.stack([w[0] for w in windows])
    act_w = np.stack([w[1] for w in windows])
    was_training = skill_model.training
    skill_model.eval()
    seg_idx = skill_model.skill_index(torch.from_numpy(obs_w), torch.from_numpy(act_w))
    table = torch.zeros(n, int(n_seg.max()), dtype=torch.long)
    seg_pos = np.concatenate([np.arange(s) for s in n_seg])
    table[torch.from_numpy(owners), torch.from_numpy(seg_pos)] = seg_idx

    def skills(obs: np.ndarray, t: int, rows: slice) -> np.ndarray:
        z = skill_model.codebook[table[rows, min(t // h, table.shape[1] - 1)]]
        return skill_model.decode(torch.from_numpy(np.asarray(obs, dtype=np.float32)), z).numpy()

    try:
        report = closed_loop_replay(demos, skills, env_factory, subtask_names)
    finally:
        skill_model.train(was_training)
    report["seeded_starts"] = seeded_starts(demos, h)
    return report | {"skills_used": int(torch.unique(seg_idx).numel())}


def closed_loop_replay(
    episodes: Sequence[Episode],
    policy: Policy,
    env_factory: Callable[[int, int], Any] | None = None,
    subtask_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run `policy` from each demonstration's first state for its length; count the subtasks
    it completes again.

    Each env is reset to the demonstration's first state, all demonstrations batched. The
    reset is exact (`reset_to_seeds`) where the demonstration has a `reset_seed`, the env has
    that method and the seeded reset reproduces the recorded first observation; otherwise it
    is from the observation (`reset_to_observations`), which misses what the observation does
    not show (object velocities, simulator noise). The demonstration's own completions come
    from replaying its recorded actions open loop from the same start state; where the data
    records its completions (`extras["subtask_done"]`), the report says how many of them this
    reference recovers. Reported: the fraction of (demonstration, subtask) completions that
    the policy also achieves (within the demonstration's length), overall, per subtask and by
    the position of the subtask in the demonstration's completion order; the fraction of
    demonstrations fully reproduced; extra completions; the number of exact restarts. Any
    policy is scored the same way, so a skill decoder and a reference policy (e.g. one told
    the expert's labels) are measured by one protocol.

    `env_factory` as in `closed_loop_check`.
    """
    demos = [ep for ep in episodes if ep.length > 0]
    if not demos:
        raise DatasetError("closed_loop_replay: no episode with at least one action")
    n = len(demos)
    lengths = np.array([ep.length for ep in demos])
    t_max = int(lengths.max())
    make_env = env_factory or _default_env_factory

    first_obs = np.stack([ep.observations[0] for ep in demos]).astype(np.float32)
    seeds = np.array([-1 if ep.reset_seed is None else ep.reset_seed for ep in demos])
    exact = np.zeros(n, dtype=bool)
    padded_actions = np.zeros((n, t_max, demos[0].actions.shape[1]), dtype=np.float32)
    for i, ep in enumerate(demos):  # what was executed, where the labels are not that
        padded_actions[i, : ep.length] = ep.extras.get("executed_actions", ep.actions)

    def start(env: Any, rows: slice) -> np.ndarray:
        """Reset the batch to the demonstrations' first states; mark the exact ones."""
        seeded = seeds[rows] >= 0
        if not (seeded.any() and _has_seeded_reset(env)):
            return env.reset_to_observations(first_obs[rows])
        # The masked call draws what an unmasked one draws, so unseeded rows get the same noise.
        env.reset_to_observations(first_obs[rows], mask=~seeded)
        obs = env.reset_to_seeds(np.where(seeded, seeds[rows], 0), mask=seeded)
        same = np.all(np.abs(obs - first_obs[rows]) <= 1e-6, axis=1)
        exact[rows] = seeded & same
        if (seeded & ~same).any():  # another env than the recording one: no exact start
            obs = env.reset_to_observations(first_obs[rows], mask=seeded & ~same)
        return obs

    def run(act: Policy) -> np.ndarray:
        """(N, S) step at which each subtask was first completed within the demo's length, or
        -1 if it was not; demos in batches of at most MAX_ENVS envs, each closed after use."""
        parts = []
        for lo in range(0, n, MAX_ENVS):
            rows = slice(lo, min(n, lo + MAX_ENVS))
            steps = int(lengths[rows].max())
            env = make_env(rows.stop - rows.start, steps + 1)
            try:
                obs = start(env, rows)
                first = None
                for t in range(steps):
                    obs, _, _, _, info = env.step(act(obs, t, rows))
                    done = np.asarray(info["subtask_done"], dtype=bool)
                    if first is None:
                        first = np.full(done.shape, -1, dtype=np.int64)
                    first[done & (first < 0) & (t < lengths[rows])[:, None]] = t
            finally:
                if hasattr(env, "close"):
                    env.close()
            parts.append(first)
        return np.concatenate(parts)

    demo_first = run(lambda obs, t, rows: padded_actions[rows, t])
    policy_first = run(policy)
    demo_done, policy_done = demo_first >= 0, policy_first >= 0

    # Rate by position in the demonstration's own completion order: a failed early subtask
    # leaves the later steps acting from states the demonstration never visited.
    order = np.argsort(np.where(demo_done, demo_first, np.iinfo(np.int64).max), axis=1)
    by_order = []
    for r in range(min(order.shape[1], int(demo_done.sum(1).max(initial=0)))):
        j = order[:, r]
        has = demo_done[np.arange(n), j]
        by_order.append(float(policy_done[np.arange(n), j][has].mean()) if has.any() else None)

    names = list(subtask_names) if subtask_names is not None else _subtask_names(demo_done.shape[1])
    wanted = demo_done.sum()
    hit = (demo_done & policy_done).sum()
    per_subtask = {
        name: {
            "demos": int(demo_done[:, j].sum()),
            "reproduced": int((demo_done & policy_done)[:, j].sum()),
            "rate": float((demo_done & policy_done)[:, j].sum() / demo_done[:, j].sum())
            if demo_done[:, j].any()
            else None,
        }
        for j, name in enumerate(names)
    }
    full = np.all(policy_done | ~demo_done, axis=1)[demo_done.any(1)]  # 0 of 0 is no success
    recorded: dict[str, Any] = {}
    if all("subtask_done" in ep.extras for ep in demos):
        rec = np.stack([np.asarray(ep.extras["subtask_done"], dtype=bool).any(0) for ep in demos])
        if rec.shape == demo_done.shape:
            recorded = {"recorded_completions": int(rec.sum()),
                        "reference_recovers": int((rec & demo_done).sum())}
    return {
        "episodes": n,
        "exact_starts": int(exact.sum()),
        **recorded,
        "demo_completions": int(wanted),
        "reproduced_completions": int(hit),
        "reproduction_rate": float(hit / wanted) if wanted else None,
        "episodes_fully_reproduced": float(full.mean()) if full.size else None,
        "extra_completions": int((policy_done & ~demo_done).sum()),
        "per_subtask": per_subtask,
        "rate_by_completion_order": by_order,
    }
