"""How each family's serial batched env turns its reset generator into per-env randomness, split
so that the parent draws it for all N envs (`plan_*`) and each worker of a
`skilltree.envs.parallel.ParallelEnv` applies its own rows (`apply_*`): seeding by env index,
which makes the transitions independent of the number of workers.

A new batched env family either follows one of the two schemes below (checked by a
serial-vs-workers identity test) or adds its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

Plan = dict[str, np.ndarray]
"""One reset's randomness, every array (N, ...) in env order; each worker gets its rows."""


class ResetSeeding(Protocol):
    """How a family's serial batched env turns its reset generator into per-env randomness
    (`plan_*`, in the parent, for all N envs) and how a worker applies its rows of a plan to its
    own batched env (`apply_*`, writing the new observations of its rows into `obs`)."""

    def plan_initial(self, rng: np.random.Generator, num_envs: int) -> Plan | None:
        """What the serial constructor draws, applied as `reset_to_observations`; None: nothing."""
        ...

    def plan_reset(self, rng: np.random.Generator, mask: np.ndarray) -> Plan: ...

    def plan_reset_to_observations(self, rng: np.random.Generator, obs: np.ndarray,
                                   mask: np.ndarray) -> Plan: ...

    def apply_reset(self, env: Any, plan: Plan, mask: np.ndarray, obs: np.ndarray) -> None: ...

    def apply_reset_to_observations(self, env: Any, plan: Plan, mask: np.ndarray,
                                    obs: np.ndarray) -> None: ...

    def apply_set_state(self, env: Any, state: dict[str, np.ndarray], obs: np.ndarray) -> None:
        ...


@dataclass(frozen=True)
class StartObservationSeeding:
    """MiniKitchen's scheme (`BatchedMiniKitchen`): the constructor draws N start observations
    from the reset generator, a reset draws one for each masked env in env order
    (`sample(rng, k)` -> (k, D)), and every reset is a `reset_to_observations`."""

    sample: Callable[[np.random.Generator, int], np.ndarray]

    def plan_initial(self, rng: np.random.Generator, num_envs: int) -> Plan | None:
        return {"obs": self.sample(rng, num_envs)}

    def plan_reset(self, rng: np.random.Generator, mask: np.ndarray) -> Plan:
        drawn = self.sample(rng, int(mask.sum()))
        obs = np.zeros((len(mask), drawn.shape[1]), dtype=drawn.dtype)  # unmasked rows unused
        obs[mask] = drawn
        return {"obs": obs}

    def plan_reset_to_observations(self, rng: np.random.Generator, obs: np.ndarray,
                                   mask: np.ndarray) -> Plan:
        return {"obs": obs}

    def apply_reset(self, env: Any, plan: Plan, mask: np.ndarray, obs: np.ndarray) -> None:
        obs[...] = env.reset_to_observations(plan["obs"], mask)

    apply_reset_to_observations = apply_reset

    def apply_set_state(self, env: Any, state: dict[str, np.ndarray], obs: np.ndarray) -> None:
        env.set_state(state)
        obs[...] = env.observations()


@dataclass(frozen=True)
class PerEnvSeeding:
    """The MuJoCo families' scheme (`BatchedKitchenEnv`, `BatchedTaskEnv`): every `reset` and
    `reset_to_observations` draws one seed per env, ``rng.integers(0, 2**31, N)``, masked or
    not, and env i's Gymnasium env (the batched env's ``envs[i]``) is reset with seed i; the
    constructor draws nothing and observations start at zero. A worker resets its rows through
    its batched env's `reset_to_seeds`, or drives its ``envs`` row by row as that env's own
    methods do."""

    def plan_initial(self, rng: np.random.Generator, num_envs: int) -> Plan | None:
        return None

    def plan_reset(self, rng: np.random.Generator, mask: np.ndarray) -> Plan:
        return {"seeds": rng.integers(0, 2**31, len(mask))}

    def plan_reset_to_observations(self, rng: np.random.Generator, obs: np.ndarray,
                                   mask: np.ndarray) -> Plan:
        return {"obs": np.asarray(obs, dtype=np.float32),
                "seeds": rng.integers(0, 2**31, len(mask))}

    def plan_reset_to_seeds(self, seeds: np.ndarray, mask: np.ndarray) -> Plan:
        """The caller's per-env seeds as a reset plan (`reset_to_seeds`)."""
        return {"seeds": np.asarray(seeds, dtype=np.int64)}

    def apply_reset(self, env: Any, plan: Plan, mask: np.ndarray, obs: np.ndarray) -> None:
        obs[mask] = env.reset_to_seeds(plan["seeds"], mask)[mask]

    def apply_reset_to_observations(self, env: Any, plan: Plan, mask: np.ndarray,
                                    obs: np.ndarray) -> None:
        for j in np.flatnonzero(mask):
            obs[j] = env.envs[j].reset_to_observation(plan["obs"][j],
                                                      seed=int(plan["seeds"][j]))

    def apply_set_state(self, env: Any, state: dict[str, np.ndarray], obs: np.ndarray) -> None:
        for j, single in enumerate(env.envs):
            obs[j] = single.set_state({key: value[j] for key, value in state.items()})
