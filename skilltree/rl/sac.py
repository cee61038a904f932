"""Stage 2: discrete SAC with a skill prior, training a soft-decision-tree high-level policy.

Reads top to bottom: the agent (`SkillSAC`: networks, one gradient update), `SkillSACLearner`
(the agent in the shape of the online loop shared with the baselines,
`skilltree.rl.loop.train_online`), the policy artifacts and `train`.

- Policy ``pi_h(k|s)``: a `SoftDecisionTree` over normalised states, initialised from the frozen
  skill prior. Prior and decoder stay frozen; the codebook is a trainable copy (fine-tuned by
  the policy loss through Q(s, Z[k]) unless ``finetune_codebook=False``).
- Losses (`skilltree.rl.losses`) use exact expectations over the K skills; alpha is tuned toward
  the target divergence ``delta`` with KL(pi || prior).
- Critic (`skilltree.rl.critic`): twin factorised critics Q(s, z) = <phi(s), psi(z)> + b(s),
  stacked so each layer of both runs as one batched matmul, the cheapest form that still passes
  a gradient to the codebook (costs: docs/design.md, "Training machinery"). Lower
  ``updates_per_step`` or the critic size to trade sample efficiency for wall time.
- One update builds all three losses from the same parameters and steps them together with one
  backward pass and one Adam over named parameter groups (as the original SAC does); the policy
  reuses the critic step's trunk outputs and the frozen prior's log-probabilities are computed
  once per batch.
- Exact resume: the learner adds networks, the optimiser and the replay buffer to the loop's
  checkpoints (`skilltree.checkpoint`), which also hold counters, every RNG and the in-flight
  rollout, so a run killed after a checkpoint and resumed ends with bitwise the same parameters
  as an uninterrupted one on CPU.

Artifacts: ``checkpoints/train/`` (the loop's last two checkpoints) and, at the end,
``checkpoints/policy_tree.json`` (the trained tree, `SoftDecisionTree.to_json`) and
``checkpoints/policy_codebook.safetensors`` (the fine-tuned codebook, key ``codebook``); read both
with `load_trained_policy`. With ``keep_best`` (default) these are the best periodic evaluation's
policy (also written as the ``_best`` files) and the final one is kept as ``_last``.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch
from torch import nn

from skilltree.checkpoint import Checkpoint
from skilltree.config.train import TrainConfig
from skilltree.errors import SkillTreeError
from skilltree.io import read_json, write_json
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.rl import losses
from skilltree.rl.critic import TwinCritic, polyak_update
from skilltree.rl.loop import EnvFactory, train_online
from skilltree.rl.replay import Batch, ReplayBuffer
from skilltree.rl.rollout import Selector, mixture_selector, tree_selector
from skilltree.runs import RunDir
from skilltree.seeding import seed_everything
from skilltree.tensorfiles import load_tensors, save_tensors
from skilltree.threads import torch_threads


class SkillModelLike(Protocol):
    """What Stage 2 needs from the Stage 1 skill model."""

    codebook: torch.Tensor
    prior: SoftDecisionTree

    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor: ...

    def decode(self, obs_raw: torch.Tensor, z: torch.Tensor) -> torch.Tensor: ...


@contextlib.contextmanager
def frozen(params: Sequence[nn.Parameter]) -> Iterator[None]:
    """Temporarily stop gradients into ``params`` (but not through the ops that use them)."""
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class TensorBatch(NamedTuple):
    """A replay `Batch` as torch tensors, states normalised, with the frozen prior's
    log-probabilities at both states (computed once per batch, used by two losses)."""

    obs: torch.Tensor
    skill: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    n_steps: torch.Tensor
    log_prior: torch.Tensor
    """(B, K) log prior(k | s)."""
    log_prior_next: torch.Tensor
    """(B, K) log prior(k | s')."""


class SkillSAC(nn.Module):
    """The learner: tree policy, frozen prior copy, trainable codebook, twin critics, alpha."""

    def __init__(self, skill_model: SkillModelLike, config: TrainConfig,
                 prior: nn.Module | None = None):
        """``prior``: any module with ``log_probs(obs) -> (B, K)`` and ``probs``, ``in_features``
        and ``n_classes`` (default: the skill model's tree prior). The policy starts as a copy of
        it, so baselines swap the policy class by passing their own prior."""
        super().__init__()
        self.config = config
        self.normalize_obs = skill_model.normalize_obs
        source = skill_model.prior if prior is None else prior
        # A frozen private copy: nothing Stage 2 does can change the skill model's prior.
        self.prior = copy.deepcopy(source).requires_grad_(False)
        self.policy = copy.deepcopy(source).requires_grad_(True)
        codebook = skill_model.codebook.detach().clone().float()
        self.codebook = nn.Parameter(codebook, requires_grad=config.finetune_codebook)
        num_skills, code_dim = codebook.shape
        if num_skills != self.prior.n_classes:
            raise SkillTreeError(f"codebook has {num_skills} codes but the prior predicts "
                                 f"{self.prior.n_classes} skills")
        if self.prior.in_features != skill_model.prior.in_features:
            raise SkillTreeError(f"prior reads {self.prior.in_features} features but the skill "
                                 f"model's states have {skill_model.prior.in_features}")
        if config.codebook_radius < 0:
            raise SkillTreeError(f"train.codebook_radius must be >= 0, got "
                                 f"{config.codebook_radius}")
        # The trust region: centres and each code's nearest-code distance (its radius is
        # `codebook_radius` times that), fixed by the pretrained codebook.
        self.register_buffer("codebook_init", codebook.clone())
        self.register_buffer("codebook_nn_dist", nearest_code_distance(codebook))
        obs_dim = self.prior.in_features
        self.critic = TwinCritic(obs_dim, code_dim, config.critic_hidden, config.critic_layers,
                                 config.critic_embed_dim, config.critic_code_hidden,
                                 config.critic_layer_norm)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(config.alpha_init)))

        router = [p for n, p in self.policy.named_parameters() if n.startswith("inner_")]
        rest = [p for n, p in self.policy.named_parameters() if not n.startswith("inner_")]
        # Cached parameter lists and ONE foreach Adam over named groups, each with its own lr:
        # at these sizes an update is dominated by per-tensor Python overhead, not arithmetic,
        # and Adam is elementwise, so one optimiser steps exactly as one per group would.
        self._critic_params = list(self.critic.parameters())
        self._target_params = list(self.critic_target.parameters())
        groups: list[dict[str, Any]] = [{"name": "policy", "params": rest,
                                         "lr": config.policy_lr}]
        if router:
            lr = config.policy_lr if config.router_lr is None else config.router_lr
            groups.append({"name": "router", "params": router, "lr": lr})
        if config.finetune_codebook:
            groups.append({"name": "codebook", "params": [self.codebook],
                           "lr": config.codebook_lr})
        groups.append({"name": "critic", "params": self._critic_params, "lr": config.critic_lr})
        groups.append({"name": "alpha", "params": [self.log_alpha], "lr": config.alpha_lr})
        self.opt = torch.optim.Adam(groups, foreach=True)

    @property
    def alpha(self) -> torch.Tensor:
        """The KL weight, detached: only its log is optimised (by `losses.alpha_loss`)."""
        return self.log_alpha.detach().exp()

    @torch.no_grad()
    def project_codebook(self) -> None:
        """Pull every code back into its trust region around the pretrained code."""
        offset = self.codebook - self.codebook_init
        norm = offset.norm(dim=1, keepdim=True)
        radii = self.config.codebook_radius * self.codebook_nn_dist
        scale = torch.clamp(radii.unsqueeze(1) / norm.clamp_min(1e-12), max=1.0)
        self.codebook.copy_(self.codebook_init + offset * scale)

    def codebook_shift(self) -> torch.Tensor:
        """Each code's displacement from its pretrained value over its trust radius, (K,)."""
        offset = (self.codebook.detach() - self.codebook_init).norm(dim=1)
        return offset / self.codebook_nn_dist

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"sac": self.opt}

    def learning_rates(self) -> dict[int, float]:
        """``id(parameter) -> learning rate`` over every optimised parameter."""
        return {id(p): g["lr"] for g in self.opt.param_groups for p in g["params"]}

    def batch_tensors(self, batch: Batch) -> TensorBatch:
        """Replay batch -> torch tensors, states normalised as the prior saw them in Stage 1,
        plus the frozen prior's log-probabilities at both states (one forward pass)."""
        t = {name: torch.from_numpy(np.asarray(v)) for name, v in batch._asdict().items()}
        obs = self.normalize_obs(t.pop("obs").float()).detach()
        next_obs = self.normalize_obs(t.pop("next_obs").float()).detach()
        with torch.no_grad():
            both = self.prior.log_probs(torch.cat([obs, next_obs]))
        log_prior, log_prior_next = both.split(len(obs))
        return TensorBatch(obs=obs, next_obs=next_obs, log_prior=log_prior,
                           log_prior_next=log_prior_next, **t)

    @torch.no_grad()
    def td_target(self, b: TensorBatch) -> torch.Tensor:
        """The critic target of a tensor batch (see `losses.soft_target`), (B,)."""
        cfg = self.config
        q_next = self.critic_target.combine(self.critic_target.trunk(b.next_obs),
                                            self.codebook.detach())
        discount = losses.step_discount(cfg.gamma, b.n_steps, cfg.skill_horizon)
        return losses.soft_target(b.reward, b.terminated, discount,
                                  self.policy.log_probs(b.next_obs), b.log_prior_next,
                                  q_next.min(0).values, self.alpha.detach())

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step of critics, policy (+ codebook) and alpha together; Polyak targets.

        All three losses are built from the same parameters and stepped together, as in the
        original SAC: the policy's Q reuses the critic step's trunk outputs, detached, so the
        trunks run forward and backward once per update, and one backward pass serves all.
        """
        cfg, b = self.config, self.batch_tensors(batch)
        alpha = self.alpha.detach()
        log_prior = b.log_prior

        # Critics: exact soft target over all K next skills, clipped double-Q.
        target = self.td_target(b)
        trunk = self.critic.trunk(b.obs)
        q = self.critic.combine(trunk, self.codebook.detach())  # (2, B, K)
        k = b.skill.view(1, -1, 1).expand(2, -1, 1)
        q_taken = q.gather(2, k).squeeze(2)
        critic_loss = losses.critic_loss((q_taken[0], q_taken[1]), target)

        # Policy (and codebook through psi): the critic is held fixed but differentiable.
        log_pi = self.policy.log_probs(b.obs)
        with frozen(self._critic_params):
            q_pi = self.critic.combine(trunk.detach(), self.codebook).min(0).values
            policy_loss = losses.policy_loss(log_pi, log_prior, q_pi, alpha)
        # Alpha toward the target divergence.
        kl = losses.kl_to_prior(log_pi.detach(), log_prior)
        alpha_loss = losses.alpha_loss(self.log_alpha, kl, cfg.delta)
        # The gradients are disjoint: the critic loss sees the codes detached, the policy loss
        # sees the critic frozen and alpha detached, the alpha loss sees KL detached.
        self.opt.zero_grad(set_to_none=True)
        (critic_loss + policy_loss + alpha_loss).backward()
        self.opt.step()
        if self.config.finetune_codebook:
            self.project_codebook()

        polyak_update(self._target_params, self._critic_params, cfg.tau)
        return {
            "losses/critic": float(critic_loss.detach()),
            "losses/policy": float(policy_loss.detach()),
            "losses/alpha": float(alpha_loss.detach()),
            "charts/alpha": float(alpha),
            "charts/kl": float(kl.mean()),
            "charts/entropy": float(losses.entropy(log_pi.detach()).mean()),
            "charts/q_taken": float(q_taken[0].detach().mean()),
            "charts/q_policy": float((log_pi.detach().exp() * q[0].detach()).sum(1).mean()),
            "charts/target": float(target.mean()),
            "charts/codebook_shift": float(self.codebook_shift().max()),
        }

def nearest_code_distance(codebook: torch.Tensor) -> torch.Tensor:
    """Euclidean distance from each code to its nearest other code, (K,)."""
    dist = torch.cdist(codebook, codebook)
    dist.fill_diagonal_(float("inf"))
    return dist.min(dim=1).values


# -- the learner train_online drives -----------------------------------------------------------
class SkillSACLearner:
    """A `SkillSAC` (tree or MLP policy) and its replay, in the shape `train_online` drives.

    Warm-up samples skills from the prior, training from the policy (mixed with the prior
    when ``prior_mix`` > 0: mode ``explore``). ``eval_modes`` maps
    metric-prefix suffixes to routings of the policy (`tree_selector`): Stage 2 evaluates the
    tree's sampled soft mixture (``eval_soft/``) and its most-probable leaf (``eval_hard/``);
    VQ-SPiRL's MLP policy its samples (``eval/``) and argmax (``eval_greedy/``).
    """

    warmup_mode = "prior"
    train_mode = "sample"

    def __init__(self, agent: SkillSAC, decode: Callable[[torch.Tensor, torch.Tensor],
                                                          torch.Tensor],
                 horizon: int, replay: ReplayBuffer, eval_modes: dict[str, str]):
        self.agent, self.decode, self.horizon, self.replay = agent, decode, horizon, replay
        self.eval_modes = dict(eval_modes)
        if agent.config.prior_mix > 0:
            self.train_mode = "explore"

    def selector(self, mode: str, num_envs: int, rng: np.random.Generator
                 ) -> tuple[Selector, torch.Tensor]:
        if mode == "explore":
            return mixture_selector(self.agent.policy, self.agent.prior, self.agent.normalize_obs,
                                    self.agent.config.prior_mix, rng), \
                self.agent.codebook.detach()
        net, routing = (self.agent.prior, "sample") if mode == "prior" else (self.agent.policy,
                                                                            mode)
        return tree_selector(net, self.agent.normalize_obs, routing, rng), \
            self.agent.codebook.detach()

    def store(self, batch: Batch, codebook: torch.Tensor) -> None:
        self.replay.add(*batch)

    def learn(self, batch_size: int) -> dict[str, float]:
        return self.agent.update(self.replay.sample(batch_size))

    def policy_state(self) -> dict[str, torch.Tensor]:
        state = {f"policy.{k}": v.clone() for k, v in self.agent.policy.state_dict().items()}
        return state | {"codebook": self.agent.codebook.detach().clone()}

    @torch.no_grad()
    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        self.agent.policy.load_state_dict({k.removeprefix("policy."): v for k, v in state.items()
                                           if k.startswith("policy.")})
        self.agent.codebook.copy_(state["codebook"])

    def save(self, ckpt: Checkpoint) -> None:
        ckpt.put_module("agent", self.agent)
        for name, opt in self.agent.optimizers().items():
            ckpt.put_optimizer(name, opt)
        self.replay.put(ckpt)

    def load(self, ckpt: Checkpoint) -> None:
        ckpt.restore_module("agent", self.agent)
        for name, opt in self.agent.optimizers().items():
            ckpt.restore_optimizer(name, opt)
        self.replay = ReplayBuffer.restore(ckpt)

    def progress_info(self) -> str:
        return f"alpha {float(self.agent.alpha):.3g}"


TREE_EVAL_MODES = {"soft": "sample", "hard": "hard"}
"""Stage 2's evaluation modes: the soft mixture, sampled, and the most-probable-leaf route."""


# -- artifacts ----------------------------------------------------------------------------------
def policy_paths(run_dir: RunDir, which: str = "") -> tuple[Path, Path]:
    """The (tree JSON, codebook) paths of the trained policy; ``which``: "", "best" or "last"."""
    suffix = f"_{which}" if which else ""
    return (run_dir.checkpoints / f"policy_tree{suffix}.json",
            run_dir.checkpoints / f"policy_codebook{suffix}.safetensors")


def _write_policy(agent: SkillSAC, paths: tuple[Path, Path]) -> None:
    write_json(paths[0], agent.policy.to_json())
    save_tensors(paths[1], {"codebook": agent.codebook.detach()})


def load_trained_policy(run_dir: RunDir) -> tuple[SoftDecisionTree, torch.Tensor]:
    """The trained tree and fine-tuned codebook (K, Dz) written at the end of `train`."""
    tree_path, codebook_path = policy_paths(run_dir)
    tree = SoftDecisionTree.from_json(read_json(tree_path))
    return tree, load_tensors(codebook_path)["codebook"]


# -- training -----------------------------------------------------------------------------------
def train(config: TrainConfig, skill_model: SkillModelLike, env_factory: EnvFactory,
          run_dir: RunDir | str | Path, resume: bool = False, progress: bool = True
          ) -> dict[str, Any]:
    """Train the tree policy; return counters, the selected and final evaluations and the
    artifact paths.

    ``env_factory(num_envs, seed)`` builds the batched task env (called twice: training and
    evaluation envs). ``resume=True`` continues from ``checkpoints/train`` if present. The loop
    is `skilltree.rl.loop.train_online`, the one the RL baselines use.
    """
    run_dir = run_dir if isinstance(run_dir, RunDir) else RunDir(run_dir)
    run_dir.create()
    model_horizon = getattr(skill_model, "horizon", None)
    if model_horizon is None:  # `SkillModel` keeps it in its config
        model_horizon = getattr(getattr(skill_model, "config", None), "horizon", None)
    if model_horizon is not None and int(model_horizon) != config.skill_horizon:
        raise SkillTreeError(f"train.skill_horizon={config.skill_horizon} but the skill model "
                             f"was trained with horizon {model_horizon}")
    if isinstance(skill_model, nn.Module):
        skill_model.eval()  # the decoder runs in inference mode (BatchNorm running stats)

    with torch_threads(config.num_threads):
        seed_everything(config.seed)
        agent = SkillSAC(skill_model, config)
        replay = ReplayBuffer(config.replay_capacity, agent.prior.in_features,
                              seed=config.seed + 2)
        learner = SkillSACLearner(agent, skill_model.decode, config.skill_horizon, replay,
                                  TREE_EVAL_MODES)
        out = train_online(learner, config, env_factory, run_dir, progress=progress,
                           resume=resume,
                           on_last=lambda _: _write_policy(agent, policy_paths(run_dir, "last")))
    # train_online left the selected policy in the agent (the best one under keep_best).
    _write_policy(agent, policy_paths(run_dir))
    if config.keep_best:
        _write_policy(agent, policy_paths(run_dir, "best"))
    tree_path, codebook_path = policy_paths(run_dir)
    return {**out, "alpha": float(agent.alpha), "policy_tree": str(tree_path),
            "policy_codebook": str(codebook_path)}
