"""What a Stage-1 skill model's codes know about the expert's subtask, on held-out windows.

    python benchmarks/kitchen_code_probe.py RUN_DIR --out DIR [--max-iter N] [--seed N]

RUN_DIR is a run whose `skilltree pretrain` finished. Its dataset and its trajectory split
(`pretrain.val_fraction`, the run's seed) are rebuilt from RUN_DIR/config.json, so probes are
fitted on windows of Stage 1's training trajectories and scored on windows of its held-out
ones. Windows are the non-overlapping h-step windows t = 0, h, 2h, ... (as the explain stage's
skill x subtask counts); a window's label is the expert's majority label over its h steps
(windows that are idle throughout are dropped). Reported: codebook usage and perplexity of the
held-out windows; normalised mutual information between code and label (and, for comparison,
the expert's phase and whether the fingers open); and the held-out
accuracy of a multinomial logistic regression predicting the label from (a) the code index
one-hot, (b) the encoder's pre-quantisation output z_e, (c) the window's first observation,
(d) the observation with the code one-hot, (e) the encoder's input (the window's h states and
actions, flattened), against always predicting the most frequent label, on all held-out windows
and on the first window of each label's stretch (where the next subtask is chosen, and the state
alone says least about it). Also the per-dimension
standard deviation of the training actions (the encoder sees them unnormalised). Writes
DIR/code_probe.json and prints a summary.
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
from sklearn.linear_model import LogisticRegression  # noqa: E402
from sklearn.metrics import normalized_mutual_info_score  # noqa: E402
from sklearn.preprocessing import StandardScaler  # noqa: E402

from skilltree.config.run import config_from_dict  # noqa: E402
from skilltree.data.episode import Episode  # noqa: E402
from skilltree.data.windows import split_by_trajectory, window_at  # noqa: E402
from skilltree.envs import ARM_ACTION_DIMS  # noqa: E402
from skilltree.envs.factory import load_play_data  # noqa: E402
from skilltree.io import read_json, write_json  # noqa: E402
from skilltree.models import vq  # noqa: E402
from skilltree.models.skill_model import SkillModel  # noqa: E402
from skilltree.pipeline.artifacts import skill_model as load_skill_model  # noqa: E402
from skilltree.runs import RunDir  # noqa: E402
from skilltree.subtasks import FAMILY_SUBTASKS  # noqa: E402


def labelled_windows(episodes: Sequence[Episode], h: int, num_subtasks: int, arm: int = 7,
                     steps: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(B, c + 1, obs) states, (B, c, act) actions (c = `steps`, the encoder's context, default
    h) and (B,) majority expert label (over its first h steps) of every
    non-overlapping window t = 0, h, 2h, ... that is not idle throughout; and per window its
    majority expert phase (where the expert records one: Franka Kitchen), whether it is the
    first window of its label's stretch (the episode's first, or its label differs from the
    previous kept window's), and the sign of its mean gripper action (the action dims after the
    first `arm`: closing or opening)."""
    obs_w, act_w, lab, phase, first, grip = [], [], [], [], [], []
    for ep in episodes:
        previous = None
        for t in range(0, ep.length - h + 1, h):
            labels = ep.subtasks[t : t + h]
            valid = labels[labels >= 0]
            if valid.size == 0:
                continue
            obs, act = window_at(ep, t, steps or h)
            obs_w.append(obs)
            act_w.append(act)
            lab.append(int(np.bincount(valid, minlength=num_subtasks).argmax()))
            if "phase" in ep.extras:  # Franka Kitchen's plan expert records its phase
                phase.append(int(np.bincount(ep.extras["phase"][t : t + h]).argmax()))
            first.append(lab[-1] != previous)
            grip.append(int(ep.actions[t : t + h, arm:].mean() > 0))
            previous = lab[-1]
    extra = {"phase": np.asarray(phase), "first": np.asarray(first, dtype=bool),
             "gripper_open": np.asarray(grip)}
    return (np.stack(obs_w).astype(np.float32), np.stack(act_w).astype(np.float32),
            np.asarray(lab, dtype=np.int64), extra)


@torch.no_grad()
def features(model: SkillModel, obs_w: np.ndarray, act_w: np.ndarray) -> dict[str, np.ndarray]:
    """The probes' inputs of each window (see the module docstring, (a)-(e))."""
    o, a = torch.from_numpy(obs_w), torch.from_numpy(act_w)
    z_e = model.encode(o, a)
    idx = vq.nearest_code(z_e, model.codebook).numpy()
    one_hot = np.eye(model.config.num_skills, dtype=np.float32)[idx]
    first = obs_w[:, 0]
    h = act_w.shape[1]
    window = np.concatenate([obs_w[:, :h].reshape(len(obs_w), -1),
                             np.clip(act_w, -1, 1).reshape(len(act_w), -1)], axis=1)
    return {"code_index": one_hot, "z_e": z_e.numpy(), "observation": first,
            "observation+code": np.concatenate([first, one_hot], axis=1),
            "encoder_input": window, "_idx": idx}


def probe(x: np.ndarray, y: np.ndarray, vx: np.ndarray, vy: np.ndarray, v_first: np.ndarray,
          max_iter: int, seed: int) -> dict[str, float]:
    """Standardised multinomial logistic regression: train and held-out accuracy, and the
    held-out accuracy on the first windows of each label's stretch alone."""
    scaler = StandardScaler().fit(x)
    clf = LogisticRegression(max_iter=max_iter, random_state=seed)
    clf.fit(scaler.transform(x), y)
    pred = clf.predict(scaler.transform(vx))
    return {"train_acc": float(clf.score(scaler.transform(x), y)),
            "held_out_acc": float((pred == vy).mean()),
            "held_out_acc_first_windows": float((pred == vy)[v_first].mean())}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python benchmarks/kitchen_code_probe.py")
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--max-iter", type=int, default=2000,
                        help="logistic-regression iterations (lbfgs)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    run_dir = RunDir(args.run_dir)
    cfg = config_from_dict(read_json(run_dir.file("config.json")))
    subtasks = list(FAMILY_SUBTASKS[cfg.preset.family])
    s = len(subtasks)
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    train, held_out = split_by_trajectory(data.episodes, cfg.pretrain.val_fraction, cfg.seed)
    model = load_skill_model(run_dir)
    h, k = model.config.horizon, model.config.num_skills

    arm = ARM_ACTION_DIMS[cfg.preset.family]
    c = model.config.encoder_window
    obs_w, act_w, y, _ = labelled_windows(train, h, s, arm, c)
    v_obs_w, v_act_w, vy, v_extra = labelled_windows(held_out, h, s, arm, c)
    tr, va = features(model, obs_w, act_w), features(model, v_obs_w, v_act_w)
    counts = vq.code_counts(torch.from_numpy(va["_idx"]), k).numpy()
    joint = np.zeros((k, s), dtype=np.int64)
    np.add.at(joint, (va["_idx"], vy), 1)
    majority = int(np.bincount(y, minlength=s).argmax())
    result: dict[str, Any] = {
        "run_dir": str(args.run_dir), "dataset_id": cfg.dataset_ref(),
        "sizes": {"train_trajectories": len(train), "held_out_trajectories": len(held_out),
                  "train_windows": int(len(y)), "held_out_windows": int(len(vy)),
                  "horizon": h, "num_skills": k},
        "held_out_codes_used": int((counts > 0).sum()),
        "held_out_perplexity": float(vq.perplexity(torch.from_numpy(va["_idx"]), k)),
        "train_codes_used": int((np.bincount(tr["_idx"], minlength=k) > 0).sum()),
        "train_perplexity": float(vq.perplexity(torch.from_numpy(tr["_idx"]), k)),
        "held_out_code_counts": counts.tolist(),
        "held_out_code_x_label": {"rows": "code", "columns": subtasks, "counts": joint.tolist()},
        "held_out_label_counts": np.bincount(vy, minlength=s).tolist(),
        "held_out_first_windows": int(v_extra["first"].sum()),
        "nmi_code_held_out": {
            "subtask": float(normalized_mutual_info_score(vy, va["_idx"])),
            "phase": float(normalized_mutual_info_score(v_extra["phase"], va["_idx"]))
            if len(v_extra["phase"]) else None,
            "gripper_open": float(normalized_mutual_info_score(v_extra["gripper_open"],
                                                               va["_idx"])),
            "subtask_first_windows": float(normalized_mutual_info_score(
                vy[v_extra["first"]], va["_idx"][v_extra["first"]])),
        },
        "majority_label_acc_held_out": float((vy == majority).mean()),
        "majority_label_acc_held_out_first_windows": float(
            (vy[v_extra["first"]] == majority).mean()),
        "train_action_std": np.clip(np.concatenate([ep.actions for ep in train]), -1, 1)
        .std(0).tolist(),
        "probes": {},
    }
    for name in ("code_index", "z_e", "observation", "observation+code", "encoder_input"):
        t0 = time.perf_counter()
        result["probes"][name] = probe(tr[name], y, va[name], vy, v_extra["first"],
                                       args.max_iter, args.seed)
        result["probes"][name]["seconds"] = time.perf_counter() - t0
        print(f"probe {name}: {result['probes'][name]}", flush=True)
    result["wall_time_s"] = time.perf_counter() - started
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "code_probe.json", result)
    print(json.dumps({key: v for key, v in result.items() if key != "probes"}, indent=1))
    return result


if __name__ == "__main__":
    main()
