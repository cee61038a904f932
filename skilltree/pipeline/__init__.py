"""SkillTree's pipeline: the stages as functions of one `Config`, and `run_all` chaining them.

Data flow of a run: play dataset -> skill model (`pretrain`) -> tree policy (`train`) ->
distilled CARTs (`distill`) -> results.json (`evaluate`) -> figures (`explain`).
"""

from skilltree.pipeline.artifacts import variants
from skilltree.pipeline.rollouts import rollout_high_level
from skilltree.pipeline.run import STAGES, run_all, run_stage
from skilltree.pipeline.stages import (
    evaluate_run,
    run_collect,
    run_distill,
    run_evaluate,
    run_explain,
    run_pretrain,
    run_train,
)

__all__ = ["STAGES", "evaluate_run", "rollout_high_level",
           "run_all", "run_collect", "run_distill", "run_evaluate", "run_explain",
           "run_pretrain", "run_stage", "run_train", "variants"]
