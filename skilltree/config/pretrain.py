"""Stage 1 settings: the skill model's architecture and its training loop."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from skilltree.fingerprint import EXECUTION, OMIT_AT_DEFAULT, RESUME_SAFE


@dataclass
class PretrainConfig:
    """Stage-1 hyperparameters (model architecture and training loop)."""

    steps: int = 12000
    """Gradient steps (the authors ran ~480k x 128 windows). Closed-loop replay keeps improving
    after the held-out action error has flattened, since it needs precision the mean error does
    not show (docs/design.md, "Stage 1: closed-loop reproduction and the play data size")."""
    batch_size: int = 256
    """Windows per gradient step (authors' code: 128); more windows with fewer scored steps each
    (`decoder_steps`) than the authors', at the same compute per step."""
    decoder_steps: int = 5
    """Steps of each window on which the decoder is scored (random, distinct); 0 = all h.
    Fewer steps per window with more windows per batch spends the same compute on more varied
    data (consecutive steps of one window are nearly redundant)."""
    lr: float = 1e-3
    """RAdam learning rate (authors' code: RAdam 1e-3)."""
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    """'cosine' anneals the learning rate from `lr` to `lr * min_lr_fraction` over `steps`
    (the authors used 'constant'). The closed-loop decoder needs precise actions, and the final
    annealing lowers the action error markedly at a fixed budget."""
    min_lr_fraction: float = 0.05
    """Final learning rate of the cosine schedule, as a fraction of `lr`."""
    num_skills: int = 16
    """K, codebook size (paper: 16 Kitchen/Office, 8 CALVIN)."""
    latent_dim: int = 10
    """D, skill embedding size (paper: 10)."""
    horizon: int = 10
    """h, actions per window / env steps per skill (paper: 10)."""
    encoder: Literal["lstm", "mlp"] = "mlp"
    """Window encoder: 'mlp' (flat window, default) or 'lstm' (the authors' code). The MLP
    reproduces more demonstrations in closed loop at equal steps and costs less per step
    (docs/design.md, "Where we depart from the authors' code")."""
    encoder_hidden: int = 128
    """Encoder width."""
    encoder_steps: int = field(default=0, metadata=OMIT_AT_DEFAULT)
    """Steps of (state, action) the encoder reads from a skill's first step; 0 = h (the paper).
    More than h lets a code say where the next steps lead (the subtask under way), while the
    decoder still executes h steps of it; past an episode's end the last step repeats."""
    decode_context: bool = field(default=False, metadata=OMIT_AT_DEFAULT)
    """Score the decoder on every step of the encoder's context (`encoder_steps`), not only the
    skill's first h, so a code has to hold what stays the same over the context (the subtask)
    rather than what changes within h steps; execution still switches skill every h steps."""
    effect_weight: float = field(default=0.0, metadata=OMIT_AT_DEFAULT)
    """Weight of an auxiliary loss in which a head predicts, from a window's first state and its
    code, the normalised state change over the encoder's context (`encoder_steps`, default h);
    0 = off (the paper). A subtask is what it changes in the scene, so the code is pushed to
    say which change is under way."""
    effect_features: tuple[str, ...] | None = field(default=None, metadata=OMIT_AT_DEFAULT)
    """Observation features whose change the effect head predicts, as names or shell patterns
    (e.g. the objects' states, leaving out the robot's own); None = all."""
    decoder_hidden: int = 128
    """Decoder hidden width (authors: 128)."""
    decoder_layers: int = 5
    """Decoder hidden layers (authors: 5)."""
    decoder_norm: Literal["layer", "batch", "none"] = "layer"
    """Decoder normalisation; 'layer' behaves identically in training and execution."""
    prior_depth: int = 6
    """Depth of the soft-decision-tree skill prior (paper: 6)."""
    obs_clip: float | None = 10.0
    """Normalised states are clipped to +-this in every stage (None: off); see
    `SkillModelConfig.obs_clip`."""
    prior_refit_steps: int = 3000
    """Extra steps, after the joint training, that fit the tree prior alone to the FINAL
    encoder's code index of every training window (0 = off). The objective is the joint one's
    prior term (cross entropy, no gradient into the encoder), but with fixed labels and a
    higher learning rate: during joint training the labels move and a soft tree at the model's
    1e-3 learns slowly (docs/design.md, "Prior refit")."""
    prior_refit_lr: float = 3e-2
    """Adam learning rate of the prior refit; higher than the joint training's, because its
    labels are fixed."""
    beta: float = 0.25
    """Commitment-loss weight (paper: 0.25)."""
    action_norm: Literal["none", "std"] = field(default="none", metadata=OMIT_AT_DEFAULT)
    """'std': standardise actions per dimension for the encoder and the reconstruction loss
    (see `SkillModelConfig.action_norm`); 'none': raw actions, as in the paper."""
    decoder_features: tuple[str, ...] | None = field(default=None, metadata=OMIT_AT_DEFAULT)
    """Observation features the skill decoder reads, as names or shell patterns over the env's
    feature names (e.g. `robot_*`); None = the whole state. Without the object states the
    decoder cannot tell from the state alone which object the arm is heading for, so the code
    has to carry it. The encoder and the prior always read the whole state."""
    decoder_conditioning: Literal["concat", "bilinear"] = field(default="concat",
                                                                metadata=OMIT_AT_DEFAULT)
    """How the skill decoder reads the code: 'concat' (the paper: cat(state, code) into an
    MLP) or 'bilinear' (also a code-dependent linear map of the state's decoder features, so a
    code can choose which features drive the action; `skilltree.models.decoder`)."""
    decoder_slots: bool = field(default=False, metadata=OMIT_AT_DEFAULT)
    """The skill decoder also reads one object binding of the relational layout (an object's
    offset from the gripper and a target's from the object; `skilltree.models.slots`), picked
    by softmax attention from the code, so a skill can say which object and target it acts on
    (`obs_layout=relational`)."""
    dead_after: int = 100
    """A code not selected by any batch for this many consecutive steps is revived."""
    revive_noise: float = 0.05
    """Std of the noise added to a revived code, relative to the batch's encoder-output std."""
    val_fraction: float = 0.1
    """Fraction of TRAJECTORIES held out for validation (never split by window)."""
    val_windows: int = 2048
    """Fixed validation windows (drawn once from the held-out trajectories)."""
    log_every: int = field(default=50, metadata=RESUME_SAFE)
    """Steps between train-metric log rows (averages over the interval)."""
    eval_every: int = field(default=500, metadata=RESUME_SAFE)
    """Steps between validation passes."""
    checkpoint_every: int = field(default=1000, metadata=RESUME_SAFE)
    """Steps between atomic checkpoints, plus one at the end (only the newest is kept)."""
    seed: int = 0
    """Seed of the split, the samplers, the initialisation and the code revival."""
    num_threads: int = field(default=1, metadata=EXECUTION)
    """torch intra-op threads during training (restored afterwards). 1 by default: at these
    layer sizes a second thread gains little, and when the other core is busy (data loading, a
    sweep's other cell) two threads thrash (docs/design.md, "Threads")."""
