"""Environments: MiniKitchen (built in) and adapters.

Importing this package registers every environment id with Gymnasium, using string entry points
so that nothing heavy is imported until an environment is made. The Franka Kitchen ids are
registered only when the `kitchen` extra (gymnasium-robotics) is installed, the OGBench ids
(`Scene-*`, `Cube-*`) only when the `ogbench` extra is.
"""

import importlib.util

import gymnasium

from skilltree.subtasks import CALVIN, CALVIN_START, MKBL, MLSH, OFFICE

# Task tuples from the light `skilltree.subtasks`, so `import skilltree` imports no simulator.
# No max_episode_steps: each env truncates itself.
MINIKITCHEN_IDS = {"MiniKitchen-v0": (), "MiniKitchen-MKBL-v0": MKBL, "MiniKitchen-MLSH-v0": MLSH}
KITCHEN_IDS = {"Kitchen-v0": (), "Kitchen-MKBL-v0": MKBL, "Kitchen-MLSH-v0": MLSH}
SCENE_IDS = {"Scene-v0": (), "Scene-CALVIN-v0": {"tasks": CALVIN, "start": CALVIN_START}}
CUBE_IDS = {"Cube-v0": (), "Cube-Office-v0": OFFICE}
ARM_ACTION_DIMS = {"kitchen": 7, "calvin": 4, "office": 4}
"""Per MuJoCo family, the leading action dims that move the arm (Kitchen: 7 joint velocities,
then 2 fingers; OGBench: x, y, z, yaw, then the gripper); the rest drive the gripper."""


def register_ids(ids: dict[str, tuple[str, ...] | dict], entry_point: str) -> None:
    """Register each id with its ordered `tasks`, or with a dict of env kwargs (idempotent)."""
    for env_id, value in ids.items():
        if env_id not in gymnasium.registry:
            kwargs = dict(value) if isinstance(value, dict) else {"tasks": value}
            gymnasium.register(id=env_id, entry_point=entry_point, kwargs=kwargs)


register_ids(MINIKITCHEN_IDS, "skilltree.envs.minikitchen:MiniKitchenEnv")
if importlib.util.find_spec("gymnasium_robotics") is not None:
    register_ids(KITCHEN_IDS, "skilltree.envs.kitchen:FrankaKitchenEnv")
if importlib.util.find_spec("ogbench") is not None:
    register_ids(SCENE_IDS, "skilltree.envs.scene:SceneTaskEnv")
    register_ids(CUBE_IDS, "skilltree.envs.cube:CubeTaskEnv")
