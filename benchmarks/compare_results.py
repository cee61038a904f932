"""Compare two runs' `results.json` row by row (a behaviour check across commits).

    python benchmarks/compare_results.py OLD/results.json NEW/results.json

Every row of OLD is compared, as parsed JSON with exact values, with NEW's row of the same
name; rows and top-level keys only one file has are listed. Exit status 0 when every row of OLD
is identical in NEW (rows NEW adds are allowed), 1 otherwise.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path


def compare(old: dict, new: dict) -> list[str]:
    """One line per difference: rows of `old` missing or changed in `new`, then additions."""
    lines = []
    old_rows = {r["name"]: r for r in old.get("rows", [])}
    new_rows = {r["name"]: r for r in new.get("rows", [])}
    for name, row in old_rows.items():
        if name not in new_rows:
            lines.append(f"missing in NEW: row '{name}'")
            continue
        other = new_rows[name]
        changed = sorted(k for k in set(row) | set(other) if row.get(k) != other.get(k))
        if changed:
            lines.append(f"changed: row '{name}': " + ", ".join(
                f"{k} {row.get(k)!r} -> {other.get(k)!r}" for k in changed))
    for key in sorted(set(old) & set(new) - {"rows"}):
        if old[key] != new[key]:
            lines.append(f"changed: key '{key}'")
    lines += [f"added in NEW: row '{name}'" for name in new_rows if name not in old_rows]
    lines += [f"added in NEW: key '{k}'" for k in sorted(set(new) - set(old))]
    lines += [f"missing in NEW: key '{k}'" for k in sorted(set(old) - set(new))]
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    old, new = (json.loads(Path(p).read_text()) for p in args)
    lines = compare(old, new)
    new_rows = {r["name"]: r for r in new.get("rows", [])}
    same = sum(1 for r in old.get("rows", []) if new_rows.get(r["name"]) == r)
    print(f"{same} of {len(old.get('rows', []))} rows of OLD identical in NEW")
    print("\n".join(lines))
    return 0 if not any(ln.startswith(("changed", "missing")) for ln in lines) else 1


if __name__ == "__main__":
    sys.exit(main())
