"""Glue that lets a continuous policy run in the index-based collector, the replay and the
online loop (`ContinuousSelector`, `ActionReplay`, `ContinuousLearner`), and the Gaussian policy
artifacts; shared by SPiRL and BC+SAC.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from skilltree.baselines.spirl.model import GaussianMLP, ObsNormalizer
from skilltree.baselines.spirl.sac import SquashedGaussianSAC
from skilltree.checkpoint import Checkpoint
from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.rl.replay import Batch, ReplayBuffer
from skilltree.rl.rollout import Selector
from skilltree.tensorfiles import load_tensors, save_tensors


class ContinuousSelector:
    """Run a continuous policy through the index-based `HierarchicalCollector`.

    The collector (and `evaluate_policy`) calls ``select(obs) -> indices`` and then looks the
    indices up in a codebook it was given. This selector owns an (N, D) table that it passes as
    that codebook: each call writes every env's freshly chosen z (or raw action) into row i and
    returns ``arange(N)``, so env i executes exactly its own row. N must be the env's num_envs.
    """

    def __init__(self, act: Callable[[np.ndarray], np.ndarray], num_envs: int, dim: int):
        self.act = act
        self.table = torch.zeros(num_envs, dim)
        self._rows = np.arange(num_envs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if len(obs) != len(self._rows):
            raise ValueError(f"ContinuousSelector built for {len(self._rows)} envs got "
                             f"{len(obs)} observations")
        self.table.copy_(torch.as_tensor(self.act(obs), dtype=torch.float32))
        return self._rows


class ActionReplay:
    """`ReplayBuffer` plus a continuous action per transition.

    The buffer's integer `skill` field stores the slot each transition occupies, and the action
    sits in a parallel array at that slot, so sampling, capacity and FIFO order are the
    `ReplayBuffer`'s own.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int = 0):
        self.buffer = ReplayBuffer(capacity, obs_dim, seed=seed)
        self.actions = np.zeros((self.buffer.capacity, act_dim), dtype=np.float32)

    def __len__(self) -> int:
        return len(self.buffer)

    def add(self, batch: Batch, actions: np.ndarray) -> None:
        n = len(batch.skill)
        slots = (self.buffer.pos + np.arange(n)) % self.buffer.capacity
        self.actions[slots] = actions
        self.buffer.add(batch.obs, slots, batch.reward, batch.next_obs, batch.terminated,
                        batch.truncated, batch.n_steps)

    def sample(self, batch_size: int) -> tuple[Batch, np.ndarray]:
        batch = self.buffer.sample(batch_size)
        return batch, self.actions[batch.skill]

    def put(self, ckpt: Checkpoint, name: str = "replay") -> None:
        """Add the buffer (under ``name``) and the filled actions (``<name>_actions``)."""
        self.buffer.put(ckpt, name)
        ckpt.put_arrays(f"{name}_actions", {"actions": self.actions[: len(self.buffer)]})

    @classmethod
    def restore(cls, ckpt: Checkpoint, name: str = "replay") -> ActionReplay:
        buffer = ReplayBuffer.restore(ckpt, name)
        arrays = ckpt.get_arrays(f"{name}_actions")
        if "actions" not in arrays or len(arrays["actions"]) != len(buffer):
            raise ArtifactError(f"{ckpt.path}: replay actions missing or not {len(buffer)} "
                                "rows long")
        actions = arrays["actions"]
        replay = cls(buffer.capacity, buffer.obs_dim, actions.shape[1])
        replay.buffer = buffer
        replay.actions[: len(actions)] = actions
        return replay


class ContinuousLearner:
    """What `train_online` needs, for a `SquashedGaussianSAC` acting through `decode`.

    Modes: warm-up and training both sample from the current policy (prior- or BC-initialised;
    training mixes in the prior's samples when ``prior_mix`` > 0, mode ``explore``);
    evaluation logs the sampled policy under ``eval/`` and its deterministic version under
    ``eval_deterministic/``.
    """

    warmup_mode = "sample"
    train_mode = "sample"
    eval_modes = {"": "sample", "deterministic": "deterministic"}

    def __init__(self, agent: SquashedGaussianSAC, decode: Callable, horizon: int,
                 replay: ActionReplay):
        self.agent, self.decode, self.horizon, self.replay = agent, decode, horizon, replay
        if agent.config.prior_mix > 0:  # the config refuses it for BC+SAC, which has no prior
            self.train_mode = "explore"

    def selector(self, mode: str, num_envs: int, rng: np.random.Generator
                 ) -> tuple[Selector, torch.Tensor]:
        select = ContinuousSelector(lambda obs: self.agent.act(obs, mode, rng), num_envs,
                                    self.agent.act_dim)
        return select, select.table

    def store(self, batch: Batch, codebook: torch.Tensor) -> None:
        self.replay.add(batch, codebook.numpy()[batch.skill])

    def learn(self, batch_size: int) -> dict[str, float]:
        return self.agent.update(*self.replay.sample(batch_size))

    def policy_state(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.agent.policy.state_dict().items()}

    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        self.agent.policy.load_state_dict(state)

    def progress_info(self) -> str:
        return f"alpha {float(self.agent.alpha):.3g}"

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        a = self.agent
        return {"policy": a.policy_opt, "critic": a.critic_opt, "alpha": a.alpha_opt}

    def save(self, ckpt: Checkpoint) -> None:
        """Networks, optimisers, the policy's noise generator and the replay (for `--resume`)."""
        ckpt.put_module("agent", self.agent)
        for name, opt in self._optimizers().items():
            ckpt.put_optimizer(name, opt)
        ckpt.put_generator("policy_noise", self.agent.generator)
        self.replay.put(ckpt)

    def load(self, ckpt: Checkpoint) -> None:
        ckpt.restore_module("agent", self.agent)
        for name, opt in self._optimizers().items():
            ckpt.restore_optimizer(name, opt)
        ckpt.restore_generator("policy_noise", self.agent.generator)
        self.replay = ActionReplay.restore(ckpt)


# -- policy artifacts ----------------------------------------------------------------------------
_POLICY_FORMAT = "skilltree.gaussian_policy"


def save_policy(prefix: str | Path, policy: GaussianMLP, action_scale: float,
                normalizer: ObsNormalizer | None = None) -> None:
    """Write a (pre-squash) Gaussian policy, its tanh scale and optional normaliser."""
    tensors = {f"policy.{k}": v for k, v in policy.state_dict().items()}
    if normalizer is not None:
        tensors |= {f"normalizer.{k}": v for k, v in normalizer.state_dict().items()}
    save_tensors(f"{prefix}.safetensors", tensors, metadata={"format": _POLICY_FORMAT})
    write_json(f"{prefix}.json", {"format": _POLICY_FORMAT, "spec": policy.spec(),
                                  "action_scale": action_scale,
                                  "has_normalizer": normalizer is not None})


def load_policy(prefix: str | Path) -> tuple[GaussianMLP, float, ObsNormalizer | None]:
    """Read `save_policy` output: (policy, action_scale, normalizer or None)."""
    meta = read_json(f"{prefix}.json")
    if meta.get("format") != _POLICY_FORMAT:
        raise ArtifactError(f"{prefix}.json: not a Gaussian policy (format {meta.get('format')!r})")
    tensors = load_tensors(f"{prefix}.safetensors")
    policy = GaussianMLP(**meta["spec"])
    policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("policy.")})
    normalizer = None
    if meta["has_normalizer"]:
        normalizer = ObsNormalizer(policy.in_dim)
        normalizer.load_state_dict({k[11:]: v for k, v in tensors.items()
                                    if k.startswith("normalizer.")})
    return policy.eval(), float(meta["action_scale"]), normalizer
