"""Observation features chosen by name: shell-style patterns over an environment's feature names."""

from __future__ import annotations

from collections.abc import Sequence
from fnmatch import fnmatchcase

from skilltree.errors import SkillTreeError


def match_features(patterns: Sequence[str], names: Sequence[str] | None, key: str
                   ) -> tuple[str, ...]:
    """The feature names, in observation order, that match any of `patterns` (`fnmatch`, case
    sensitive: ``robot_*``). Every pattern must match some name, so a typo fails here, naming
    the config `key`, instead of silently dropping features."""
    if not patterns:
        raise SkillTreeError(f"{key}: give at least one feature name or pattern (or None for all)")
    if names is None:
        raise SkillTreeError(f"{key}: the observations have no feature names to match "
                             f"{list(patterns)} against")
    for pattern in patterns:
        if not any(fnmatchcase(name, pattern) for name in names):
            shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
            raise SkillTreeError(f"{key}: {pattern!r} matches none of the {len(names)} "
                                 f"observation features ({shown})")
    return tuple(name for name in names if any(fnmatchcase(name, p) for p in patterns))


def feature_indices(selected: Sequence[str], names: Sequence[str]) -> list[int]:
    """Positions of `selected` in `names` (every selected name must be there)."""
    position = {name: i for i, name in enumerate(names)}
    missing = [name for name in selected if name not in position]
    if missing:
        raise ValueError(f"features {missing} are not among the observation features")
    return [position[name] for name in selected]
