"""Environments: MiniKitchen (built in) and adapters.

Importing this package registers every environment id with Gymnasium, using string entry points
so that nothing heavy is imported until an environment is made. The Franka Kitchen ids are
registered only when the `kitchen` extra (gymnasium-robotics) is installed.
"""

import importlib.util

import gymnasium

from skilltree.subtasks import MKBL, MLSH

# Task tuples from the light `skilltree.subtasks`, so `import skilltree` imports no simulator.
# No max_episode_steps: each env truncates itself.
MINIKITCHEN_IDS = {"MiniKitchen-v0": (), "MiniKitchen-MKBL-v0": MKBL, "MiniKitchen-MLSH-v0": MLSH}
KITCHEN_IDS = {"Kitchen-v0": (), "Kitchen-MKBL-v0": MKBL, "Kitchen-MLSH-v0": MLSH}


def register_ids(ids: dict[str, tuple[str, ...]], entry_point: str) -> None:
    """Register each id with its ordered `tasks` (idempotent)."""
    for env_id, tasks in ids.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, kwargs={"tasks": tasks})


register_ids(MINIKITCHEN_IDS, "skilltree.envs.minikitchen:MiniKitchenEnv")
if importlib.util.find_spec("gymnasium_robotics") is not None:
    register_ids(KITCHEN_IDS, "skilltree.envs.kitchen:FrankaKitchenEnv")
