"""The label oracle: how much of held-out play a policy told the demonstrator's subtask
reproduces in closed loop, against the same policy told nothing (Franka Kitchen, CALVIN-like,
Office-like).

    python benchmarks/label_oracle.py [--env kitchen-mkbl|calvin|office] --episodes 660
        --held-out 90 --seed 0 --out DIR [--demonstrator plan|feedback] [--noise S]
        [--clean-actions] [--oracle-backoff random|home] [--train-episodes N]
        [--demos N] [--steps N]
        [--batch-size N] [--lr LR] [--label-every H] [--label-timing clock|progress|synced]
        [--previous-action] [--relational-features] [--target-features]
        [--label-input concat|gated|bilinear] [--bc-seed N] [--policies label no_label]

The play data is the project's own (`skilltree collect --env ENV`, reused when a dataset with the
same id exists under the dataset root). Whole trajectories are split as Stage 1 splits
them (`split_by_trajectory`, seed --seed), so with `--pretrain.val-fraction` equal to
held-out / episodes and the same seed, `skilltree pretrain` holds out the same demonstrations.
Two plain 2 x 256 MLP behaviour-cloning policies are fitted on the training trajectories: one
given (observation, one-hot of the expert's label at that step, idle included), one given the
observation alone. Both are then scored by Stage 1's closed-loop protocol
(`skilltree.pretrain.closed_loop_replay`) on the held-out demonstrations, the labelled policy told
the demonstration's label at each step (or, with --label-every h, the majority label of each
h-step segment, as a code is chosen per segment; or, with --label-timing progress|synced, labels
timed by the policy's own completions, so that a policy slower than the demonstration is not told
the next subtask before it has finished the current one: `EventLabels`). A code that carried
the subtask should approach the labelled policy. With --target-features (Office-like only) the
labelled policy also reads its subtask's geometry, picked out of the observation by the label:
the labelled cube's offset from the effector and its yaw relative to the gripper's (modulo the
cube's quarter-turn symmetry), and the target's offset from the effector and from the cube.
With --relational-features (Office-like only) every policy also reads the same geometry for
every cube, container and pair of cubes, unselected (`skilltree.envs.cube.relational_features`):
what a skill decoder could read without being told the subtask. Writes DIR/label_oracle.json
(sizes, phase wall times, held-out action R^2, the closed-loop reports) and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from skilltree.baselines.spirl import ObsNormalizer  # noqa: E402
from skilltree.collect import collect  # noqa: E402
from skilltree.config.collect import CollectConfig  # noqa: E402
from skilltree.config.presets import PRESETS  # noqa: E402
from skilltree.data.episode import Episode  # noqa: E402
from skilltree.data.windows import split_by_trajectory  # noqa: E402
from skilltree.envs import ARM_ACTION_DIMS  # noqa: E402
from skilltree.envs.factory import load_play_data, make_env  # noqa: E402
from skilltree.io import write_json  # noqa: E402
from skilltree.pretrain import closed_loop_replay  # noqa: E402
from skilltree.rl.critic import mlp  # noqa: E402
from skilltree.subtasks import FAMILY_SUBTASKS  # noqa: E402
from skilltree.threads import torch_threads  # noqa: E402


def label_one_hot(labels: np.ndarray, num_subtasks: int) -> np.ndarray:
    """(T, S + 1) one-hot of expert labels in -1..S-1 (the last column is idle, -1)."""
    out = np.zeros((labels.shape[0], num_subtasks + 1), dtype=np.float32)
    out[np.arange(labels.shape[0]), np.where(labels < 0, num_subtasks, labels)] = 1.0
    return out


class BCPolicy(torch.nn.Module):
    """tanh(MLP([normalised obs, optional label one-hot])): a deterministic BC policy. With
    `gated`, the one-hot instead picks the first layer's weights (one per label): a label that
    selects which features matter, as an object's identity does, is then a linear choice. With
    `bilinear`, the first layer reads the concatenation plus the label's own (zero-initialised)
    linear map of the observation (`skilltree.models.decoder.SkillDecoder`'s bilinear input)."""

    def __init__(self, normalizer: ObsNormalizer, extra_dim: int, act_dim: int, hidden: int,
                 layers: int, gated: bool = False, bilinear: bool = False):
        super().__init__()
        self.normalizer = normalizer
        obs_dim = normalizer.mean.shape[0]
        self.gated = gated and extra_dim > 0
        self.bilinear = bilinear and extra_dim > 0
        if self.bilinear:
            self.first = torch.nn.Linear(obs_dim + extra_dim, hidden)
            self.first_w = torch.nn.Parameter(torch.zeros(extra_dim, obs_dim, hidden))
            self.net = torch.nn.Sequential(torch.nn.ReLU(), mlp(hidden, hidden, layers - 1,
                                                                act_dim))
        elif self.gated:
            self.first_w = torch.nn.Parameter(
                torch.randn(extra_dim, obs_dim, hidden) / np.sqrt(obs_dim))
            self.first_b = torch.nn.Parameter(torch.zeros(extra_dim, hidden))
            self.net = torch.nn.Sequential(torch.nn.ReLU(), mlp(hidden, hidden, layers - 1,
                                                                act_dim))
        else:
            self.net = mlp(obs_dim + extra_dim, hidden, layers, act_dim)

    def forward(self, obs: np.ndarray | torch.Tensor, extra: torch.Tensor | None) -> torch.Tensor:
        x = self.normalizer(obs)
        if self.bilinear:
            assert extra is not None
            outer = (extra[:, :, None] * x[:, None, :]).flatten(1)  # as SkillDecoder does
            x = self.first(torch.cat([x, extra], dim=-1)) + outer @ self.first_w.flatten(0, 1)
        elif self.gated:
            assert extra is not None
            label = extra.argmax(-1)  # a one-hot: pick its label's weights
            x = torch.bmm(x.unsqueeze(1), self.first_w[label]).squeeze(1) + self.first_b[label]
        elif extra is not None:
            x = torch.cat([x, extra], dim=-1)
        return torch.tanh(self.net(x))


def fit_bc(obs: np.ndarray, act: np.ndarray, extra: np.ndarray | None, args: argparse.Namespace
           ) -> tuple[BCPolicy, list[float]]:
    """Mean-squared-error BC on (obs, extra) -> clipped action, Adam with a cosine schedule."""
    torch.manual_seed(args.bc_seed)
    normalizer = ObsNormalizer(obs.shape[1]).fit(obs)
    policy = BCPolicy(normalizer, 0 if extra is None else extra.shape[1], act.shape[1],
                      args.hidden, args.layers, gated=args.label_input == "gated",
                      bilinear=args.label_input == "bilinear")
    opt = torch.optim.Adam(policy.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.steps, eta_min=0.05 * args.lr)
    x = torch.from_numpy(obs)
    e = None if extra is None else torch.from_numpy(extra)
    y = torch.from_numpy(np.clip(act, -1.0, 1.0))
    rng = np.random.default_rng(args.bc_seed + 1)
    losses, running = [], 0.0
    for step in range(args.steps):
        idx = torch.from_numpy(rng.integers(0, len(y), size=args.batch_size))
        loss = torch.nn.functional.mse_loss(policy(x[idx], None if e is None else e[idx]), y[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running += float(loss.detach())
        if (step + 1) % 1000 == 0:
            losses.append(running / 1000)
            running = 0.0
    return policy.eval(), losses


def label_index(one_hot: np.ndarray) -> np.ndarray:
    """The inverse of `label_one_hot`: (T,) labels in -1..S-1 (the last column is idle, -1)."""
    idx = one_hot.argmax(1)
    return np.where(idx == one_hot.shape[1] - 1, -1, idx)


def window_labels(labels: np.ndarray, every: int) -> np.ndarray:
    """Each step's label replaced by the majority label of its h-step segment, the segments as
    `closed_loop_check` executes skills (t = 0, h, 2h, ...; the last, partial one taken from the
    window ending at T): what a perfect code chosen per segment could say."""
    length = labels.shape[0]
    out = labels.copy()
    for lo in range(0, length, every):
        start = max(0, min(lo, length - every))
        votes = np.bincount(labels[start : start + every] + 1)
        out[lo : lo + every] = int(votes.argmax()) - 1
    return out


def first_events(ep: Episode) -> np.ndarray:
    """(S,) the step after which the demonstration first completed each subtask, -1 if never
    (`extras["subtask_done"]` holds the events after each step)."""
    done = np.asarray(ep.extras["subtask_done"], dtype=bool)
    return np.where(done.any(0), done.argmax(0), -1)


def completed_pursuits(ep: Episode) -> list[int]:
    """The subtasks a demonstration completed, in the order it pursued them: each run of one
    label whose recorded completion event comes inside the run (or right after its last step);
    idle runs and failed attempts are dropped."""
    first = first_events(ep)
    labels, out, start = ep.subtasks, [], 0
    while start < len(labels):
        j, end = int(labels[start]), start
        while end + 1 < len(labels) and labels[end + 1] == j:
            end += 1
        if j >= 0 and start <= first[j] <= end + 1 and j not in out:
            out.append(j)
        start = end + 1
    return out


class EventLabels:
    """Labels timed by the policy's own completions (`wrap(env)` records the env's completion
    events for `label(t, rows)`), so a policy slower or faster than the demonstration is never
    told a subtask before or after its turn.

    - ``progress``: the demonstration's completed subtasks in its order, each from the step
      after the policy completed the previous one (idle after the last); the demonstration's
      idle steps and the rest of each pursuit after its event are left out.
    - ``synced``: the demonstration's own label sequence on its own clock, held at each
      completed subtask's event while the policy has not completed it and moved on to the
      step after the event as soon as it has, so the rest of the pursuit and the idle steps
      are told as in the demonstration.
    """

    def __init__(self, demos: Sequence[Episode], num_subtasks: int, mode: str) -> None:
        self.mode, self.s = mode, num_subtasks
        self.order = [completed_pursuits(ep) for ep in demos]
        self.events = [first_events(ep)[o].tolist() for ep, o in zip(demos, self.order,
                                                                   strict=True)]
        self.labels = [np.asarray(ep.subtasks) for ep in demos]
        self.turn = np.zeros(len(demos), dtype=np.int64)
        self.clock = np.zeros(len(demos), dtype=np.int64)
        self.done: np.ndarray | None = None

    def wrap(self, env: Any) -> Any:
        labels = self

        class Recording:
            def __getattr__(self, name: str) -> Any:
                return getattr(env, name)

            def step(self, actions: np.ndarray) -> Any:
                out = env.step(actions)
                labels.done = np.asarray(out[4]["subtask_done"], dtype=bool)
                return out

        self.done = None
        return Recording()

    def label(self, t: int, rows: slice) -> np.ndarray:
        out = np.zeros((rows.stop - rows.start, self.s + 1), dtype=np.float32)
        for b, i in enumerate(range(rows.start, rows.stop)):
            if t == 0:
                self.turn[i] = self.clock[i] = 0
            order, events = self.order[i], self.events[i]
            while (self.done is not None and self.turn[i] < len(order)
                   and self.done[b, order[self.turn[i]]]):
                self.clock[i] = max(self.clock[i], events[self.turn[i]] + 1)
                self.turn[i] += 1
            if self.mode == "progress":
                told = order[self.turn[i]] if self.turn[i] < len(order) else -1
            else:
                told = int(self.labels[i][min(self.clock[i], len(self.labels[i]) - 1)])
                held = self.turn[i] < len(order) and self.clock[i] >= events[self.turn[i]]
                self.clock[i] += 0 if held else 1
            out[b, told if told >= 0 else self.s] = 1.0
        return out


def office_target_features(obs: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(T, 12) per step, for its Office-like subtask label (-1: zeros): the labelled cube minus
    the effector, cos / sin of 4x and the folded value of the cube's yaw minus the gripper's,
    the target minus the effector and minus the cube (put: the container's centre; stack: one
    cube height above the other cube; take: the cube itself, its random spot being unobserved);
    the label's selection of `cube.relational_features`."""
    from skilltree.envs.cube import RELATIONAL_FEATURES, relational_features
    from skilltree.subtasks import CUBE_SUBTASKS

    rel = relational_features(obs)
    at = {name: i for i, name in enumerate(RELATIONAL_FEATURES)}
    out = np.zeros((len(obs), 12), dtype=np.float32)
    for s in np.unique(labels[labels >= 0]):
        rows, words = labels == s, CUBE_SUBTASKS[s].split()
        x = words[2].lower()
        from_eff = rel[np.ix_(rows, [at[f"cube_{x}_from_effector_{a}"] for a in "xyz"])]
        turn = rel[np.ix_(rows, [at[f"cube_{x}_turn{f}"] for f in ("_cos4", "_sin4", "")])]
        if words[0] == "put":
            to_target = rel[np.ix_(rows, [at[f"container_{words[-1].lower()}_from_cube_{x}_{a}"]
                                          for a in "xyz"])]
        elif words[0] == "stack":
            to_target = rel[np.ix_(rows, [at[f"above_cube_{words[-1].lower()}_from_cube_{x}_{a}"]
                                          for a in "xyz"])]
        else:
            to_target = np.zeros_like(from_eff)
        out[rows] = np.concatenate([from_eff, turn, to_target + from_eff, to_target], axis=1)
    return out


def with_previous_action(ep: Episode) -> np.ndarray:
    """(T, obs + act) each step's observation and the action executed before it (zeros at the
    first step): the input of a policy that sees its own last action."""
    executed = np.asarray(ep.extras.get("executed_actions", ep.actions), dtype=np.float32)
    prev = np.concatenate([np.zeros_like(executed[:1]), executed[:-1]])
    return np.concatenate([ep.observations[:-1], prev], axis=1)


def steps_of(episodes: Sequence[Episode], num_subtasks: int, previous_action: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (s_t, a_t, one-hot label_t) of the episodes; s_t with the previous executed action
    appended when `previous_action`."""
    obs = np.concatenate([with_previous_action(ep) if previous_action else ep.observations[:-1]
                          for ep in episodes]).astype(np.float32)
    act = np.concatenate([ep.actions for ep in episodes]).astype(np.float32)
    lab = np.concatenate([label_one_hot(ep.subtasks, num_subtasks) for ep in episodes])
    return obs, act, lab


@torch.no_grad()
def action_r2(policy: BCPolicy, obs: np.ndarray, act: np.ndarray, extra: np.ndarray | None,
              family: str) -> dict[str, float]:
    """Held-out R^2 of the predicted actions (mean over dims), the arm's and the gripper's
    ("fingers") dims apart."""
    pred = policy(obs, None if extra is None else torch.from_numpy(extra)).numpy()
    target = np.clip(act, -1.0, 1.0)
    sse = ((pred - target) ** 2).sum(0)
    sst = ((target - target.mean(0)) ** 2).sum(0)
    r2 = 1.0 - sse / np.maximum(sst, 1e-12)
    arm = ARM_ACTION_DIMS[family]
    return {"arm": float(r2[:arm].mean()), "fingers": float(r2[arm:].mean()),
            "mse": float(((pred - target) ** 2).mean())}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python benchmarks/label_oracle.py")
    parser.add_argument("--env", default="kitchen-mkbl",
                        choices=[k for k, v in PRESETS.items() if v.family in ARM_ACTION_DIMS],
                        help="preset whose play data, play env and subtasks are used")
    parser.add_argument("--episodes", type=int, default=660,
                        help="play trajectories collected (`skilltree collect`, reused if present)")
    parser.add_argument("--data-seed", type=int, default=0, help="seed of the demonstrator")
    parser.add_argument("--demonstrator", choices=["plan", "feedback"], default="plan",
                        help="Franka Kitchen's demonstrator (collect.demonstrator)")
    parser.add_argument("--noise", type=float, default=None,
                        help="the demonstrator's action-noise scale (collect.noise)")
    parser.add_argument("--clean-actions", action="store_true",
                        help="labels before the demonstrator's noise (collect.clean_actions)")
    parser.add_argument("--oracle-backoff", choices=["random", "home"], default="random",
                        help="OGBench oracles' back-off after a subtask (collect.oracle_backoff)")
    parser.add_argument("--collect-workers", type=int, default=None,
                        help="processes generating the play data if it is missing")
    parser.add_argument("--held-out", type=int, default=90,
                        help="whole trajectories held out (Stage 1's split, seed --seed)")
    parser.add_argument("--train-episodes", type=int, default=None,
                        help="fit on only the first N training trajectories (default: all)")
    parser.add_argument("--demos", type=int, default=None,
                        help="score only the first N held-out demonstrations (default: all)")
    parser.add_argument("--score-dataset", default=None,
                        help="score the held-out demonstrations of this dataset id instead "
                             "(same split; e.g. another noise's data for the same chains)")
    parser.add_argument("--steps", type=int, default=20000, help="BC gradient steps")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--layers", type=int, default=2)
    parser.add_argument("--label-input", choices=["concat", "gated", "bilinear"],
                        default="concat",
                        help="concat: the one-hot joins the observation; gated: it picks the "
                             "first layer's weights; bilinear: both (BCPolicy)")
    parser.add_argument("--label-every", type=int, default=1,
                        help="in closed loop, tell the labelled policy the majority label of "
                             "each segment of this many steps (default 1: every step's label)")
    parser.add_argument("--label-timing", choices=["clock", "progress", "synced"],
                        default="clock",
                        help="clock: the demonstration's label at the same step; progress, "
                             "synced: timed by the policy's own completions (EventLabels)")
    parser.add_argument("--previous-action", action="store_true",
                        help="give the policies the action executed at the step before (in "
                             "closed loop their own): a trace of the demonstrator's hidden "
                             "reference")
    parser.add_argument("--target-features", action="store_true",
                        help="Office-like only: the labelled policy also reads the labelled "
                             "cube's and target's offsets (office_target_features)")
    parser.add_argument("--relational-features", action="store_true",
                        help="Office-like only: every policy also reads the scene's "
                             "label-free relational features (cube.relational_features)")
    parser.add_argument("--policies", nargs="+", choices=["label", "no_label"],
                        default=["label", "no_label"], help="which policies to fit and score")
    parser.add_argument("--seed", type=int, default=0, help="seed of the split and the envs")
    parser.add_argument("--bc-seed", type=int, default=None,
                        help="seed of the BC fits (initial weights, batches); default --seed")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.bc_seed = args.seed if args.bc_seed is None else args.bc_seed
    timings: dict[str, float] = {}
    preset = PRESETS[args.env]
    subtasks = list(FAMILY_SUBTASKS[preset.family])
    s = len(subtasks)

    t0 = time.perf_counter()
    info = collect(CollectConfig(episodes=args.episodes, seed=args.data_seed,
                                 noise=args.noise, clean_actions=args.clean_actions,
                                 oracle_backoff=args.oracle_backoff,
                                 workers=args.collect_workers, demonstrator=args.demonstrator),
                   preset.family, progress=False)
    data = load_play_data(preset, info["dataset_id"])
    timings["data_s"] = time.perf_counter() - t0
    fraction = args.held_out / len(data.episodes)
    train, held_out = split_by_trajectory(data.episodes, fraction, args.seed)
    train = train[: args.train_episodes] if args.train_episodes is not None else train
    if args.score_dataset is not None:
        scored = load_play_data(preset, args.score_dataset).episodes
        if len(scored) != len(data.episodes):
            raise SystemExit(f"--score-dataset {args.score_dataset}: {len(scored)} trajectories, "
                             f"not the {len(data.episodes)} of {info['dataset_id']}")
        held_out = split_by_trajectory(scored, fraction, args.seed)[1]
    demos = held_out[: args.demos] if args.demos is not None else held_out
    obs, act, lab = steps_of(train, s, args.previous_action)
    v_obs, v_act, v_lab = steps_of(held_out, s, args.previous_action)
    raw = obs.shape[1]
    if args.relational_features:
        if preset.family != "office" or args.previous_action:
            raise SystemExit("--relational-features: --env office, and no --previous-action")
        from skilltree.envs.cube import relational_features
        obs = np.concatenate([obs, relational_features(obs)], axis=1)
        v_obs = np.concatenate([v_obs, relational_features(v_obs)], axis=1)
    if args.target_features:
        if preset.family != "office" or args.previous_action or "no_label" in args.policies:
            raise SystemExit("--target-features: --env office, --policies label, and no "
                             "--previous-action")
        obs = np.concatenate([obs, office_target_features(obs[:, :raw], label_index(lab))], axis=1)
        v_obs = np.concatenate([v_obs, office_target_features(v_obs[:, :raw],
                                                              label_index(v_lab))], axis=1)

    policies: dict[str, BCPolicy] = {}
    result: dict[str, Any] = {
        "env": args.env,
        "demonstrator": args.demonstrator,
        "noise": args.noise,
        "clean_actions": args.clean_actions,
        "oracle_backoff": args.oracle_backoff,
        "dataset_id": info["dataset_id"],
        "dataset_generated": not info["skipped"],
        "score_dataset": args.score_dataset or info["dataset_id"],
        "val_fraction": fraction,
        "sizes": {"play_trajectories": len(data.episodes), "train_trajectories": len(train),
                  "train_steps": int(len(act)), "held_out_trajectories": len(held_out),
                  "demos_scored": len(demos)},
        "bc": {"hidden": args.hidden, "layers": args.layers, "steps": args.steps,
               "batch_size": args.batch_size, "lr": args.lr, "seed": args.bc_seed},
        "label_input": args.label_input,
        "label_every": args.label_every,
        "label_timing": args.label_timing,
        "previous_action": args.previous_action,
        "target_features": args.target_features,
        "relational_features": args.relational_features,
        "action_r2": {}, "train_loss_per_1000": {}, "closed_loop": {},
    }
    with torch_threads(1):
        for name, extra, v_extra in (("label", lab, v_lab), ("no_label", None, None)):
            if name not in args.policies:
                continue
            t0 = time.perf_counter()
            policies[name], result["train_loss_per_1000"][name] = fit_bc(obs, act, extra, args)
            timings[f"fit_{name}_s"] = time.perf_counter() - t0
            result["action_r2"][name] = action_r2(policies[name], v_obs, v_act, v_extra,
                                                  preset.family)
            print(f"fit {name}: {timings[f'fit_{name}_s']:.0f} s, held-out action R^2 "
                  f"{result['action_r2'][name]}", flush=True)

        lengths = np.array([ep.length for ep in demos])
        labels = np.stack([label_one_hot(np.pad(window_labels(ep.subtasks, args.label_every),
                                                (0, lengths.max() - ep.length), mode="edge"), s)
                           for ep in demos])

        timed = (None if args.label_timing == "clock"
                 else EventLabels(demos, s, args.label_timing))

        def act_with(name: str) -> Any:
            policy = policies[name]
            last = np.zeros((len(demos), act.shape[1]), dtype=np.float32)

            def told(t: int, rows: slice) -> np.ndarray:
                return labels[rows, t] if timed is None else timed.label(t, rows)

            def run(obs_now: np.ndarray, t: int, rows: slice) -> np.ndarray:
                label = told(t, rows) if name == "label" else None
                extra = None if label is None else torch.from_numpy(label)
                raw = np.asarray(obs_now, dtype=np.float32)
                x = raw
                if args.relational_features:
                    x = np.concatenate([x, relational_features(raw)], axis=1)
                if args.target_features:
                    x = np.concatenate([x, office_target_features(raw, label_index(label))],
                                       axis=1)
                if args.previous_action:
                    if t == 0:
                        last[rows] = 0.0
                    x = np.concatenate([x, last[rows]], axis=1)
                with torch.no_grad():
                    out = policy(x, extra).numpy()
                if args.previous_action:
                    last[rows] = out
                return out
            return run

        def factory(n: int, steps: int) -> Any:
            env = make_env(preset, n, args.seed, play=True, max_episode_steps=steps)
            return env if timed is None else timed.wrap(env)

        for name in policies:
            t0 = time.perf_counter()
            result["closed_loop"][name] = closed_loop_replay(
                demos, act_with(name), env_factory=factory, subtask_names=subtasks)
            timings[f"closed_loop_{name}_s"] = time.perf_counter() - t0
            report = result["closed_loop"][name]
            print(f"closed loop {name}: {report['reproduction_rate']:.3f} "
                  f"({report['reproduced_completions']}/{report['demo_completions']}), by "
                  f"position {report['rate_by_completion_order']}, "
                  f"{timings[f'closed_loop_{name}_s']:.0f} s", flush=True)
    result["timings_s"] = timings
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "label_oracle.json", result)
    print(json.dumps({k: result[k] for k in ("sizes", "action_r2", "timings_s")}, indent=1))
    return result


if __name__ == "__main__":
    main()
