"""The methods a sweep can run: `MethodSpec`, the built-in `METHODS` and `register_method`."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from skilltree.baselines.runner import run_baseline
from skilltree.collect import collect
from skilltree.config import Config
from skilltree.pipeline import run_all


@dataclass(frozen=True)
class MethodSpec:
    """How the sweep runs one method and where it finds the method's learning curve."""

    run: Callable[[Config], Any]
    """Runs one cell: fills `cfg.run_dir_path` + `suffix` with results.json (and metrics.csv)."""
    curve_metric: str = "eval/acs_mean"
    """metrics.csv scalar plotted against environment steps in the learning-curve figure."""
    curve_stage: str | None = None
    """Stage of that scalar in metrics.csv; None = whichever stage logged it."""
    prepare: Callable[[Config], Any] | None = None
    """Run once per dataset in the driver, before any cell (shared inputs, e.g. the play data)."""
    available: Callable[[], str | None] = lambda: None
    """Returns why the method cannot run here (a one-line reason), or None when it can."""
    suffix: str | None = None
    """None: the cell runs in ``<env>/<method>/seed<k>``. A string: in ``<env>/seed<k><suffix>``,
    beside the SkillTree run of the same env and seed (how baselines find what they reuse)."""
    needs: tuple[str, ...] = ()
    """Methods whose cell of the same env and seed must finish first when both are in the sweep
    (the runs this one reuses); if that cell fails, this one trains what it needs itself."""
    ignores: tuple[str, ...] = ()
    """Config sections the method never reads. They are left out of its cell fingerprint, so
    changing them (e.g. SkillTree's distillation) neither reruns its finished cells nor
    discards an interrupted cell's checkpoints."""


def prepare_dataset(cfg: Config) -> None:
    """Generate the preset's play dataset once, so parallel cells never write it concurrently."""
    if cfg.dataset is not None:
        return
    collect(cfg.collect, cfg.preset.family, progress=False)


def _run_skilltree(cfg: Config) -> None:
    run_all(cfg)


@dataclass(frozen=True)
class _BaselineRun:
    """A picklable callable running one baseline by name."""

    name: str

    def __call__(self, cfg: Config) -> None:
        run_baseline(cfg, self.name)


def _baselines_available() -> str | None:
    if importlib.util.find_spec("skilltree.baselines.runner") is None:
        return "skilltree.baselines.runner is not installed in this checkout"
    return None


METHODS: dict[str, MethodSpec] = {
    "skilltree": MethodSpec(run=_run_skilltree, curve_metric="eval_soft/acs_mean",
                            curve_stage="train", prepare=prepare_dataset, suffix=""),
    **{name: MethodSpec(run=_BaselineRun(name), curve_metric="eval/acs_mean",
                        prepare=prepare_dataset, available=_baselines_available,
                        suffix=f"-{name}", needs=needs, ignores=ignores)
       for name, needs, ignores in (
           ("spirl", (), ("distill", "explain")),
           ("vq-spirl", ("skilltree",), ("explain",)),  # it distils its policy too
           ("bc-sac", (), ("distill", "explain")),
           ("cart", ("spirl",), ("distill", "explain")))},
}
"""The methods `skilltree sweep --methods` knows; `register_method` adds to it."""


def register_method(name: str, spec: MethodSpec) -> None:
    """Make `name` usable in `SweepConfig.methods` (the local pool needs `fork` or an importable
    `spec.run`; Ray pickles it with cloudpickle)."""
    METHODS[name] = spec
