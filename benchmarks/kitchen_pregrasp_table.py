"""Recompute the Franka Kitchen expert's pre-grasp table and print it as Python source.

Runs `choose_pregrasp_table` (a global IK search over every subtask's gripper variants, then a
joint choice that keeps random chains of subtasks quick) and prints the result in the form of
`PREGRASP_TABLE` in `skilltree/envs/franka/pregrasp.py`, to paste there after changing a plan.
Deterministic; needs the `kitchen` extra.

    python benchmarks/kitchen_pregrasp_table.py [--restarts 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from skilltree.envs.franka import choose_pregrasp_table
from skilltree.envs.kitchen import FrankaKitchenEnv


def format_table(table: dict) -> str:
    """`PREGRASP_TABLE` source for a `choose_pregrasp_table` result (5 decimals per joint)."""
    lines = ["PREGRASP_TABLE: dict[str, tuple[Variant, np.ndarray]] = {"]
    for name, (variant, q) in table.items():
        lines.append(f'    "{name}": (')
        lines.append(f"        Variant(spin={variant.spin}, pitch={variant.pitch}),")
        lines.append(f"        np.array({np.round(q, 5).tolist()}),")
        lines.append("    ),")
    lines.append("}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--restarts", type=int, default=60,
        help="random IK restarts per subtask variant (PREGRASP_TABLE used 60)",
    )
    args = parser.parse_args()
    start = time.perf_counter()
    env = FrankaKitchenEnv()
    try:
        table = choose_pregrasp_table(env.model, env.initial_qpos, restarts=args.restarts)
    except RuntimeError as exc:  # no trackable candidate for some subtask
        raise SystemExit(f"kitchen_pregrasp_table: {exc} with --restarts {args.restarts}") from None
    finally:
        env.close()
    print(format_table(table))
    print(f"# {time.perf_counter() - start:.0f} s, restarts={args.restarts}")


if __name__ == "__main__":
    main()
