"""Stage 1: learn K discrete skills, the decoder and the skill prior from task-agnostic play data.

`pretrain` trains and checkpoints (`loop`), with the codebook kept in use (`codebook`), the prior
refit to the final encoder (`prior`) and validation on fixed windows (`evaluation`);
`closed_loop_check` then measures what matters downstream: whether the learned skills,
executed by the decoder in the environment, redo what the demonstrations did (`closed_loop`;
`closed_loop_replay` scores any policy by the same protocol).
"""

from skilltree.config.pretrain import PretrainConfig
from skilltree.pretrain.closed_loop import closed_loop_check, closed_loop_replay, seeded_starts
from skilltree.pretrain.evaluation import evaluate_windows
from skilltree.pretrain.loop import (
    FINAL_MODEL_NAME,
    STAGE,
    data_fingerprint,
    learning_rate,
    pretrain,
)
from skilltree.pretrain.prior import refit_prior, window_labels

__all__ = [
    "FINAL_MODEL_NAME",
    "STAGE",
    "PretrainConfig",
    "closed_loop_check",
    "closed_loop_replay",
    "data_fingerprint",
    "evaluate_windows",
    "learning_rate",
    "pretrain",
    "refit_prior",
    "seeded_starts",
    "window_labels",
]
