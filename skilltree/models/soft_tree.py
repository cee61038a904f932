"""Soft decision tree (Frosst and Hinton 2017; SkillTree eqs. 2-3), the prior and the policy.

A complete binary tree of depth `d`: `2**d - 1` inner nodes and `2**d` leaves, numbered breadth
first (root 0, children of node n are 2n+1 = LEFT and 2n+2 = RIGHT; leaf l is node
`2**d - 1 + l`). Inner node n routes left with probability ``p_n(x) = sigmoid(w_n . x + b_n)``.
A leaf's path probability ``mu_l(x)`` is the product of the branch probabilities on its
root-to-leaf path; leaf l holds logits ``w_l`` in R^K and outputs ``softmax(w_l)``, independent
of x. The soft output is ``sum_l mu_l(x) softmax(w_l)``.

Everything is computed in log space (``log sigmoid(a)`` left, ``log sigmoid(-a)`` right, a
``logsumexp`` over leaves) because deep paths multiply many small probabilities and the RL loss
needs ``log pi`` to be finite and accurate.

Two hard routings exist and are NOT the same leaf in general, so callers must name one:
``"most_probable"`` is the leaf with the largest path probability (argmax of ``mu``), ``"greedy"``
descends from the root following ``p_n > 0.5`` at each node (ties go right). No temperature is
added: the logits ``w_n . x + b_n`` already have a free scale, so a temperature would be a
redundant parameter.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import nn

HardRule = Literal["most_probable", "greedy"]
_FORMAT = "skilltree.soft_decision_tree"
_VERSION = 1


class SoftDecisionTree(nn.Module):
    """A complete soft binary decision tree classifier over ``in_features`` inputs.

    Parameters: ``inner_weight`` (n_inner, in_features), ``inner_bias`` (n_inner,),
    ``leaf_logits`` (n_leaves, n_classes). Names of features and classes are kept so that
    explanations and exported trees read in the caller's vocabulary.
    """

    def __init__(
        self,
        in_features: int,
        n_classes: int,
        depth: int = 6,
        feature_names: Sequence[str] | None = None,
        class_names: Sequence[str] | None = None,
    ):
        super().__init__()
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        if in_features < 1 or n_classes < 1:
            raise ValueError(
                f"in_features and n_classes must be >= 1, got {in_features}, {n_classes}"
            )
        self.in_features = int(in_features)
        self.n_classes = int(n_classes)
        self.depth = int(depth)
        self.feature_names = _names(feature_names, in_features, "x", "feature_names")
        self.class_names = _names(class_names, n_classes, "skill_", "class_names")

        n_inner = 2**depth - 1
        # Same init as nn.Linear (uniform +-1/sqrt(fan_in)) for the routers; leaves start small
        # but NOT equal: with identical leaves the output ignores routing and the inner nodes
        # receive exactly zero gradient.
        bound = 1.0 / in_features**0.5
        self.inner_weight = nn.Parameter(torch.empty(n_inner, in_features).uniform_(-bound, bound))
        self.inner_bias = nn.Parameter(torch.empty(n_inner).uniform_(-bound, bound))
        self.leaf_logits = nn.Parameter(0.1 * torch.randn(2**depth, n_classes))
        # routes[n, l] = 1 if leaf l's path goes left at inner node n, routes[n_inner + n, l] = 1
        # if it goes right: log mu = [log p_left, log p_right] @ routes, one matmul for the
        # whole tree. A constant of the structure, so not part of the state dict.
        routes = torch.zeros(2 * n_inner, 2**depth)
        for leaf in range(2**depth):
            for node, side in self.leaf_path(leaf):
                routes[node if side == "left" else n_inner + node, leaf] = 1.0
        self.register_buffer("routes", routes, persistent=False)

    # -- structure ------------------------------------------------------------------------------
    @property
    def num_leaves(self) -> int:
        return 2**self.depth

    @property
    def num_inner(self) -> int:
        return 2**self.depth - 1

    def leaf_path(self, leaf: int) -> list[tuple[int, str]]:
        """The (node id, "left"/"right") pairs from the root down to leaf index ``leaf``."""
        if not 0 <= leaf < self.num_leaves:
            raise ValueError(f"leaf must be in [0, {self.num_leaves}), got {leaf}")
        node, path = leaf + self.num_inner, []
        while node > 0:
            parent = (node - 1) // 2
            path.append((parent, "left" if node == 2 * parent + 1 else "right"))
            node = parent
        return path[::-1]

    # -- routing --------------------------------------------------------------------------------
    def _check(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 2 or x.shape[1] != self.in_features:
            raise ValueError(
                f"SoftDecisionTree expects input of shape (B, {self.in_features}), "
                f"got {tuple(x.shape)}"
            )
        return x.to(self.inner_weight.dtype)

    def node_logits(self, x: torch.Tensor) -> torch.Tensor:
        """``w_n . x + b_n`` for every inner node, (B, n_inner); p_left = sigmoid of it."""
        return F.linear(self._check(x), self.inner_weight, self.inner_bias)

    def inner_probabilities(self, x: torch.Tensor) -> torch.Tensor:
        """Probability of going LEFT at every inner node, (B, n_inner)."""
        return torch.sigmoid(self.node_logits(x))

    def log_path_probabilities(self, x: torch.Tensor) -> torch.Tensor:
        """``log mu_l(x)``, (B, L): the sum of the log branch probabilities along each leaf's
        path, for all leaves at once as one matmul with the 0/1 `routes` matrix."""
        a = self.node_logits(x)
        return torch.cat((F.logsigmoid(a), F.logsigmoid(-a)), 1) @ self.routes.to(a.dtype)

    def path_probabilities(self, x: torch.Tensor) -> torch.Tensor:
        """``mu_l(x)``, (B, L); rows sum to 1."""
        return self.log_path_probabilities(x).exp()

    # -- soft output ----------------------------------------------------------------------------
    def log_probs(self, x: torch.Tensor) -> torch.Tensor:
        """``log sum_l mu_l(x) softmax(w_l)``, (B, K): a max-shifted logsumexp over leaves.

        ``log sum_l exp(a_l + b_lk) = a* + b*_k + log sum_l exp(a_l - a*) exp(b_lk - b*_k)``
        with a = log mu (B, L), b = log softmax(leaves) (L, K), a* and b*_k their maxima over
        leaves. The inner sum is a (B, L) @ (L, K) matmul done in float64, where it cannot
        underflow unless leaf logits differ by hundreds; it equals the (B, L, K) logsumexp but
        costs about a quarter of the time, which matters because RL evaluates it several times
        per update.
        """
        log_mu = self.log_path_probabilities(x).double()  # (B, L)
        log_leaf = F.log_softmax(self.leaf_logits.double(), dim=-1)  # (L, K)
        a_max = log_mu.max(dim=1, keepdim=True).values.detach()
        b_max = log_leaf.max(dim=0, keepdim=True).values.detach()
        mix = torch.exp(log_mu - a_max) @ torch.exp(log_leaf - b_max)
        return (torch.log(mix) + a_max + b_max).to(self.leaf_logits.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Log-probabilities of the soft mixture, (B, K) (same as `log_probs`)."""
        return self.log_probs(x)

    def probs(self, x: torch.Tensor) -> torch.Tensor:
        """Soft mixture probabilities, (B, K)."""
        return self.log_probs(x).exp()

    # -- hard output ----------------------------------------------------------------------------
    def hard_leaf(self, x: torch.Tensor, rule: HardRule = "most_probable") -> torch.Tensor:
        """Leaf index (B,) long under ``rule`` (see the module docstring)."""
        if rule == "most_probable":
            return self.log_path_probabilities(x).argmax(dim=1)
        if rule == "greedy":
            go_left = self.node_logits(x) > 0  # p_n > 0.5
            node = torch.zeros(go_left.shape[0], dtype=torch.long, device=go_left.device)
            for _ in range(self.depth):
                left = go_left.gather(1, node.unsqueeze(1)).squeeze(1)
                node = torch.where(left, 2 * node + 1, 2 * node + 2)
            return node - self.num_inner
        raise ValueError(f"rule must be 'most_probable' or 'greedy', got {rule!r}")

    def hard_log_probs(self, x: torch.Tensor, rule: HardRule = "most_probable") -> torch.Tensor:
        """``log softmax(w_leaf)`` of the hard-routed leaf, (B, K)."""
        return F.log_softmax(self.leaf_logits, dim=-1)[self.hard_leaf(x, rule)]

    # -- explanation ----------------------------------------------------------------------------
    @torch.no_grad()
    def explain(
        self, x: torch.Tensor, rule: HardRule = "most_probable", top_k: int = 3
    ) -> dict[str, Any]:
        """The hard path one state takes, in the caller's feature and class names.

        For each inner node on the path: its id, depth, ``p_left``, the direction taken, the
        probability of that branch, and its ``top_k`` features by largest |weight| (name,
        weight, the state's value). Then the leaf, its path probability and skill distribution,
        and the soft mixture for comparison.
        """
        x = torch.as_tensor(x)
        if x.dim() != 1 or x.shape[0] != self.in_features:
            raise ValueError(f"explain expects one state of shape ({self.in_features},), "
                             f"got {tuple(x.shape)}")
        xb = x.unsqueeze(0).to(self.inner_weight.dtype)
        p_left = self.inner_probabilities(xb)[0]
        leaf = int(self.hard_leaf(xb, rule)[0])
        k = min(top_k, self.in_features)
        nodes = []
        for node, direction in self.leaf_path(leaf):
            w = self.inner_weight[node]
            order = torch.argsort(w.abs(), descending=True)[:k].tolist()
            p = float(p_left[node])
            nodes.append({
                "node": node,
                "depth": len(nodes),
                "p_left": p,
                "direction": direction,
                "branch_probability": p if direction == "left" else 1.0 - p,
                "bias": float(self.inner_bias[node]),
                "top_features": [
                    {"name": self.feature_names[i], "index": i, "weight": float(w[i]),
                     "value": float(xb[0, i])}
                    for i in order
                ],
            })
        leaf_dist = F.softmax(self.leaf_logits[leaf], dim=-1).tolist()
        soft = self.probs(xb)[0].tolist()
        return {
            "rule": rule,
            "path": nodes,
            "leaf": leaf,
            "leaf_node": leaf + self.num_inner,
            "path_probability": float(self.path_probabilities(xb)[0, leaf]),
            "leaf_distribution": dict(zip(self.class_names, leaf_dist, strict=True)),
            "leaf_argmax": self.class_names[max(range(self.n_classes), key=leaf_dist.__getitem__)],
            "soft_distribution": dict(zip(self.class_names, soft, strict=True)),
        }

    # -- (de)serialisation ----------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """All parameters and names as plain JSON (float32 -> double is exact, so it reloads
        bit-identically)."""
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "in_features": self.in_features,
            "n_classes": self.n_classes,
            "depth": self.depth,
            "feature_names": list(self.feature_names),
            "class_names": list(self.class_names),
            "inner_weight": self.inner_weight.detach().cpu().float().tolist(),
            "inner_bias": self.inner_bias.detach().cpu().float().tolist(),
            "leaf_logits": self.leaf_logits.detach().cpu().float().tolist(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SoftDecisionTree:
        """Rebuild a tree written by `to_json`."""
        if d.get("format") != _FORMAT:
            raise ValueError(f"not a soft decision tree export (format={d.get('format')!r})")
        if d.get("version") != _VERSION:
            raise ValueError(f"unsupported soft decision tree version {d.get('version')!r}")
        tree = cls(d["in_features"], d["n_classes"], d["depth"], d["feature_names"],
                   d["class_names"])
        with torch.no_grad():
            for name in ("inner_weight", "inner_bias", "leaf_logits"):
                param = getattr(tree, name)
                value = torch.tensor(d[name], dtype=torch.float32)
                if value.shape != param.shape:
                    raise ValueError(f"{name}: shape {tuple(value.shape)} != {tuple(param.shape)}")
                param.copy_(value)
        return tree

    @torch.no_grad()
    def copy_from(self, other: SoftDecisionTree) -> SoftDecisionTree:
        """Copy parameters and names from a tree of the same shape (e.g. policy <- prior)."""
        shape = (self.in_features, self.n_classes, self.depth)
        other_shape = (other.in_features, other.n_classes, other.depth)
        if shape != other_shape:
            raise ValueError(f"tree shape (in, K, depth) {shape} != {other_shape}")
        self.inner_weight.copy_(other.inner_weight)
        self.inner_bias.copy_(other.inner_bias)
        self.leaf_logits.copy_(other.leaf_logits)
        self.feature_names = tuple(other.feature_names)
        self.class_names = tuple(other.class_names)
        return self

    def extra_repr(self) -> str:
        return (f"in_features={self.in_features}, n_classes={self.n_classes}, "
                f"depth={self.depth}, leaves={self.num_leaves}")


def _names(names: Sequence[str] | None, n: int, prefix: str, what: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{prefix}{i}" for i in range(n))
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise ValueError(f"{what} has {len(names)} entries, expected {n}")
    return names
