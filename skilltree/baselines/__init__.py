"""The paper's baselines, run side by side with SkillTree: SPiRL, VQ-SPiRL, BC+SAC and CART.

`run_baseline(cfg, name)` trains and evaluates one of them into its own run directory with the
same environment, dataset, env-step budget and evaluation as SkillTree (see `runner`);
`evaluate_baseline_run(path)` recomputes a finished run's final table without writing.
"""

from skilltree.baselines.context import baseline_run_name
from skilltree.baselines.runner import (
    BASELINES,
    BaselineConfig,
    baseline_config,
    baseline_fingerprint,
    evaluate_baseline_run,
    run_baseline,
)

__all__ = ["BASELINES", "BaselineConfig", "baseline_config", "baseline_fingerprint",
           "baseline_run_name",
           "evaluate_baseline_run", "run_baseline"]
