"""Environments: MiniKitchen (built in) and adapters."""

import gymnasium

_MINIKITCHEN = "skilltree.envs.minikitchen:MiniKitchenEnv"
_MKBL = ("microwave", "kettle", "bottom burner", "light switch")
_MLSH = ("microwave", "light switch", "slide cabinet", "hinge cabinet")
# Literal task tuples (equal to minikitchen.MKBL / MLSH, checked by the tests) keep `import
# skilltree` from importing the simulator. No max_episode_steps: the env truncates itself.
for _id, _tasks in (
    ("MiniKitchen-v0", ()),
    ("MiniKitchen-MKBL-v0", _MKBL),
    ("MiniKitchen-MLSH-v0", _MLSH),
):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_MINIKITCHEN, kwargs={"tasks": _tasks})
