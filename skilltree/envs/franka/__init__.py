"""Scripted Franka Kitchen experts and the play-data generator (needs the `kitchen` extra).

Layers, bottom to top: `kinematics` (rotations, IK), `motion` (servo feed-forward, speed
profiles), `plans` (per-subtask Cartesian plans), `pregrasp` (pre-grasp search and its frozen
table), `expert` (`KitchenExpert`, which tracks a plan over time), `feedback` (`FeedbackExpert`,
whose action is a function of the observation), `play` (play-episode generation in worker
processes).
Measurements behind the design: docs/design.md, "Franka Kitchen expert".
"""

from skilltree.envs.franka.expert import KitchenExpert
from skilltree.envs.franka.feedback import FeedbackDriver, FeedbackExpert, FeedbackStyle
from skilltree.envs.franka.kinematics import (
    ARM,
    ArmKinematics,
    continuation_ik,
    matrix_to_rotvec,
    rotvec_to_matrix,
)
from skilltree.envs.franka.motion import ServoFeedForward, profile_duration, smooth_profile
from skilltree.envs.franka.plans import (
    JOINT_TASKS,
    ExpertStyle,
    JointTask,
    Plan,
    Segment,
    Variant,
    plan_joint_task,
    plan_kettle,
    plan_subtask,
)
from skilltree.envs.franka.play import (
    BLOCKED_BY,
    DEFAULT_NOISE,
    DEMONSTRATORS,
    PHASES,
    PLAY_MAX_STEPS,
    PlayResult,
    episode_seed,
    feasible_order,
    generate_kitchen_play_episodes,
    generate_kitchen_play_results,
    run_play_episode,
    sample_play_subtasks,
)
from skilltree.envs.franka.pregrasp import (
    PREGRASP_TABLE,
    chain_cost,
    choose_options,
    choose_pregrasp_table,
    pregrasp_candidates,
    pregrasp_options,
    track_plan,
    variants,
)

__all__ = [
    "ARM",
    "BLOCKED_BY",
    "DEFAULT_NOISE",
    "DEMONSTRATORS",
    "JOINT_TASKS",
    "PHASES",
    "PLAY_MAX_STEPS",
    "PREGRASP_TABLE",
    "ArmKinematics",
    "ExpertStyle",
    "FeedbackDriver",
    "FeedbackExpert",
    "FeedbackStyle",
    "JointTask",
    "KitchenExpert",
    "Plan",
    "PlayResult",
    "Segment",
    "ServoFeedForward",
    "Variant",
    "chain_cost",
    "choose_options",
    "choose_pregrasp_table",
    "continuation_ik",
    "episode_seed",
    "feasible_order",
    "generate_kitchen_play_episodes",
    "generate_kitchen_play_results",
    "matrix_to_rotvec",
    "plan_joint_task",
    "plan_kettle",
    "plan_subtask",
    "pregrasp_candidates",
    "pregrasp_options",
    "profile_duration",
    "rotvec_to_matrix",
    "run_play_episode",
    "sample_play_subtasks",
    "smooth_profile",
    "track_plan",
    "variants",
]
