"""The literal task tuples registered at import time match the environments' own constants."""

import importlib.util

import gymnasium
import pytest

from skilltree.envs import KITCHEN_IDS, MINIKITCHEN_IDS
from skilltree.envs import minikitchen as mk


def test_minikitchen_ids_register_the_paper_tasks():
    assert MINIKITCHEN_IDS["MiniKitchen-MKBL-v0"] == mk.MKBL
    assert MINIKITCHEN_IDS["MiniKitchen-MLSH-v0"] == mk.MLSH
    for env_id, tasks in MINIKITCHEN_IDS.items():
        assert gymnasium.spec(env_id).kwargs["tasks"] == tasks


@pytest.mark.skipif(importlib.util.find_spec("gymnasium_robotics") is None,
                    reason="the kitchen extra is not installed")
def test_kitchen_ids_are_registered_with_the_same_tasks():
    from skilltree.envs import kitchen

    assert KITCHEN_IDS["Kitchen-MKBL-v0"] == kitchen.MKBL
    assert KITCHEN_IDS["Kitchen-MLSH-v0"] == kitchen.MLSH
    for env_id, tasks in KITCHEN_IDS.items():
        assert gymnasium.spec(env_id).kwargs["tasks"] == tasks
