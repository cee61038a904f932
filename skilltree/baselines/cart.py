"""CART baseline: a depth-10 regression tree imitating a trained SPiRL agent on RAW actions.

The paper's "CART" row asks whether an explainable tree can be had without skills: roll out the
trained SPiRL agent (skills sampled, decoder acting), record (s_t, a_t) at EVERY env step over
~1000 trajectories, and fit ``DecisionTreeRegressor(max_depth=10)`` state -> action
(multi-output). It then acts every env step by itself: a = tree(s). Its leaf count (up to 1024)
is the complexity the paper compares with SkillTree's 64.

Every leaf predicts the mean of the teacher actions that reached it, and teacher actions are
decoder outputs in [-1, 1], so the tree's actions lie within the action bounds by construction;
`CartPolicy.predict` also clips, which keeps the guarantee for any tree loaded from a file.
Trees are stored as JSON of the fitted arrays (no pickle), like the distilled trees.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sklearn
import torch
from sklearn.tree import DecisionTreeRegressor
from sklearn.tree._tree import NODE_DTYPE, Tree

from skilltree.config.baselines import CartConfig
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.io import read_json, write_json

_FORMAT = "skilltree.cart_policy"


@dataclass(frozen=True)
class ImitationData:
    """(state, action) at every env step of teacher roll-outs, grouped into trajectories."""

    states: np.ndarray
    """(M, D) float32 states."""
    actions: np.ndarray
    """(M, A) float32 actions the teacher executed there."""
    trajectory_ids: np.ndarray
    """(M,) int64 trajectory of each step, 0..T-1."""
    completed: np.ndarray
    """(T,) int64 subtasks each trajectory completed in order."""


@torch.no_grad()
def record_teacher(env: Any, choose_z: Callable[[np.ndarray], np.ndarray],
                   decode: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], horizon: int,
                   episodes: int, seed: int) -> ImitationData:
    """Roll out a skill policy in whole rounds of N envs and record every executed env step.

    Every `horizon` steps ``choose_z(obs (N, D)) -> (N, Dz)`` picks each env's skill; the decoder
    acts in between. An env that ended is still stepped with the others (the batched env allows
    it) but nothing more is recorded for it. Round r resets with a seed drawn from
    ``default_rng(seed)``, so the same seed gives the same trajectories.
    """
    rng = np.random.default_rng(seed)
    states, actions, traj, completed = [], [], [], []
    while len(completed) < episodes:
        obs = np.asarray(env.reset(seed=int(rng.integers(0, 2**31 - 1))), dtype=np.float32)
        n = obs.shape[0]
        alive = np.ones(n, dtype=bool)
        first_id = len(completed)
        done_count = np.zeros(n, dtype=np.int64)
        z, t = None, 0
        while alive.any():
            if t % horizon == 0:
                z = torch.as_tensor(choose_z(obs), dtype=torch.float32)
            act = decode(torch.from_numpy(obs), z).numpy().astype(np.float32)
            live = np.flatnonzero(alive)
            states.append(obs[live])
            actions.append(act[live])
            traj.append(first_id + live)
            obs, _, term, trunc, info = env.step(act)
            obs = np.asarray(obs, dtype=np.float32)
            ended = alive & (np.asarray(term) | np.asarray(trunc))
            done_count[ended] = np.asarray(info["num_completed"])[ended]
            alive &= ~ended
            t += 1
        completed.extend(done_count.tolist())
    keep = np.concatenate(traj) < episodes  # the last round may overshoot
    return ImitationData(np.concatenate(states)[keep], np.concatenate(actions)[keep],
                         np.concatenate(traj)[keep].astype(np.int64),
                         np.asarray(completed[:episodes], dtype=np.int64))


class CartPolicy:
    """A multi-output CART regressor state -> raw action, with actions clipped to the bounds.

    scikit-learn discipline: `__init__` stores hyperparameters, `fit` returns self, fitted
    attributes end in ``_`` (`tree_` is the fitted `DecisionTreeRegressor`).
    """

    def __init__(self, max_depth: int = 10, min_samples_leaf: int = 1, random_state: int = 0,
                 action_low: float = -1.0, action_high: float = 1.0):
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.random_state = random_state
        self.action_low = action_low
        self.action_high = action_high

    def fit(self, states: np.ndarray, actions: np.ndarray) -> CartPolicy:
        x = np.ascontiguousarray(np.asarray(states, dtype=np.float32))
        y = np.asarray(actions, dtype=np.float64)
        if x.ndim != 2 or y.ndim != 2 or len(x) != len(y) or len(x) == 0:
            raise SkillTreeError(f"CartPolicy.fit: need (M, D) states and (M, A) actions, got "
                                 f"{x.shape} and {y.shape}")
        self.tree_ = DecisionTreeRegressor(max_depth=self.max_depth,
                                           min_samples_leaf=self.min_samples_leaf,
                                           random_state=self.random_state).fit(x, y)
        self.n_features_in_ = x.shape[1]
        self.n_outputs_ = y.shape[1]
        return self

    def _check(self) -> None:
        if not hasattr(self, "tree_"):
            raise SkillTreeError("CartPolicy is not fitted")

    @property
    def n_leaves(self) -> int:
        self._check()
        return int(self.tree_.get_n_leaves())

    @property
    def depth(self) -> int:
        self._check()
        return int(self.tree_.get_depth())

    def predict(self, states: np.ndarray) -> np.ndarray:
        """(N, A) float32 actions within [action_low, action_high] for (N, D) raw states."""
        self._check()
        x = np.asarray(states, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.n_features_in_:
            raise SkillTreeError(f"CartPolicy: expected states of shape (N, "
                                 f"{self.n_features_in_}), got {x.shape}")
        out = self.tree_.predict(np.ascontiguousarray(x), check_input=False)
        out = np.asarray(out, dtype=np.float32).reshape(len(x), self.n_outputs_)
        return np.clip(out, self.action_low, self.action_high)

    # -- persistence ------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        self._check()
        est, tree = self.tree_, self.tree_.tree_
        return {
            "format": _FORMAT, "sklearn_version": sklearn.__version__,
            "hyperparameters": {"max_depth": self.max_depth,
                                "min_samples_leaf": self.min_samples_leaf,
                                "random_state": self.random_state,
                                "action_low": self.action_low, "action_high": self.action_high},
            "params": {k: v for k, v in est.get_params().items()
                       if v is None or isinstance(v, bool | int | float | str)},
            "n_features_in": int(self.n_features_in_), "n_outputs": int(self.n_outputs_),
            "max_depth_fitted": int(tree.max_depth), "node_count": int(tree.node_count),
            **{key: getattr(tree, key).tolist() for key in _NODE_ARRAYS},
            "missing_go_to_left": tree.missing_go_to_left.astype(int).tolist(),
            "value": tree.value.tolist(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CartPolicy:
        """Rebuild a fitted policy from `to_json` output via the Tree's own `__setstate__`."""
        try:
            if d.get("format") != _FORMAT:
                raise ValueError(f"format is {d.get('format')!r}, expected {_FORMAT!r}")
            n_nodes, n_out = int(d["node_count"]), int(d["n_outputs"])
            n_features = int(d["n_features_in"])
            nodes = np.zeros(n_nodes, dtype=NODE_DTYPE)
            for field, key in _NODE_FIELDS:
                column = np.asarray(d[key])
                if column.shape != (n_nodes,):
                    raise ValueError(f"{key} has shape {column.shape}, expected ({n_nodes},)")
                nodes[field] = column
            values = np.ascontiguousarray(np.asarray(d["value"], dtype=np.float64))
            if values.shape != (n_nodes, n_out, 1):
                raise ValueError(f"value has shape {values.shape}, expected "
                                 f"({n_nodes}, {n_out}, 1)")
            tree = Tree(n_features, np.ones(n_out, dtype=np.intp), n_out)
            tree.__setstate__({"max_depth": int(d["max_depth_fitted"]), "node_count": n_nodes,
                               "nodes": nodes, "values": values})
            allowed = set(inspect.signature(DecisionTreeRegressor).parameters)
            est = DecisionTreeRegressor(**{k: v for k, v in d["params"].items() if k in allowed})
            est.n_features_in_, est.n_outputs_, est.max_features_ = n_features, n_out, n_features
            est.tree_ = tree
            policy = cls(**d["hyperparameters"])
            policy.tree_, policy.n_features_in_, policy.n_outputs_ = est, n_features, n_out
            return policy
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"CART policy JSON is not valid: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> None:
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CartPolicy:
        try:
            return cls.from_json(read_json(path))
        except ArtifactError as exc:
            raise ArtifactError(f"{path}: {exc}") from None


_NODE_ARRAYS = ("children_left", "children_right", "feature", "threshold", "impurity",
                "n_node_samples", "weighted_n_node_samples")
_NODE_FIELDS = (("left_child", "children_left"), ("right_child", "children_right"),
                ("feature", "feature"), ("threshold", "threshold"), ("impurity", "impurity"),
                ("n_node_samples", "n_node_samples"),
                ("weighted_n_node_samples", "weighted_n_node_samples"),
                ("missing_go_to_left", "missing_go_to_left"))


def fit_cart(data: ImitationData, config: CartConfig, seed: int
             ) -> tuple[CartPolicy, dict[str, Any]]:
    """Fit the CART on the training trajectories; report held-out action error and size."""
    n_traj = len(data.completed)
    rng = np.random.default_rng(seed)
    n_held = int(round(config.heldout_fraction * n_traj)) if n_traj >= 2 else 0
    n_held = min(n_held, n_traj - 1)
    held = set(rng.permutation(n_traj)[:n_held].tolist())
    is_held = np.isin(data.trajectory_ids, list(held))
    policy = CartPolicy(config.max_depth, config.min_samples_leaf, random_state=seed).fit(
        data.states[~is_held], data.actions[~is_held])
    report: dict[str, Any] = {
        "n_leaves": policy.n_leaves, "depth": policy.depth,
        "teacher_trajectories": n_traj, "teacher_acs_mean": float(data.completed.mean()),
        "train_states": int((~is_held).sum()), "heldout_states": int(is_held.sum()),
        "train_action_mse": float(np.mean(
            (policy.predict(data.states[~is_held]) - data.actions[~is_held]) ** 2)),
        "heldout_action_mse": None, "heldout_action_r2": None,
    }
    if is_held.any():
        target = data.actions[is_held]
        err = float(np.mean((policy.predict(data.states[is_held]) - target) ** 2))
        var = float(np.mean((target - target.mean(0)) ** 2))
        report["heldout_action_mse"] = err
        report["heldout_action_r2"] = 1.0 - err / var if var > 0 else None
    return policy, report
