"""Subtask plans: Cartesian segments computed from the simulator state.

Each subtask starts with a joint-space move to a pre-grasp pose, then follows Cartesian segments
(`Plan`). Handle poses and hinge axes are read from the simulator, i.e. the expert is
privileged. Primitives: microwave = grasp the vertical handle, pull it along the door's arc;
kettle = grasp the top handle from the front with the fingers closing across the bar, lift,
carry +y towards the back burner, lower, release; burner knobs = push the side of the knob bar's
outer end with the closed fingers along the knob's rotation (the knob's damping is more than a
grasp on the thin bar transmits); light switch = closed fingers at the +x side of the lever,
push it along its arc; slide cabinet = grasp the handle, pull +x; hinge cabinet = grasp the
handle deep in the fingers, follow the door's arc with a fixed gripper orientation, then move
below the open door.

A per-trajectory `ExpertStyle` varies clearances, grasp points and amounts, and a `Variant`
picks one of the equivalent gripper orientations, so that the search in `pregrasp.py` can
choose the one that keeps the arm's configurations close.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from skilltree.envs.franka.kinematics import matrix_to_rotvec, rotvec_to_matrix

PoseFn = Callable[[float], tuple[np.ndarray, np.ndarray]]


def frame(approach: np.ndarray, fingers: np.ndarray) -> np.ndarray:
    """Gripper rotation with site z along `approach` and the fingers closing along site y."""
    z = approach / np.linalg.norm(approach)
    y = fingers - z * float(fingers @ z)
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


@dataclass(frozen=True)
class Segment:
    """One piece of a plan: a Cartesian path (pose_at(s), s in [0, 1]) or a gripper action."""

    phase: str
    pose_at: PoseFn | None = None
    length: float = 0.0
    """Path length (m), for its duration."""
    angle: float = 0.0
    """Rotation along the path (rad), for its duration."""
    grip: float | None = None
    """Gripper command (+1 open, -1 closed) set at this segment, held for `steps` steps."""
    steps: int = 0
    joint_space: bool = False
    """Reach the path's end pose by a joint-space move instead of following the path (for
    moves in free space, where the straight line costs more joint motion)."""
    monitor: tuple[str, float, float, float] | None = None
    """(joint, start, target, end): the path moves that joint from start to end; follow it in
    closed loop on the joint's measured value and stop at target (see JointTask.lead)."""
    backoff: float = 0.0
    """> 0: at run time, back off this far along the gripper's current approach instead (the
    planned path starts where a closed-loop push may not have got to)."""


@dataclass(frozen=True)
class Plan:
    """A subtask: reach `pregrasp` in joint space with the gripper at `grip`, then `segments`."""

    pregrasp: tuple[np.ndarray, np.ndarray]
    grip: float
    segments: tuple[Segment, ...]
    joint: tuple[str, float, float] | None = None
    """Joint tasks: (joint, target, end): the operate segment moves the joint from its value at
    planning time to `end`; the subtask is achieved once it passes `target`."""


def line(phase: str, p0: np.ndarray, r0: np.ndarray, p1: np.ndarray, r1: np.ndarray) -> Segment:
    """Straight line from (p0, r0) to (p1, r1), the rotation interpolated about one axis."""
    w = matrix_to_rotvec(r1 @ r0.T)

    def pose_at(s: float) -> tuple[np.ndarray, np.ndarray]:
        return p0 + (p1 - p0) * s, rotvec_to_matrix(w * s) @ r0

    return Segment(phase, pose_at, float(np.linalg.norm(p1 - p0)), float(np.linalg.norm(w)))


def grip(phase: str, command: float, steps: int) -> Segment:
    """Set the gripper to `command` (+1 open, -1 closed) and hold the arm for `steps` steps."""
    return Segment(phase, grip=command, steps=steps)


RETREAT = 0.08
"""How far the gripper backs off along its approach after a subtask (m)."""


@dataclass(frozen=True)
class ExpertStyle:
    """How one trajectory's expert behaves; sampled per trajectory so demonstrations vary."""

    speed: float = 1.0
    """Scales the planned Cartesian speeds, and the joint speeds when below 1 (the joint
    limits are where the servo saturates)."""
    action_noise: float = 0.0
    """Standard deviation of Gaussian noise added to the arm actions."""
    clearance: float = 0.045
    """Gap (m) between the open fingertips and the handle's near side at the pre-grasp pose."""
    amount: float = 0.5
    """Where in each subtask's joint-change range the expert aims (0 = least, 1 = most)."""
    max_pause: int = 0
    """Idle steps before each subtask are drawn from 0..max_pause."""
    offset_std: float = 0.0
    """Std of a random grasp-point offset (m), on top of the shift along the handle."""

    @classmethod
    def sample(cls, rng: np.random.Generator, noise: float) -> ExpertStyle:
        """A style from the play-data distribution; `noise` is the mean action-noise std."""
        return cls(
            speed=float(rng.uniform(0.8, 1.15)),
            action_noise=float(noise * rng.uniform(0.5, 1.5)),
            clearance=float(rng.uniform(0.03, 0.06)),
            amount=float(rng.uniform(0.0, 1.0)),
            max_pause=int(rng.integers(0, 6)),
            offset_std=0.002,
        )


FINGER_REACH = 0.05
"""How far the fingertips reach beyond the `end_effector` site along the approach (m)."""


def pregrasp_offset(depth: float, standoff: float, style: ExpertStyle) -> float:
    """Site distance from grasp to pre-grasp pose that leaves `style.clearance` between the
    fingertips and the handle (the joint-space transit into that pose is not a straight line)."""
    return FINGER_REACH - depth + standoff + style.clearance


def _amount(bounds: tuple[float, float], style: ExpertStyle, rng: np.random.Generator | None):
    """The value at `style.amount` of `bounds`, jittered by up to 0.15 of the range given rng."""
    a = style.amount + (rng.uniform(-0.15, 0.15) if rng is not None else 0.0)
    a = min(max(a, 0.0), 1.0)
    return bounds[0] + (bounds[1] - bounds[0]) * a


def _offset(
    axis_world: np.ndarray, slack: float, style: ExpertStyle, rng: np.random.Generator | None
) -> np.ndarray:
    """Random grasp-point offset: up to `slack` along the handle axis plus isotropic noise."""
    if rng is None:
        return np.zeros(3)
    return axis_world * rng.uniform(-slack, slack) + rng.normal(0.0, style.offset_std, 3)


@dataclass(frozen=True)
class Variant:
    """A gripper orientation that does a subtask equally well: a handle is symmetric about its
    own axis, and the parallel gripper about its approach, so the arm has several ways to hold
    it; `choose_pregrasp_table` picks the one that keeps the arm's configurations close."""

    spin: int = 0
    """Turn about the approach by spin * pi/2 (see `spin_matrix`; 0 or 2 are used)."""
    pitch: float = 0.0
    """Tilt (rad) about the horizontal axis that keeps the grasp valid: the finger axis for
    vertical handles and pushes (negative tilts the approach down), the kettle handle's axis."""


def spin_matrix(spin: int) -> np.ndarray:
    """Gripper rotation by spin * pi/2 about its approach (site z) axis.

    A grasp looks the same to the parallel gripper after a half turn (spin 2). Pushes also keep
    the push along the closing axis: pushed across it, an object wedges between the closed
    fingers, whose servo has no force left at zero opening, and pries them apart.
    """
    c, s = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][spin % 4]
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class JointTask:
    """A subtask done by grasping (or pushing) a handle and moving it along its joint."""

    site: str
    """Handle site that the fingers close on (or push)."""
    body: str
    """Body whose frame gives the approach and finger directions."""
    joint: str
    """The joint that the subtask moves."""
    target: tuple[float, float]
    """Range of the joint value the expert drives the handle to (rad or m), sampled per
    trajectory (every joint starts at 0; a retry continues from wherever it is)."""
    follow: float
    """Fraction of a hinge rotation that the gripper orientation follows (1 = rigid grasp)."""
    approach_local: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """Approach direction (into the handle) in the body frame."""
    fingers_local: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """Finger closing direction in the body frame."""
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Offset of the grasp (or contact) point from the site, in the body frame."""
    handle_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """The handle's long axis in the body frame: grasps shift along it by up to `slack`."""
    slack: float = 0.0
    """Largest grasp shift along the handle axis (m), sampled per trajectory."""
    grasp: bool = True
    """False: push with closed fingers instead of grasping."""
    depth: float = 0.025
    """How far the handle sits in front of the site along the approach (mid-pad)."""
    standoff: float = 0.022
    """How far the handle extends towards the gripper from the grasp point (its radius)."""
    exit: tuple[float, float, float] | None = None
    """World point the gripper moves to after backing off, to clear what the subtask opened."""
    speed: float = 1.0
    """Speed factor of the operating motion (slower against a damped joint)."""
    lead: float = 0.0
    """Pushes only: the push is planned `lead` (rad) past the target and stops as soon as the
    joint's measured value reaches the target, because the pushed joint lags the compliant arm
    by an amount that depends on the arm's configuration."""


# Completion needs (`subtask_conditions`): microwave < -0.45, knobs in (-1.18, -0.58) bottom
# and (-1.22, -0.62) top, light switch < -0.39, slide cabinet > 0.07 m, right hinge door > 1.15.
JOINT_TASKS: dict[str, JointTask] = {
    "microwave": JointTask(
        site="microhandle_site", body="microdoorroot", joint="microwave",
        target=(-0.85, -0.65), follow=0.0, slack=0.04,
    ),
    # Knobs are pushed, not grasped: the knob's damping resists a twist with more torque than
    # the fingers' grip on the 28 mm bar can transmit. The closed fingers push the side of the
    # bar's end that faces away from the other knob (the bars' ends are only 18 mm apart).
    "bottom burner": JointTask(
        site="knob2_site", body="knob 2", joint="knob_Joint_2", target=(-0.9, -0.72), follow=1.0,
        approach_local=(0.0, 0.0, -1.0), shift=(0.035, -0.042, 0.0), handle_axis=(0.0, 1.0, 0.0),
        slack=0.006, grasp=False, depth=0.042, speed=0.5, lead=0.65,
    ),
    "top burner": JointTask(
        site="knob4_site", body="knob 4", joint="knob_Joint_4", target=(-0.95, -0.78), follow=1.0,
        approach_local=(0.0, 0.0, -1.0), shift=(-0.035, 0.042, 0.0), handle_axis=(0.0, 1.0, 0.0),
        slack=0.006, grasp=False, depth=0.042, speed=0.5, lead=0.65,
    ),
    "light switch": JointTask(
        site="light_site", body="lightswitchroot", joint="light_switch", target=(-0.6, -0.5),
        follow=0.0, shift=(0.04, 0.0, 0.0), slack=0.004, grasp=False, depth=0.04, lead=0.5,
    ),
    "slide cabinet": JointTask(
        site="slide_site", body="slidelink", joint="slide_cabinet", target=(0.16, 0.28),
        follow=0.0, slack=0.05,
    ),
    "hinge cabinet": JointTask(
        site="hinge_site2", body="hingerightdoor", joint="right_hinge_cabinet",
        target=(1.25, 1.38), follow=0.0, slack=0.05, depth=0.006, exit=(-0.19, 0.28, 2.35),
    ),
}

def plan_joint_task(
    data: mujoco.MjData,
    name: str,
    style: ExpertStyle,
    rng: np.random.Generator | None,
    variant: Variant = Variant(),
) -> Plan:
    """Approach the handle, grasp (or touch) it, move it along its joint, release, back off.

    rng None gives the nominal plan (no offsets, mid-range amount), which the pre-grasp search
    (`pregrasp.py`) plans for.
    """
    task = JOINT_TASKS[name]
    body_rot = data.body(task.body).xmat.reshape(3, 3)
    fingers = body_rot @ np.asarray(task.fingers_local)
    tilt = rotvec_to_matrix(fingers * variant.pitch)
    approach = tilt @ body_rot @ np.asarray(task.approach_local)
    rot = frame(approach, fingers) @ spin_matrix(variant.spin)
    approach = rot[:, 2]
    handle_axis = body_rot @ np.asarray(task.handle_axis)
    point = data.site(task.site).xpos + body_rot @ np.asarray(task.shift)
    point = point + _offset(handle_axis, task.slack, style, rng)
    grasp = point - task.depth * approach
    pre = grasp - pregrasp_offset(task.depth, task.standoff, style) * approach
    joint = data.joint(task.joint)
    start, target = float(joint.qpos[0]), _amount(task.target, style, rng)
    sign = 1.0 if target >= start else -1.0
    delta = target + sign * task.lead - start  # a closed-loop push is commanded past the target
    anchor, axis = joint.xanchor.copy(), joint.xaxis.copy()
    if data.model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_SLIDE:

        def operate(s: float) -> tuple[np.ndarray, np.ndarray]:
            return grasp + axis * delta * s, rot

        length, angle = abs(delta), 0.0
    else:

        def operate(s: float) -> tuple[np.ndarray, np.ndarray]:
            # The handle point moves with the door; the gripper turns by a fraction of it.
            handle = anchor + rotvec_to_matrix(axis * delta * s) @ (point - anchor)
            gripper = rotvec_to_matrix(axis * delta * s * task.follow) @ rot
            return handle - task.depth * gripper[:, 2], gripper

        radius = float(np.linalg.norm(np.cross(point - anchor, axis)))
        length, angle = abs(delta) * radius, abs(delta) * task.follow
    monitor = (task.joint, start, target, start + delta) if task.lead > 0 else None
    move = Segment("operate", operate, length / task.speed, angle / task.speed, monitor=monitor)
    p_end, r_end = operate(1.0)
    segments = [line("approach", pre, rot, grasp, rot)]
    if task.grasp:
        segments.append(grip("close", -1.0, 3))
    segments.append(move)
    if task.grasp:
        segments.append(grip("release", 1.0, 2))
    else:  # let the compliant arm finish the push
        segments.append(grip("settle", -1.0, 3))
    back = p_end - RETREAT * r_end[:, 2]
    segments.append(replace(line("retreat", p_end, r_end, back, r_end), backoff=RETREAT))
    if task.exit is not None:  # e.g. below the open hinge door, which hangs in the way
        exit_line = line("exit", back, r_end, np.asarray(task.exit), r_end)
        segments.append(replace(exit_line, joint_space=True))
    grip_at_start = 1.0 if task.grasp else -1.0
    return Plan((pre, rot), grip_at_start, tuple(segments), (task.joint, target, start + delta))


KETTLE_LIFT = 0.05
"""How high the kettle is lifted off the stove (m)."""
KETTLE_STAGE = (0.0, -0.03, 0.1)
"""Offset (m) of the point the kettle's approach starts from, above its pre-grasp pose."""
KETTLE_DEPTH = 0.025
KETTLE_RADIUS = 0.032
"""The kettle's top handle: grasp depth (mid-pad) and bar radius (m)."""


def plan_kettle(
    data: mujoco.MjData,
    style: ExpertStyle,
    rng: np.random.Generator | None,
    variant: Variant = Variant(),
) -> Plan:
    """Grasp the kettle's top handle from the front (fingers closing across the bar, so the
    lower finger carries the weight), lift, carry +y onto the back-left burner, lower, release.

    The arm reaches the pre-grasp pose by dropping from KETTLE_STAGE above it: most transits
    come from the cabinets and knobs above and behind the kettle, and a joint-space move
    straight into the pre-grasp pose sweeps the fingers through the handle.
    """
    body_rot = data.body("kettleroot").xmat.reshape(3, 3)
    rot = frame(np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    rot = rotvec_to_matrix(body_rot[:, 0] * variant.pitch) @ rot @ spin_matrix(variant.spin)
    approach = rot[:, 2]
    point = data.site("kettle_site").xpos + _offset(body_rot[:, 0], 0.02, style, rng)
    grasp = point - KETTLE_DEPTH * approach
    pre = grasp - pregrasp_offset(KETTLE_DEPTH, KETTLE_RADIUS, style) * approach
    lift = grasp + np.array([0.0, 0.0, KETTLE_LIFT])
    carry = np.array([lift[0] + 0.02, 0.33 + _amount((0.27, 0.39), style, rng), lift[2]])
    place = carry - np.array([0.0, 0.0, KETTLE_LIFT - 0.005])
    stage = pre + np.asarray(KETTLE_STAGE)
    segments = (
        line("approach", stage, rot, pre, rot),
        line("approach", pre, rot, grasp, rot),
        grip("close", -1.0, 3),
        line("lift", grasp, rot, lift, rot),
        line("carry", lift, rot, carry, rot),
        line("lower", carry, rot, place, rot),
        grip("release", 1.0, 2),
        replace(line("retreat", place, rot, place - RETREAT * approach, rot), backoff=RETREAT),
    )
    return Plan((stage, rot), 1.0, segments)


def plan_subtask(
    data: mujoco.MjData,
    name: str,
    style: ExpertStyle,
    rng: np.random.Generator | None,
    variant: Variant = Variant(),
) -> Plan:
    """The plan of one subtask, holding its handle in the given gripper orientation variant."""
    if name == "kettle":
        return plan_kettle(data, style, rng, variant)
    return plan_joint_task(data, name, style, rng, variant)

