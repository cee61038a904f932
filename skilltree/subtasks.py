"""The subtask vocabulary of every environment family and the paper's ordered tasks (pure data).

Kept free of simulators and of numpy so that configuration, presets and `--tasks` checks can
name subtasks without importing an environment.
"""

from __future__ import annotations

KITCHEN_SUBTASKS: tuple[str, ...] = (
    "microwave",
    "kettle",
    "bottom burner",
    "top burner",
    "light switch",
    "slide cabinet",
    "hinge cabinet",
)
"""The seven Kitchen subtasks, shared by MiniKitchen and Franka Kitchen; subtask labels and
`info["subtask_done"]` index this order."""
MKBL: tuple[str, ...] = ("microwave", "kettle", "bottom burner", "light switch")
"""The paper's first ordered task."""
MLSH: tuple[str, ...] = ("microwave", "light switch", "slide cabinet", "hinge cabinet")
"""The paper's second ordered task."""

FAMILY_SUBTASKS: dict[str, tuple[str, ...]] = {
    "minikitchen": KITCHEN_SUBTASKS,
    "kitchen": KITCHEN_SUBTASKS,
}
"""Every environment family's subtasks, in the order of its `info["subtask_done"]`."""
