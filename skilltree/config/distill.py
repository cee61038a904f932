"""Stage 3 settings: the roll-outs, the data cleaning and the CART of distillation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from skilltree.errors import SkillTreeError

CRITERIA = ("gini", "entropy", "log_loss")
"""scikit-learn's split criteria for a classification tree."""


BEST_OF = ("gini", "entropy")
"""The criteria `criterion="best"` fits, in tie-breaking order (log_loss is entropy's alias)."""


@dataclass(frozen=True)
class DistillConfig:
    """Stage 3 settings: what to roll out, how to clean it, and the CARTs to fit.

    The paper's D and DC+D trees take only `max_depth`, `dc_threshold`, `heldout_fraction` and
    `seed` from here; the other CART settings are those of our trees, which are separate rows.
    """

    episodes: int = 1000
    """Roll-outs of the high-level policy to record (the paper uses ~1000 trajectories)."""
    max_depth: int = 6
    """CART depth of every row's tree (the paper's and ours); 6 gives at most 64 leaves, the
    paper's complexity budget."""
    criterion: Literal["best", "gini", "entropy", "log_loss"] = "best"
    """Split criterion of OUR trees, whose rows it names ("D (ours: gini criterion)", ...;
    DC+D+DAgger too); the
    paper's D and DC+D rows and the depth sweep always use gini and ignore it. "best" fits one
    tree with gini and one with entropy and keeps the one that agrees more with its training
    targets (ties: gini), at the same depth budget. Greedy CART is myopic: on some roll-out
    sets one criterion's first splits lead it into a much worse tree than the other's
    (docs/design.md, "Split criterion of the distilled tree"). The choice never looks at the
    held-out trajectories, so `fidelity` stays an unbiased measure."""
    labels: Literal["most_likely", "sampled"] = "most_likely"
    """Training targets of our trees: the policy's argmax skill, or the skill it actually
    executed (sampled, the authors' code); the paper's rows always use the most likely skill.
    Fidelity is always measured against the most likely skill."""
    dc_threshold: int | None = 2
    """Data cleaning: keep trajectories that completed MORE than this many subtasks (the paper's
    2 for Kitchen and CALVIN, 1 for Office). The paper's DC+D row and the depth sweep use it as
    it is, never lowered: when too few roll-outs pass to fit and hold out, those rows are n/a
    with the reason. None keeps every trajectory (DC+D becomes D)."""
    dc_min_fraction: float = 0.1
    """Our DC+D ("DC+D (ours: ..., threshold fallback)", and DAgger, which starts from it) never
    fits on fewer than this fraction of the roll-outs: when fewer pass `dc_threshold`, its
    threshold is lowered one subtask at a time until enough do (`effective_dc_threshold`), so a
    policy that completes 3 subtasks once in 300 roll-outs does not give a tree fitted on that
    single episode. 0 = only when none pass. The paper's rows ignore it."""
    heldout_fraction: float = 0.2
    """Fraction of (cleaned) TRAJECTORIES held out to measure fidelity; their states never reach
    the fit, so the number says how well the tree imitates the policy on unseen episodes."""
    min_samples_leaf: int = 1
    """Smallest number of training states in a leaf of our trees (sklearn's
    `min_samples_leaf`); the paper's rows use sklearn's default, 1."""
    dagger_rounds: int = 4
    """Rounds of DAgger for the "DC+D+DAgger" tree (ours, starting from our DC+D): roll out the
    current CART, label the states it visits with the policy, add them to the training set,
    refit. 0 fits no DAgger tree."""
    dagger_episodes: int = 200
    """CART roll-outs per DAgger round."""
    dagger_select: bool = True
    """Keep the DAgger tree (the start tree included) whose own `dagger_episodes` roll-outs
    completed the most subtasks on average (ties: the later). The last refit gets one extra
    batch of roll-outs to compete, whose states are not added. False keeps the last refit."""
    depth_sweep: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """Depths at which the paper's DC+D (gini, `dc_threshold` never lowered) is also fitted on
    the same roll-outs and evaluated on the evaluate stage's start states, to show how small the
    explanation can be; empty fits none. Each distinct tree costs one more evaluation."""
    seed: int = 0
    """Seeds the held-out split and the CART's tie-breaking (`random_state`)."""

    def __post_init__(self) -> None:
        problems = []
        if self.episodes < 1:
            problems.append(f"episodes must be >= 1, got {self.episodes}")
        if self.max_depth < 1:
            problems.append(f"max_depth must be >= 1, got {self.max_depth}")
        if self.criterion not in ("best", *CRITERIA):
            problems.append(
                f"criterion must be best, gini, entropy or log_loss, got {self.criterion!r}")
        if self.labels not in ("most_likely", "sampled"):
            problems.append(f"labels must be most_likely or sampled, got {self.labels!r}")
        if not 0.0 <= self.heldout_fraction < 1.0:
            problems.append(f"heldout_fraction must be in [0, 1), got {self.heldout_fraction}")
        if not 0.0 <= self.dc_min_fraction <= 1.0:
            problems.append(f"dc_min_fraction must be in [0, 1], got {self.dc_min_fraction}")
        if self.min_samples_leaf < 1:
            problems.append(f"min_samples_leaf must be >= 1, got {self.min_samples_leaf}")
        if self.dagger_rounds < 0:
            problems.append(f"dagger_rounds must be >= 0, got {self.dagger_rounds}")
        if self.dagger_episodes < 1:
            problems.append(f"dagger_episodes must be >= 1, got {self.dagger_episodes}")
        if any(d < 1 for d in self.depth_sweep) or len(set(self.depth_sweep)) != len(
                self.depth_sweep):
            problems.append(f"depth_sweep must hold distinct depths >= 1, got "
                            f"{list(self.depth_sweep)}")
        if problems:
            raise SkillTreeError("DistillConfig: " + "; ".join(problems))
