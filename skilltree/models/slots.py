"""Object bindings found in relational feature names, for a decoder that attends over them.

A relational observation layout (`obs_layout="relational"`) names its features by a
convention: `O_from_effector_{x,y,z}` is object O's offset from the gripper, `O_turn*` its yaw
relative to the gripper's, and `T_from_O_{x,y,z}` the offset of target T from object O. A
*binding* (O, T) is one candidate "act on O, towards T", and its slot is the features
[O_from_effector_*, O_turn*, T_from_O_*]: every slot has the same layout, so a decoder can read
the one its code picks (`SkillDecoder`'s attention) instead of finding it among all objects.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from skilltree.errors import SkillTreeError

_AXES = ("x", "y", "z")
_BINDING = re.compile(r"^(?P<target>.+)_from_(?P<object>.+)_x$")


def binding_slots(feature_names: Sequence[str] | None, key: str) -> tuple[tuple[str, ...], ...]:
    """Every binding's slot (feature names, one layout for all), in feature order; a one-line
    error naming config `key` when the names hold no binding."""
    names = tuple(feature_names or ())
    present = set(names)
    slots = []
    for name in names:
        match = _BINDING.match(name)
        if match is None or match["object"] == "effector":
            continue
        obj, target = match["object"], match["target"]
        reach = [f"{obj}_from_effector_{a}" for a in _AXES]
        goal = [f"{target}_from_{obj}_{a}" for a in _AXES]
        if not present.issuperset(reach + goal):
            continue
        turn = [n for n in names if n.startswith(f"{obj}_turn")]
        slots.append((*reach, *turn, *goal))
    if not slots:
        raise SkillTreeError(f"{key}: the observation has no object bindings (features named "
                             "T_from_O_x with O_from_effector_x, as obs_layout=relational "
                             "gives Office-like envs)")
    if len({len(s) for s in slots}) > 1:
        raise SkillTreeError(f"{key}: the bindings' slots differ in length "
                             f"({sorted({len(s) for s in slots})}); every object needs the same "
                             "turn features")
    return tuple(slots)
