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

SCENE_SUBTASKS: tuple[str, ...] = (
    "open drawer", "close drawer", "open window", "close window",
    "unlock drawer", "lock drawer", "unlock window", "lock window",
    "put cube in drawer", "take cube out of drawer",
    "move cube forward", "move cube back", "move cube left", "move cube right",
)
"""The 14 CALVIN-like subtasks of OGBench `scene` (`skilltree.envs.scene`)."""
CALVIN: tuple[str, ...] = ("open drawer", "unlock window", "open window", "lock drawer")
"""The CALVIN-like chain (open drawer, light bulb, slider, LED; see `skilltree.envs.scene`)."""
CALVIN_START: dict[str, float] = {
    "drawer_unlocked": 1, "window_unlocked": 0, "drawer_pos": 0.0, "window_pos": 0.0,
}
"""Its start: drawer unlocked and closed, window locked and closed."""
CUBES: tuple[str, ...] = ("A", "B", "C")
CUBE_SUBTASKS: tuple[str, ...] = (
    *(f"put cube {x} in container {k}" for x in CUBES for k in CUBES),
    *(f"take cube {x} out" for x in CUBES),
    *(f"stack cube {x} on cube {y}" for x in CUBES for y in CUBES if x != y),
)
"""The 18 Office-like subtasks of OGBench `cube` with three containers (`skilltree.envs.cube`)."""
OFFICE: tuple[str, ...] = (
    "put cube A in container A", "put cube B in container B", "put cube C in container C",
)
"""The Office-like chain: each cube into its container, in order."""

FAMILY_SUBTASKS: dict[str, tuple[str, ...]] = {
    "minikitchen": KITCHEN_SUBTASKS,
    "kitchen": KITCHEN_SUBTASKS,
    "calvin": SCENE_SUBTASKS,
    "office": CUBE_SUBTASKS,
}
"""Every environment family's subtasks, in the order of its `info["subtask_done"]`."""
