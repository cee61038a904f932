"""Franka Kitchen (gymnasium-robotics `FrankaKitchen-v1`, the `kitchen` extra) with the paper's
ordered tasks; its scripted experts are in `skilltree.envs.franka`.

Modules, bottom to top: `layout` (observation layouts, the completion rule, dataset conversion),
`env` (`FrankaKitchenEnv`, the Gymnasium env, and the id registration), `batched`
(`BatchedKitchenEnv`, N envs behind the batched-env protocol). The names below are the family's
public interface.
"""

from skilltree.envs.kitchen.batched import BatchedKitchenEnv
from skilltree.envs.kitchen.env import FrankaKitchenEnv, register_kitchen_envs
from skilltree.envs.kitchen.layout import (
    COMPLETION_THRESHOLD,
    D4RL_FEATURES,
    GOALS,
    NAMED_FEATURES,
    OBJECT_QPOS_NAMES,
    OBS_LAYOUTS,
    QPOS_INDICES,
    ROBOT_QPOS_NAMES,
    ROBOT_QVEL_NAMES,
    SUBTASKS,
    goal_vector,
    observation_from_raw,
    subtask_conditions,
)
from skilltree.subtasks import MKBL, MLSH

__all__ = [
    "COMPLETION_THRESHOLD",
    "D4RL_FEATURES",
    "GOALS",
    "MKBL",
    "MLSH",
    "NAMED_FEATURES",
    "OBJECT_QPOS_NAMES",
    "OBS_LAYOUTS",
    "QPOS_INDICES",
    "ROBOT_QPOS_NAMES",
    "ROBOT_QVEL_NAMES",
    "SUBTASKS",
    "BatchedKitchenEnv",
    "FrankaKitchenEnv",
    "goal_vector",
    "observation_from_raw",
    "register_kitchen_envs",
    "subtask_conditions",
]
