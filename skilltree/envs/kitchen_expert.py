"""Scripted Franka Kitchen experts and the play-data generator.

How the expert moves the arm, top to bottom:

1. A joint-space reference (q_des, v_des) is the only thing the primitives produce. The action
   puts the position-servo target at q_des plus a feed-forward for the joint damping and gravity
   (`ServoFeedForward`): the Franka's joints have damping 100 (shoulder/elbow) or 10 (wrist)
   against servo gains 870 / 120 and force limits 87 / 12 N m, so a plain target lags by ~0.1 s,
   and a joint saturates at (force limit - gravity load) / damping, about 0.5-0.8 rad/s for the
   shoulder and elbow and 1.1 rad/s for the wrist. Planned speeds stay below that, per joint
   and per configuration (`ServoFeedForward.speed_limits`).
2. Cartesian motions (straight lines, arcs about a hinge, twists about a knob axis) become joint
   references by damped least-squares IK on the `end_effector` site (`mj_jacSite` on a scratch
   MjData, 6-D error, null-space pull towards the pre-grasp posture), time-scaled so that no
   joint exceeds its speed limit.
3. Each subtask starts with a joint-space move to a pre-grasp configuration. At reset joint 2
   sits at its lower limit and joint 6 limits how far a horizontal gripper can be lowered, so
   local IK from the reset posture cannot reach low or left targets; pre-grasp configurations
   come from a global IK (random restarts) over several equivalent gripper orientations
   (`Variant`), chosen jointly so that chains of subtasks need little joint motion
   (`choose_pregrasp_table`, frozen in `PREGRASP_TABLE`).
4. Primitives (`plan_joint_task`, `plan_kettle`; handle poses and hinge axes are read from the
   simulator, i.e. the expert is privileged): microwave = grasp the vertical handle, pull it
   along the door's arc; kettle = grasp the top handle from the front with the fingers closing
   across the bar, lift, carry +y towards the back burner, lower, release; burner knobs = push the
   side of the knob bar's outer end with the closed fingers along the knob's rotation (the knob's
   damping is more than a grasp on the thin bar transmits); light switch = closed fingers at the
   +x side of the lever, push it along its arc; slide cabinet = grasp the handle, pull +x; hinge
   cabinet = grasp the handle deep in the fingers, follow the door's arc with a fixed gripper
   orientation, then move below the open door. A subtask whose condition does not hold
   afterwards is tried once more from the current state.

A `KitchenExpert` chains subtasks with a per-trajectory `ExpertStyle` (speed, approach
clearance, grasp offsets, amounts, action noise, pauses); `generate_kitchen_play_episodes`
records 2-4 random subtasks per trajectory on the play env (`Kitchen-v0`, no task), in worker
processes, one deterministic seed per episode.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from skilltree.data.episode import Episode
from skilltree.envs.kitchen import MKBL, MLSH, SUBTASKS, FrankaKitchenEnv, subtask_conditions

ARM = 7
"""Arm joints; the two finger joints are commanded by a binary open/close action."""


# --------------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------------
def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation by |w| about w / |w|."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Inverse of `rotvec_to_matrix` (angle in [0, pi])."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(r).reshape(-1))
    w = np.empty(3)
    mujoco.mju_quat2Vel(w, quat, 1.0)
    return w


# --------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------
class ArmKinematics:
    """Forward kinematics, Jacobians and IK of the `end_effector` site on a scratch MjData.

    The scratch copy keeps IK from touching the simulation's state.
    """

    def __init__(self, model: mujoco.MjModel, site: str = "end_effector", margin: float = 0.03):
        self.model = model
        self.scratch = mujoco.MjData(model)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        self.lower = model.jnt_range[:ARM, 0] + margin
        self.upper = model.jnt_range[:ARM, 1] - margin
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site position (3,) and rotation matrix (3, 3) at arm configuration q (7,)."""
        self.scratch.qpos[:ARM] = q
        mujoco.mj_kinematics(self.model, self.scratch)
        return (
            self.scratch.site_xpos[self.site].copy(),
            self.scratch.site_xmat[self.site].reshape(3, 3).copy(),
        )

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 7) world-frame [linear; angular] Jacobian of the site at q."""
        self.scratch.qpos[:ARM] = q
        mujoco.mj_kinematics(self.model, self.scratch)
        mujoco.mj_comPos(self.model, self.scratch)
        mujoco.mj_jacSite(self.model, self.scratch, self._jacp, self._jacr, self.site)
        return np.vstack([self._jacp[:, :ARM], self._jacr[:, :ARM]])

    def pose_error(self, q: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """6-D error [pos - p(q); rotvec(rot R(q)^T)] in the world frame."""
        p, r = self.fk(q)
        return np.concatenate([pos - p, matrix_to_rotvec(rot @ r.T)])

    def solve(
        self,
        q0: np.ndarray,
        pos: np.ndarray,
        rot: np.ndarray,
        posture: np.ndarray | None = None,
        iters: int = 8,
        damping: float = 0.05,
        null_gain: float = 0.05,
        rot_weight: float = 0.5,
        tol: float = 1e-4,
        max_step: float = 0.2,
    ) -> np.ndarray:
        """Local damped least-squares IK from q0 (a few iterations, clipped to joint limits).

        The orientation error is weighted by `rot_weight` (metres per radian) against position;
        `posture` pulls the redundant degree of freedom without disturbing the task.
        """
        q = np.array(q0, dtype=np.float64)
        w = np.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])
        for _ in range(iters):
            err = self.pose_error(q, pos, rot) * w
            if np.linalg.norm(err) < tol:
                break
            jac = self.jacobian(q) * w[:, None]
            jjt = jac @ jac.T + damping**2 * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, err)
            if posture is not None:
                pinv = jac.T @ np.linalg.inv(jjt)
                dq += (np.eye(ARM) - pinv @ jac) @ (null_gain * (posture - q))
            step = float(np.abs(dq).max())
            if step > max_step:  # small steps keep the solution in the seed's basin
                dq *= max_step / step
            q = np.clip(q + dq, self.lower, self.upper)
        return q


def continuation_ik(
    kin: ArmKinematics,
    q_start: np.ndarray,
    pos: np.ndarray,
    rot: np.ndarray,
    substeps: int = 40,
) -> tuple[np.ndarray, float]:
    """IK by following the straight line (and rotation) from the pose at q_start to the target.

    Tracking the path keeps the solution in q_start's family (random restarts tend to flip the
    wrist, which costs seconds of joint motion later). Returns (q, final error norm).
    """
    p0, r0 = kin.fk(q_start)
    w = matrix_to_rotvec(rot @ r0.T)
    q = np.array(q_start, dtype=np.float64)
    for i in range(1, substeps + 1):
        s = i / substeps
        q = kin.solve(q, p0 + (pos - p0) * s, rotvec_to_matrix(w * s) @ r0, posture=q_start)
    q = kin.solve(q, pos, rot, posture=q_start, iters=60, tol=1e-7, max_step=0.05)
    return q, float(np.linalg.norm(kin.pose_error(q, pos, rot)))


# --------------------------------------------------------------------------------------------
# Joint references and the servo feed-forward
# --------------------------------------------------------------------------------------------
JOINT_SPEED = np.array([0.8, 0.62, 0.65, 0.75, 1.0, 1.0, 1.0])
"""Typical joint speed limits (rad/s), for planning costs; the expert's actual limits come
from `ServoFeedForward.speed_limits` (they depend on the gravity load)."""


def smooth_profile(u: float, ramp: float = 0.2) -> float:
    """Path fraction s(u) for time fraction u in [0, 1]: cosine ramps, constant cruise speed.

    The cruise speed is 1 / (1 - ramp) times the average, against 1.875 for a minimum-jerk
    profile: the arm's speed limit is reached later for the same duration.
    """
    u = min(max(u, 0.0), 1.0)
    r = ramp
    vmax = 1.0 / (1.0 - r)
    if u < r:  # integral of vmax * (1 - cos(pi t / r)) / 2
        return vmax * (u / 2.0 - r / (2.0 * np.pi) * np.sin(np.pi * u / r))
    if u > 1.0 - r:
        return 1.0 - smooth_profile(1.0 - u, ramp)
    return vmax * (u - r / 2.0)


def profile_duration(distance_over_speed: float, dt: float, ramp: float = 0.2) -> int:
    """Steps of a `smooth_profile` move whose cruise speed equals distance / duration_at_speed."""
    seconds = distance_over_speed / (1.0 - ramp)
    return max(2, int(np.ceil(seconds / dt)))


class ServoFeedForward:
    """Turn a joint reference into FrankaKitchen actions.

    The env's position servo target is `servo_base + 2 * a * dt`, so the action that puts the
    target at q_des is (q_des - servo_base) / (2 dt). Adding (damping * v_des + bias) / kp makes
    the damped, gravity-loaded joint track q_des at speed v_des instead of lagging behind it.
    """

    def __init__(self, model: mujoco.MjModel, dt: float, force_margin: float = 0.92):
        self.model = model
        self.kp = model.actuator_gainprm[:ARM, 0].copy()
        self.damping = model.dof_damping[:ARM].copy()
        self.force = model.actuator_forcerange[:ARM, 1] * force_margin
        self.dt = dt
        self._scratch = mujoco.MjData(model)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """(7,) gravity torques at arm configuration q (robot at rest)."""
        self._scratch.qpos[:ARM] = q
        self._scratch.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, self._scratch)
        mujoco.mj_comPos(self.model, self._scratch)
        bias = np.zeros(self.model.nv)
        mujoco.mj_rne(self.model, self._scratch, 0, bias)
        return bias[:ARM]

    def speed_limits(self, *loads: np.ndarray) -> np.ndarray:
        """(7,) joint speeds (rad/s) the servo sustains under the worst of the given loads: the
        force left after the load, over the damping (about 0.85 rad/s unloaded, 1.1 wrist)."""
        load = np.max(np.abs(np.asarray(loads)), axis=0)
        return np.clip((self.force - load) / self.damping, 0.3, 1.1)

    def action(
        self,
        data: mujoco.MjData,
        servo_base: np.ndarray,
        q_des: np.ndarray,
        v_des: np.ndarray,
        grip: float,
    ) -> np.ndarray:
        ff = (self.damping * v_des + data.qfrc_bias[:ARM]) / self.kp
        arm = (q_des + ff - servo_base[:ARM]) / (2.0 * self.dt)
        return np.clip(np.concatenate([arm, [grip, grip]]), -1.0, 1.0)


# --------------------------------------------------------------------------------------------
# Subtask plans: Cartesian segments computed from the simulator state
# --------------------------------------------------------------------------------------------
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


def line(phase: str, p0: np.ndarray, r0: np.ndarray, p1: np.ndarray, r1: np.ndarray) -> Segment:
    """Straight line from (p0, r0) to (p1, r1), the rotation interpolated about one axis."""
    w = matrix_to_rotvec(r1 @ r0.T)

    def pose_at(s: float) -> tuple[np.ndarray, np.ndarray]:
        return p0 + (p1 - p0) * s, rotvec_to_matrix(w * s) @ r0

    return Segment(phase, pose_at, float(np.linalg.norm(p1 - p0)), float(np.linalg.norm(w)))


def grip(phase: str, command: float, steps: int) -> Segment:
    return Segment(phase, grip=command, steps=steps)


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
    joint's measured value reaches the target. The pushed joint lags the compliant arm by
    0.2-0.6 rad depending on the arm's configuration, so an open-loop push would end anywhere
    in that range."""


# Completion needs: microwave < -0.45, knobs in (-1.18, -0.58) bottom and (-1.22, -0.62) top,
# light switch < -0.39, slide cabinet > 0.07 m, right hinge door > 1.15.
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

Q_RESET = np.array([0.148388, -1.768486, 1.843903, -2.476858, 0.260252, 0.712533, 1.595154])
"""FrankaKitchen's reset arm posture (joint 2 at its lower limit)."""
LINEAR_SPEED = 0.35
"""Nominal Cartesian speed of the gripper (m/s), before the joint-speed time scaling."""
ANGULAR_SPEED = 1.5
"""Nominal gripper rotation speed (rad/s)."""
RETREAT = 0.08
"""How far the gripper backs off along its approach after a subtask (m)."""
MAX_STALL = 4
"""Steps a closed-loop push may sit at the end of its path without reaching its target."""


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
    a = style.amount + (rng.uniform(-0.15, 0.15) if rng is not None else 0.0)
    a = min(max(a, 0.0), 1.0)
    return bounds[0] + (bounds[1] - bounds[0]) * a


def _offset(axis_world: np.ndarray, slack: float, style: ExpertStyle, rng):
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


PITCHES: tuple[float, ...] = (-0.45, -0.3, -0.15, 0.0, 0.15)
"""Tilts tried for every subtask (low or high targets keep joint 6 inside its range)."""


def spin_matrix(spin: int) -> np.ndarray:
    """Gripper rotation by spin * pi/2 about its approach (site z) axis.

    A grasp looks the same to the parallel gripper after a half turn (spin 2). Pushes also keep
    the push along the closing axis: pushed across it, an object wedges between the closed
    fingers, whose servo has no force left at zero opening, and pries them apart.
    """
    c, s = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][spin % 4]
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def variants(name: str) -> list[Variant]:
    """The gripper orientations tried for a subtask: half turns times PITCHES; the kettle only
    from above (tilted down), so that the arm coming from the cabinets behind it never sweeps
    through its handle."""
    pitches = [p for p in PITCHES if p < 0.0] if name == "kettle" else PITCHES
    return [Variant(spin, pitch) for spin in (0, 2) for pitch in pitches]


def plan_joint_task(
    data: mujoco.MjData,
    name: str,
    style: ExpertStyle,
    rng: np.random.Generator | None,
    variant: Variant = Variant(),
) -> Plan:
    """Approach the handle, grasp (or touch) it, move it along its joint, release, back off.

    rng None gives the nominal plan (no offsets, mid-range amount), used to pick the
    pre-grasp configuration once per process.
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
    return Plan((pre, rot), 1.0 if task.grasp else -1.0, tuple(segments))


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


# Output of `choose_pregrasp_table(model, initial_qpos, restarts=60)` (5-15 minutes on one core),
# frozen so that every process starts at once; regenerate it with
# `python -m skilltree.envs.kitchen_expert` after changing a plan. A test checks that each entry
# still solves its subtask's pre-grasp pose and keeps the plan trackable.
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


class KitchenExpert:
    """Scripted expert that performs a list of Kitchen subtasks in order on a FrankaKitchenEnv.

    Call `act()` once per env step (it reads the simulator, so call it after each `env.step`).
    `label` is the index (into SUBTASKS) of the subtask pursued by the last action, -1 when idle;
    `phase` names the primitive; `done` is True once the whole list has been attempted. A
    subtask whose condition does not hold after its primitive is tried again from the current
    state up to `retries` times (a slipped grasp or push), as a person would.
    """

    def __init__(
        self,
        env: FrankaKitchenEnv,
        subtasks: Sequence[str],
        rng: np.random.Generator,
        style: ExpertStyle | None = None,
        retries: int = 1,
    ):
        for name in subtasks:
            if name not in SUBTASKS:
                raise ValueError(f"unknown Kitchen subtask '{name}'; valid: {', '.join(SUBTASKS)}")
        self.env = env
        self.model = env.model
        self.data = env.data
        self.subtasks = tuple(subtasks)
        self.rng = rng
        self.style = style or ExpertStyle()
        self.retries = int(retries)
        self._joint_scale = min(1.0, self.style.speed)  # the joint limits are physical
        self.kin = ArmKinematics(self.model)
        self.servo = ServoFeedForward(self.model, env.dt)
        self.dt = env.dt
        self.q_ref = self.data.qpos[:ARM].copy()
        self.grip = 1.0
        self.label = -1
        self.phase = "idle"
        self.done = False
        self._last = False
        self._script = self._run()

    def act(self) -> np.ndarray:
        """The next action (float32, 9): servo feed-forward on the reference, plus noise."""
        q_prev = self.q_ref
        try:
            self.q_ref, self.grip, self.label, self.phase = next(self._script)
        except StopIteration:
            self.done, self.label, self.phase = True, -1, "idle"
        v_des = (self.q_ref - q_prev) / self.dt
        action = self.servo.action(self.data, self.env.servo_base, self.q_ref, v_des, self.grip)
        if self.style.action_noise > 0:
            action[:ARM] += self.rng.normal(0.0, self.style.action_noise, ARM)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # -- script -------------------------------------------------------------------------------
    def _run(self):
        for position, name in enumerate(self.subtasks):
            self._last = position == len(self.subtasks) - 1
            pause = int(self.rng.integers(0, self.style.max_pause + 1))
            for q, g, phase in self._hold(pause, "pause"):
                yield q, g, -1, f"idle:{phase}"
            index = SUBTASKS.index(name)
            for attempt in range(1 + self.retries):
                if attempt > 0 and subtask_conditions(self.data.qpos)[index]:
                    break
                for q, g, phase in self._execute(name):
                    yield q, g, index, f"{name}:{phase}"

    def _execute(self, name: str):
        variant, nominal = PREGRASP_TABLE[name]
        plan = plan_subtask(self.data, name, self.style, self.rng, variant)
        pos, rot = plan.pregrasp
        q_pre = self.kin.solve(nominal, pos, rot, posture=nominal, iters=40, tol=1e-6)
        self.grip = plan.grip
        yield from self._joint_move(q_pre)
        for seg in plan.segments:
            if seg.phase == "exit" and self._last:
                continue  # nothing follows that the open door could be in the way of
            if seg.pose_at is None:
                self.grip = float(seg.grip)
                yield from self._hold(seg.steps, seg.phase)
            elif seg.joint_space:
                goal = self.kin.solve(self.q_ref, *seg.pose_at(1.0), posture=self.q_ref, iters=60)
                yield from self._joint_move(goal, seg.phase)
            elif seg.backoff > 0:
                pos, rot = self.kin.fk(self.q_ref)
                back = line(seg.phase, pos, rot, pos - seg.backoff * rot[:, 2], rot)
                yield from self._path(back, posture=q_pre)
            else:
                yield from self._path(seg, posture=q_pre)

    # -- motion primitives: generators of (q_des, grip, phase) -------------------------------
    def _hold(self, steps: int, phase: str):
        for _ in range(steps):
            yield self.q_ref.copy(), self.grip, phase

    def _joint_move(self, q_goal: np.ndarray, phase: str = "transit"):
        q_start = self.q_ref.copy()
        delta = q_goal - q_start
        limits = self.servo.speed_limits(self.servo.gravity(q_start), self.servo.gravity(q_goal))
        duration = float(np.max(np.abs(delta) / (limits * self._joint_scale)))
        steps = profile_duration(duration, self.dt)
        for k in range(1, steps + 1):
            yield q_start + delta * smooth_profile(k / steps), self.grip, phase

    def _path(self, seg: Segment, posture: np.ndarray):
        """Follow seg.pose_at(s) by IK; slow down wherever a joint would exceed its speed."""
        assert seg.pose_at is not None
        seconds = max(seg.length / LINEAR_SPEED, seg.angle / ANGULAR_SPEED) / self.style.speed
        steps = profile_duration(seconds, self.dt)
        q, s, k, stalled = self.q_ref.copy(), 0.0, 0, 0
        while s < 1.0 - 1e-9 or seg.monitor is not None:
            k += 1
            limits = self.servo.speed_limits(self.data.qfrc_bias[:ARM])
            limit = limits * self._joint_scale * self.dt
            s_next = 1.0 if k >= steps else max(smooth_profile(k / steps), s + 1e-3)
            if seg.monitor is not None:
                name, start, target, end = seg.monitor
                value = float(self.data.joint(name).qpos[0])
                if (value - target) * (target - start) >= 0.0:
                    return  # target reached
                stalled = stalled + 1 if s >= 1.0 - 1e-9 else 0
                if stalled > MAX_STALL:
                    return  # the path ended short of the target (contact lost): retry
            q_next = self.kin.solve(q, *seg.pose_at(s_next), posture=posture)
            for _ in range(4):  # the IK is nonlinear: shrink the step until it is slow enough
                ratio = float(np.max(np.abs(q_next - q) / limit))
                if ratio <= 1.0:
                    break
                s_next = s + (s_next - s) / (1.1 * ratio)
                q_next = self.kin.solve(q, *seg.pose_at(s_next), posture=posture)
            q_next = q + np.clip(q_next - q, -limit, limit)
            q, s = q_next, s_next
            yield q.copy(), self.grip, seg.phase


# --------------------------------------------------------------------------------------------
# Play data
# --------------------------------------------------------------------------------------------
DEFAULT_NOISE = 0.05
"""Default scale of the expert's action noise (std, in action units; sampled 0.5-1.5x)."""
PLAY_MAX_STEPS = 520
"""Hard cap on a play trajectory's length (4 subtasks take ~300-400 steps)."""
FORBIDDEN_SEQUENCES = (MKBL, MLSH)
"""Play trajectories never perform exactly an evaluation task's sequence."""


BLOCKED_BY: dict[str, tuple[str, ...]] = {
    "slide cabinet": ("hinge cabinet",),
    "top burner": ("hinge cabinet",),
    "light switch": ("hinge cabinet",),
}
"""Physical order rules: the open right hinge door (z 2.4-2.8, swung towards the robot) hangs in
front of the slide cabinet's handle and just above the top-burner knob and the light switch,
where the wrist has to be, so play chains do those before the hinge cabinet (as MLSH does)."""


def feasible_order(chain: Sequence[str]) -> bool:
    """No subtask comes after a subtask that blocks it (see BLOCKED_BY)."""
    done: set[str] = set()
    for name in chain:
        if done.intersection(BLOCKED_BY.get(name, ())):
            return False
        done.add(name)
    return True


def sample_play_subtasks(rng: np.random.Generator) -> tuple[str, ...]:
    """2 to 4 distinct random subtasks in a random feasible order, never exactly MKBL or MLSH."""
    while True:
        count = int(rng.integers(2, 5))
        order = rng.permutation(len(SUBTASKS))[:count]
        chain = tuple(SUBTASKS[i] for i in order)
        if chain not in FORBIDDEN_SEQUENCES and feasible_order(chain):
            return chain


PHASES: tuple[str, ...] = (
    "idle", "pause", "transit", "approach", "close", "operate", "settle", "release", "retreat",
    "exit", "lift", "carry", "lower",
)
"""Expert phase names; `extras["phase"]` of a play episode holds indices into this tuple."""


@dataclass(frozen=True)
class PlayResult:
    """One generated play trajectory and what its expert achieved."""

    episode: Episode
    chain: tuple[str, ...]
    """The subtasks the expert attempted, in order."""
    completed: tuple[bool, ...]
    """Per attempted subtask: did its completion event happen during the trajectory?"""
    steps: tuple[int, ...]
    """Per attempted subtask: env steps labelled with it (transit to back-off, retries too)."""
    events: tuple[str, ...]
    """Every completion event of the trajectory in time order (accidents included)."""
    fault: str | None = None

    @property
    def valid(self) -> bool:
        """2-4 completion events, not exactly an evaluation sequence, no simulator fault."""
        return self.fault is None and 2 <= len(self.events) <= 4 and (
            self.events not in FORBIDDEN_SEQUENCES
        )


def run_play_episode(
    seed: int,
    noise: float = DEFAULT_NOISE,
    obs_layout: str = "named",
    chain: Sequence[str] | None = None,
    max_steps: int = PLAY_MAX_STEPS,
) -> PlayResult:
    """Generate one play trajectory on the play env (no task, no reward), fully from `seed`.

    It ends a random 0-7 idle steps after the expert's last subtask (or at `max_steps`) and is
    marked truncated at its last step.
    """
    rng = np.random.default_rng(seed)
    chain = tuple(chain) if chain is not None else sample_play_subtasks(rng)
    style = ExpertStyle.sample(rng, noise)
    env = FrankaKitchenEnv(tasks=(), obs_layout=obs_layout, max_episode_steps=max_steps)
    try:
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        tail = int(rng.integers(0, 8))
        expert = KitchenExpert(env, chain, rng, style)
        observations, actions, labels, phases, done_rows = [obs], [], [], [], []
        fault = None
        while len(actions) < max_steps:
            action = expert.act()
            if expert.done:
                if tail == 0:
                    break
                tail -= 1
            obs, _, _, truncated, info = env.step(action)
            observations.append(obs)
            actions.append(action)
            labels.append(expert.label)
            phases.append(PHASES.index(expert.phase.split(":")[-1]))
            done_rows.append([info["subtask_done"][n] for n in SUBTASKS])
            if "fault" in info:
                fault = info["fault"]
                break
            if truncated:
                break
    finally:
        env.close()
    length = len(actions)
    labels_arr = np.asarray(labels, dtype=np.int64)
    done_arr = np.asarray(done_rows, dtype=bool).reshape(length, len(SUBTASKS))
    truncations = np.zeros(length, dtype=bool)
    truncations[-1] = True
    episode = Episode(
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.zeros(length, dtype=np.float32),
        terminations=np.zeros(length, dtype=bool),
        truncations=truncations,
        subtasks=labels_arr,
        extras={"subtask_done": done_arr, "phase": np.asarray(phases, dtype=np.int64)},
    )
    first = np.where(done_arr.any(axis=0), done_arr.argmax(axis=0), length)
    events = tuple(SUBTASKS[i] for i in np.argsort(first, kind="stable") if first[i] < length)
    completed = tuple(name in events for name in chain)
    steps = tuple(int(np.sum(labels_arr == SUBTASKS.index(n))) for n in chain)
    return PlayResult(episode, chain, completed, steps, events, fault)


MAX_ATTEMPTS = 6
"""Draws per play episode before an invalid trajectory is kept anyway (see PlayResult.valid)."""


def episode_seed(seed: int, index: int, attempt: int = 0) -> int:
    """The seed of attempt `attempt` at play episode `index`: a function of these alone, so an
    episode is the same whatever the number of episodes or workers."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


def _play_worker(args: tuple[int, int, float, str, int, bool]) -> PlayResult:
    seed, index, noise, obs_layout, max_steps, redraw = args
    for attempt in range(MAX_ATTEMPTS if redraw else 1):
        result = run_play_episode(
            episode_seed(seed, index, attempt), noise, obs_layout, max_steps=max_steps
        )
        if result.valid:
            break
    return result


def generate_kitchen_play_results(
    num_episodes: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
    workers: int = 2,
    noise: float = DEFAULT_NOISE,
    obs_layout: str = "named",
    max_steps: int = PLAY_MAX_STEPS,
    redraw: bool = False,
) -> list[PlayResult]:
    """`run_play_episode` for episodes 0..num_episodes-1, in `workers` processes, results in
    episode order. The processes are spawned (the caller's threads and torch state are not
    forked), so a script that calls this with workers > 1 needs the usual
    `if __name__ == "__main__":` guard.

    redraw=False keeps every first draw (what the demonstrator achieves, for measuring);
    redraw=True replaces an invalid trajectory by a new draw (for datasets).
    """
    jobs = [(seed, i, noise, obs_layout, max_steps, redraw) for i in range(num_episodes)]
    results: list[PlayResult] = []
    if workers <= 1 or num_episodes <= 1:
        for job in jobs:
            results.append(_play_worker(job))
            if progress is not None:
                progress(len(results))
        return results
    context = multiprocessing.get_context("spawn")
    with context.Pool(processes=min(workers, num_episodes)) as pool:
        for result in pool.imap(_play_worker, jobs, chunksize=1):
            results.append(result)
            if progress is not None:
                progress(len(results))
    return results


def generate_kitchen_play_episodes(
    num_episodes: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
    workers: int = 2,
    noise: float = DEFAULT_NOISE,
    obs_layout: str = "named",
) -> list[Episode]:
    """Task-agnostic Franka Kitchen play data, like the human "kitchen-mixed" data.

    Each trajectory does 2-4 random subtasks in a random feasible order (never exactly MKBL or
    MLSH; see BLOCKED_BY) with a per-trajectory style, on the play env (no reward). A trajectory
    whose completion events are not 2-4 subtasks or form an evaluation sequence is redrawn.
    `Episode.subtasks` labels each step with the subtask being pursued (index into SUBTASKS, -1
    idle); `extras["subtask_done"]` (T, 7) holds the completion events after each step and
    `extras["phase"]` (T,) the expert's phase (index into PHASES). Deterministic for a seed,
    whatever `workers`; `progress(n_done)` is called after each trajectory.
    """
    results = generate_kitchen_play_results(
        num_episodes, seed, progress, workers, noise, obs_layout, redraw=True
    )
    return [replace(r.episode, id=i) for i, r in enumerate(results)]


def _print_pregrasp_table(restarts: int = 60) -> None:
    """Recompute `choose_pregrasp_table` and print it as Python source for PREGRASP_TABLE."""
    env = FrankaKitchenEnv()
    table = choose_pregrasp_table(env.model, env.initial_qpos, restarts=restarts)
    env.close()
    print("PREGRASP_TABLE: dict[str, tuple[Variant, np.ndarray]] = {")
    for name, (variant, q) in table.items():
        print(f'    "{name}": (\n        Variant(spin={variant.spin}, pitch={variant.pitch}),')
        print(f"        np.array({np.round(q, 5).tolist()}),\n    ),")
    print("}")


if __name__ == "__main__":
    _print_pregrasp_table()
