"""Franka Kitchen's observation layouts and completion rule, shared by the env, its batched
form, dataset adaptation (`observation_from_raw`) and the scripted experts.

Completion uses FrankaKitchen's own rule, ||qpos[slice] - goal|| < 0.3 on the noise-free state.
In practice: microwave angle below ~-0.45 rad, kettle moved ~0.15 m or more toward +y onto the
back-left burner, burner knobs turned to -0.58..-1.18 / -0.62..-1.22 rad (a window: turned
further, they fail again), light switch below ~-0.39, slide cabinet
above 0.07 m, right hinge door above ~1.15 rad.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import (
    BONUS_THRESH,
    OBS_ELEMENT_GOALS,
    OBS_ELEMENT_INDICES,
)

from skilltree.envs.tasks import KITCHEN_SUBTASKS, subtask_indices

SUBTASKS: tuple[str, ...] = KITCHEN_SUBTASKS

QPOS_INDICES: dict[str, np.ndarray] = {name: OBS_ELEMENT_INDICES[name] for name in SUBTASKS}
"""Indices into the 30-dim MuJoCo qpos that each subtask's completion rule reads."""
GOALS: dict[str, np.ndarray] = {name: OBS_ELEMENT_GOALS[name] for name in SUBTASKS}
"""FrankaKitchen's goal value of each subtask's qpos slice."""
COMPLETION_THRESHOLD: float = float(BONUS_THRESH)

ROBOT_QPOS_NAMES: tuple[str, ...] = (
    *(f"joint{i}" for i in range(1, 8)),
    "finger_left",
    "finger_right",
)
ROBOT_QVEL_NAMES: tuple[str, ...] = tuple(f"{n}_vel" for n in ROBOT_QPOS_NAMES)
OBJECT_QPOS_NAMES: tuple[str, ...] = (
    "bottom_right_knob_angle",
    "bottom_right_flame",
    "bottom_burner_angle",
    "bottom_burner_flame",
    "top_right_knob_angle",
    "top_right_flame",
    "top_burner_angle",
    "top_burner_flame",
    "light_switch_angle",
    "light_block",
    "slide_cabinet_pos",
    "left_hinge_angle",
    "hinge_cabinet_angle",
    "microwave_angle",
    "kettle_x",
    "kettle_y",
    "kettle_z",
    "kettle_qw",
    "kettle_qx",
    "kettle_qy",
    "kettle_qz",
)
"""Object joints in qpos order 9..29 (the 'bottom burner' task turns the bottom-left knob,
'top burner' the top-left one, 'hinge cabinet' opens the right door)."""
NAMED_FEATURES: tuple[str, ...] = (*ROBOT_QPOS_NAMES, *ROBOT_QVEL_NAMES, *OBJECT_QPOS_NAMES)
"""`obs_layout="named"`: robot joint positions, robot joint velocities, object states (39)."""
D4RL_FEATURES: tuple[str, ...] = (
    *ROBOT_QPOS_NAMES,
    *OBJECT_QPOS_NAMES,
    *(f"goal_{n}" for n in (*ROBOT_QPOS_NAMES, *OBJECT_QPOS_NAMES)),
)
"""`obs_layout="d4rl"`: the paper's 60 dims, 9 robot qpos + 21 object qpos + 30 goal values."""
OBS_LAYOUTS: tuple[str, ...] = ("named", "d4rl")


def subtask_conditions(qpos: np.ndarray) -> np.ndarray:
    """(7,) bool in SUBTASKS order: does each subtask's completion rule hold for this qpos?"""
    return np.array(
        [np.linalg.norm(qpos[QPOS_INDICES[n]] - GOALS[n]) < COMPLETION_THRESHOLD for n in SUBTASKS]
    )


def goal_vector(tasks: Sequence[str]) -> np.ndarray:
    """D4RL's 30 goal values: each task's goal at its qpos indices, zero elsewhere."""
    goal = np.zeros(30)
    subtask_indices(SUBTASKS, tasks)  # validates the names
    for t in tasks:
        goal[QPOS_INDICES[t]] = GOALS[t]
    return goal


def observation_from_raw(
    raw: np.ndarray, obs_layout: str = "named", tasks: Sequence[str] = ()
) -> np.ndarray:
    """Convert FrankaKitchen-v1 59-dim observations (..., 59) to this module's layout (float32).

    Works on one observation or a batch, e.g. the `observation` key of the Minari dataset
    `D4RL/kitchen/mixed-v2`, so human data and generated data share one feature layout.
    """
    raw = np.asarray(raw, dtype=np.float64)
    if raw.shape[-1] != 59:
        raise ValueError(f"expected FrankaKitchen observations with 59 values, got {raw.shape}")
    if obs_layout == "named":
        return np.asarray(raw[..., :39], dtype=np.float32).copy()
    if obs_layout == "d4rl":
        goal = np.broadcast_to(goal_vector(tasks), (*raw.shape[:-1], 30))
        return np.concatenate([raw[..., :9], raw[..., 18:39], goal], axis=-1).astype(np.float32)
    raise ValueError(f"unknown obs_layout '{obs_layout}'; valid: {', '.join(OBS_LAYOUTS)}")


JOINT_RANGE_MARGIN = 0.25
"""How far `feature_bounds` widens every hinge / slide joint range: MuJoCo's joint limits are
soft, so a pushed joint passes its limit, and observations are noisy (docs/design.md, "Franka
Kitchen: horizon, experts and data")."""


def feature_bounds(model: mujoco.MjModel, obs_layout: str) -> tuple[np.ndarray, np.ndarray]:
    """Loose physical bounds: joint ranges widened by JOINT_RANGE_MARGIN, +-100 for velocities,
    +-5 m for the kettle position, +-1.5 for its quaternion and +-2 for the constant goal
    values."""
    lo_q = np.empty(30)
    hi_q = np.empty(30)
    for j in range(model.njnt):
        adr = int(model.jnt_qposadr[j])
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            lo_q[adr : adr + 3], hi_q[adr : adr + 3] = -5.0, 5.0
            lo_q[adr + 3 : adr + 7], hi_q[adr + 3 : adr + 7] = -1.5, 1.5
        else:
            lo_q[adr], hi_q[adr] = (model.jnt_range[j, 0] - JOINT_RANGE_MARGIN,
                                    model.jnt_range[j, 1] + JOINT_RANGE_MARGIN)
    vel = np.full(9, 100.0)
    if obs_layout == "named":
        low = np.concatenate([lo_q[:9], -vel, lo_q[9:]])
        high = np.concatenate([hi_q[:9], vel, hi_q[9:]])
    else:
        low = np.concatenate([lo_q, np.full(30, -2.0)])
        high = np.concatenate([hi_q, np.full(30, 2.0)])
    return low.astype(np.float32), high.astype(np.float32)
