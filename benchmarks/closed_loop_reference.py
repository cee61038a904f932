"""The closed-loop check's reference: how many recorded completions the demonstrations' own
actions redo when each is restarted from its first observation, and from its reset seed.

    python benchmarks/closed_loop_reference.py [--env kitchen-mkbl|calvin|office] --demos 90
        --seed 1000 --out DIR [--run RUN_DIR] [--workers N]

Fresh play demonstrations (the family's generator, `--seed`; pick one no dataset used) are
written and read back as a Minari dataset, so the reset seeds travel as a user's data would.
Each is replayed by the closed-loop protocol twice: restarted from its first observation (what
an observation-only dataset allows), and from its reset seed (`Episode.reset_seed`). Every
closed-loop report counts what its reference (the recorded actions) redoes; without `--run`
the policy scored is those actions too (`closed_loop_replay`), with `--run` it is that run's
Stage-1 skill model (`closed_loop_check`). Writes DIR/closed_loop_reference.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from skilltree.collect import collect  # noqa: E402
from skilltree.config.collect import CollectConfig  # noqa: E402
from skilltree.config.presets import PRESETS  # noqa: E402
from skilltree.data.episode import Episode  # noqa: E402
from skilltree.envs.factory import load_play_data, make_env  # noqa: E402
from skilltree.io import write_json  # noqa: E402
from skilltree.pipeline.artifacts import skill_model  # noqa: E402
from skilltree.pretrain import closed_loop_check, closed_loop_replay  # noqa: E402
from skilltree.runs import RunDir  # noqa: E402
from skilltree.subtasks import FAMILY_SUBTASKS  # noqa: E402

REFERENCE_KEYS = ("exact_starts", "recorded_completions", "reference_recovers",
                  "demo_completions")
"""What a closed-loop report says about its reference, the demonstrations' own replay."""
KEYS = (*REFERENCE_KEYS, "reproduced_completions", "reproduction_rate")


def own_actions(demos: Sequence[Episode]):
    """The policy that replays each demonstration's recorded actions."""
    acts = np.zeros((len(demos), max(ep.length for ep in demos), demos[0].actions.shape[1]),
                    dtype=np.float32)
    for i, ep in enumerate(demos):
        acts[i, : ep.length] = ep.actions
    return lambda obs, t, rows: acts[rows, t]


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python benchmarks/closed_loop_reference.py")
    parser.add_argument("--env", default="kitchen-mkbl", choices=["kitchen-mkbl", "kitchen-mlsh",
                                                                  "calvin", "office"])
    parser.add_argument("--demos", type=int, default=90)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=1, help="play-generation processes")
    parser.add_argument("--run", type=Path, default=None,
                        help="a run directory whose Stage-1 skill model is also scored")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    preset = PRESETS[args.env]
    names = FAMILY_SUBTASKS[preset.family]
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as root:
        config = CollectConfig(episodes=args.demos, seed=args.seed, workers=args.workers)
        written = collect(config, preset.family, root=Path(root), progress=False)
        demos = load_play_data(preset, written["path"]).episodes
    generate_s = time.perf_counter() - started

    def factory(n: int, steps: int) -> Any:
        return make_env(preset, n, 0, play=True, max_episode_steps=steps)

    starts = {"observation": [replace(ep, reset_seed=None) for ep in demos],
              "reset_seed": list(demos)}
    result: dict[str, Any] = {"env": args.env, "demos": args.demos, "seed": args.seed,
                              "generate_s": round(generate_s, 1), "reference": {}, "skills": {}}
    model = None if args.run is None else skill_model(RunDir(args.run))
    if model is not None:
        result["run"] = str(args.run)
    for start, eps in starts.items():
        # Every report holds its reference's counts; with a skill model, that report serves.
        if model is None:
            report = closed_loop_replay(eps, own_actions(eps), env_factory=factory,
                                        subtask_names=names)
        else:
            report = closed_loop_check(model, eps, env_factory=factory, subtask_names=names)
            result["skills"][start] = report
            print(f"skills, restarted from the {start}:",
                  json.dumps({k: report.get(k) for k in KEYS}), flush=True)
        result["reference"][start] = {k: report.get(k) for k in REFERENCE_KEYS}
        print(f"reference, restarted from the {start}:", json.dumps(result["reference"][start]),
              flush=True)
    result["wall_s"] = round(time.perf_counter() - started, 1)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "closed_loop_reference.json", result)
    return result


if __name__ == "__main__":
    main()
