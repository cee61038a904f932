"""Pre-grasp configurations: a global IK search over gripper variants, and its frozen result.

Each subtask starts with a joint-space move to a pre-grasp configuration. At reset joint 2 sits
at its lower limit and joint 6 limits how far a horizontal gripper can be lowered, so local IK
from the reset posture cannot reach low or left targets. Pre-grasp configurations therefore come
from a global IK (random restarts) over several equivalent gripper orientations (`Variant`),
chosen jointly so that chains of subtasks need little joint motion (`choose_pregrasp_table`).
The search is slow, so its result is frozen in `PREGRASP_TABLE`; regenerate it with
`benchmarks/kitchen_pregrasp_table.py` after changing a plan.
"""

from __future__ import annotations

import mujoco
import numpy as np

from skilltree.envs.franka.kinematics import ARM, ArmKinematics, continuation_ik
from skilltree.envs.franka.motion import ANGULAR_SPEED, JOINT_SPEED, LINEAR_SPEED
from skilltree.envs.franka.plans import ExpertStyle, Plan, Variant, plan_subtask
from skilltree.envs.kitchen import SUBTASKS

Q_RESET = np.array([0.148388, -1.768486, 1.843903, -2.476858, 0.260252, 0.712533, 1.595154])
"""FrankaKitchen's reset arm posture (joint 2 at its lower limit)."""
PITCHES: tuple[float, ...] = (-0.45, -0.3, -0.15, 0.0, 0.15)
"""Tilts tried for every subtask (low or high targets keep joint 6 inside its range)."""


def variants(name: str) -> list[Variant]:
    """The gripper orientations tried for a subtask: half turns times PITCHES; the kettle only
    from above (tilted down), so that the arm coming from the cabinets behind it never sweeps
    through its handle."""
    pitches = [p for p in PITCHES if p < 0.0] if name == "kettle" else PITCHES
    return [Variant(spin, pitch) for spin in (0, 2) for pitch in pitches]


def track_plan(
    kin: ArmKinematics, q_pre: np.ndarray, plan: Plan, samples: int = 12
) -> tuple[float, np.ndarray, float]:
    """Follow a plan's Cartesian segments by local IK from q_pre, as the expert will.

    Returns the largest error (m + 0.5 m/rad) along the way, the configuration at the end, and
    the plan's duration estimate (s): per segment the longer of its nominal Cartesian duration
    and its joint path at the nominal joint speeds, plus the gripper steps.
    """
    q, worst, seconds = q_pre.copy(), 0.0, 0.0
    for seg in plan.segments:
        if seg.pose_at is None:
            seconds += seg.steps * 0.08
            continue
        if seg.joint_space:
            q_next = kin.solve(q, *seg.pose_at(1.0), posture=q, iters=60, tol=1e-6)
            err = kin.pose_error(q_next, *seg.pose_at(1.0))
            worst = max(worst, float(np.linalg.norm(err[:3]) + 0.5 * np.linalg.norm(err[3:])))
            seconds += transit_seconds(q, q_next) / 0.75 + 0.08
            q = q_next
            continue
        path = np.zeros(ARM)
        for s in np.linspace(0.0, 1.0, samples + 1)[1:]:
            pos, rot = seg.pose_at(float(s))
            q_next = kin.solve(q, pos, rot, posture=q_pre, iters=10)
            path += np.abs(q_next - q)
            q = q_next
            err = kin.pose_error(q, pos, rot)
            worst = max(worst, float(np.linalg.norm(err[:3]) + 0.5 * np.linalg.norm(err[3:])))
        nominal = max(seg.length / LINEAR_SPEED, seg.angle / ANGULAR_SPEED)
        seconds += max(nominal, float(np.max(path / JOINT_SPEED)))
    return worst, q, seconds


def transit_seconds(q_from: np.ndarray, q_to: np.ndarray) -> float:
    """Duration of a joint move at the nominal joint speeds (cruise, ramps excluded)."""
    return float(np.max(np.abs(q_to - q_from) / JOINT_SPEED))


def pregrasp_candidates(
    kin: ArmKinematics, plan: Plan, restarts: int = 80, seed: int = 0, tolerance: float = 4e-3
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Distinct IK solutions of a plan's pre-grasp pose from which the whole plan is trackable.

    Solutions come from a continuation from the reset posture and from random restarts (the
    redundant arm has many, in different elbow and wrist families). Returns (q_pre, q_end,
    seconds): where the plan leaves the arm and how long it takes (see `track_plan`).
    """
    pos, rot = plan.pregrasp
    rng = np.random.default_rng(seed)
    solutions = [continuation_ik(kin, Q_RESET, pos, rot)[0]]
    for _ in range(restarts):
        start = rng.uniform(kin.lower, kin.upper)
        solutions.append(kin.solve(start, pos, rot, iters=80, damping=0.03, tol=1e-6))
    found: list[tuple[np.ndarray, np.ndarray, float]] = []
    for q in solutions:
        err = kin.pose_error(q, pos, rot)
        if np.linalg.norm(err[:3]) > 2e-3 or np.linalg.norm(err[3:]) > 2e-2:
            continue
        if any(np.max(np.abs(q - other[0])) < 0.1 for other in found):
            continue
        worst, q_end, seconds = track_plan(kin, q, plan)
        if worst < tolerance:
            found.append((q, q_end, seconds))
    return found


Option = tuple[Variant, np.ndarray, np.ndarray, float]
"""A candidate way to do a subtask: (variant, q_pre, q_end, plan seconds)."""


def pregrasp_options(
    model: mujoco.MjModel, initial_qpos: np.ndarray, restarts: int = 60
) -> dict[str, list[Option]]:
    """Every subtask's trackable candidates over all its variants, at the reset state.

    Candidates that leave a joint at the IK's limit (within 0.02 rad) at the pre-grasp or at
    the end are dropped: the arm has lost a degree of freedom there.
    """
    scratch = mujoco.MjData(model)
    scratch.qpos[:] = initial_qpos
    mujoco.mj_forward(model, scratch)
    kin = ArmKinematics(model)

    def inside(q: np.ndarray) -> bool:
        return bool(np.all(q > kin.lower + 0.02) and np.all(q < kin.upper - 0.02))

    options: dict[str, list[Option]] = {}
    for name in SUBTASKS:
        options[name] = [
            (variant, q_pre, q_end, seconds)
            for variant in variants(name)
            for q_pre, q_end, seconds in pregrasp_candidates(
                kin, plan_subtask(scratch, name, ExpertStyle(), None, variant), restarts
            )
            if inside(q_pre) and inside(q_end)
        ]
        if not options[name]:
            raise RuntimeError(f"no reachable pre-grasp configuration for '{name}'")
    return options


def chain_cost(options: dict[str, list[Option]], choice: dict[str, int]) -> float:
    """Expected seconds of a random play chain (3 subtasks on average) for a choice of options:
    (3/7) sum_A d_A + (1/7) sum_A t(reset, pre_A) + (2/42) sum_{A != B} t(end_A, pre_B)."""
    total = 0.0
    for a in SUBTASKS:
        _, pre_a, end_a, seconds = options[a][choice[a]]
        total += 3.0 * seconds / 7.0 + transit_seconds(Q_RESET, pre_a) / 7.0
        for b in SUBTASKS:
            if b != a:
                total += 2.0 * transit_seconds(end_a, options[b][choice[b]][1]) / 42.0
    return total


def choose_options(
    options: dict[str, list[Option]], starts: int = 30, seed: int = 0
) -> dict[str, int]:
    """Minimise `chain_cost` by coordinate descent from `starts` starting choices (the greedy
    per-subtask one, then random ones); deterministic for a seed."""
    rng = np.random.default_rng(seed)
    greedy = {
        n: int(np.argmin([transit_seconds(Q_RESET, o[1]) + o[3] for o in options[n]]))
        for n in SUBTASKS
    }
    best_choice, best_cost = greedy, chain_cost(options, greedy)
    for start in range(starts):
        if start == 0:
            choice = dict(greedy)
        else:
            choice = {n: int(rng.integers(len(options[n]))) for n in SUBTASKS}
        improved = True
        while improved:
            improved = False
            for name in SUBTASKS:
                n_options = len(options[name])
                costs = [chain_cost(options, {**choice, name: i}) for i in range(n_options)]
                best = int(np.argmin(costs))
                if costs[best] < chain_cost(options, choice) - 1e-9:
                    choice[name], improved = best, True
        cost = chain_cost(options, choice)
        if cost < best_cost - 1e-9:
            best_choice, best_cost = dict(choice), cost
    return best_choice


def choose_pregrasp_table(
    model: mujoco.MjModel, initial_qpos: np.ndarray, restarts: int = 60
) -> dict[str, tuple[Variant, np.ndarray]]:
    """One gripper variant and pre-grasp configuration per subtask, chosen jointly so that
    random chains of subtasks are quick (`chain_cost`). Deterministic; `PREGRASP_TABLE` holds
    its result."""
    options = pregrasp_options(model, initial_qpos, restarts)
    choice = choose_options(options)
    return {n: (options[n][choice[n]][0], options[n][choice[n]][1]) for n in SUBTASKS}


# Output of `choose_pregrasp_table(model, initial_qpos, restarts=60)`, frozen so that every
# process starts at once; regenerate it with `benchmarks/kitchen_pregrasp_table.py` after
# changing a plan. A test checks that each entry still solves its subtask's pre-grasp pose and
# keeps the plan trackable.
PREGRASP_TABLE: dict[str, tuple[Variant, np.ndarray]] = {
    "microwave": (
        Variant(spin=0, pitch=-0.45),
        np.array([-1.08519, -1.55327, 2.0374, -1.81355, 0.1881, 1.64175, 1.45003]),
    ),
    "kettle": (
        Variant(spin=0, pitch=-0.45),
        np.array([0.65211, -0.6115, 0.73034, -3.00666, -1.23537, 0.83739, 0.79474]),
    ),
    "bottom burner": (
        Variant(spin=2, pitch=0.15),
        np.array([0.14684, -0.12061, 0.40524, -2.5462, -2.51517, 0.47123, -0.352]),
    ),
    "top burner": (
        Variant(spin=0, pitch=0.0),
        np.array([-0.95305, -0.98124, 1.149, -2.33481, -0.15586, 1.83503, 1.01223]),
    ),
    "light switch": (
        Variant(spin=0, pitch=-0.15),
        np.array([-0.85634, -0.99643, 1.25362, -2.40677, -0.1108, 1.73329, 1.0436]),
    ),
    "slide cabinet": (
        Variant(spin=0, pitch=-0.45),
        np.array([-0.69547, -0.53376, 0.59427, -1.60294, 0.36525, 0.71602, -0.05049]),
    ),
    "hinge cabinet": (
        Variant(spin=0, pitch=0.0),
        np.array([-1.24663, -1.00924, 1.21731, -1.23226, 0.28768, 0.9353, 0.70353]),
    ),
}
"""Per subtask: the gripper variant and the nominal pre-grasp arm configuration."""

