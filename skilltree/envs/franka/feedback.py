"""A state-feedback Franka Kitchen demonstrator: its action is a function of the observation, the
subtask and the trajectory's style, plus action noise.

`KitchenExpert` tracks a joint reference that it integrates over time and re-plans each subtask
with fresh random draws, so two experts at the same state act differently and a closed-loop
imitator cannot tell which one it copies (docs/results/kitchen-skills.md). `FeedbackExpert`
keeps the same plans (`plans.py`) and pre-grasp table but reads everything from the current
observation: a subtask's plan is made at its canonical state (its own joint at 0, the kettle at
its reset pose) with random draws fixed by the style; the phase is decided by where the gripper,
the fingers and the object are; every motion is a velocity field towards the phase's next pose,
turned into an action by the servo feed-forward (`motion.py`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from skilltree.envs.franka.expert import check_subtasks
from skilltree.envs.franka.kinematics import ARM, ArmKinematics, matrix_to_rotvec
from skilltree.envs.franka.motion import ANGULAR_SPEED, LINEAR_SPEED, ServoFeedForward
from skilltree.envs.franka.plans import JOINT_TASKS, RETREAT, ExpertStyle, Plan, plan_subtask
from skilltree.envs.franka.pregrasp import PREGRASP_TABLE
from skilltree.envs.kitchen import SUBTASKS

TUBE = 0.02
"""Distance (m) from an approach line within which the gripper follows it."""
TUBE_ANGLE = 0.25
"""Orientation error (rad) within which the gripper counts as lined up with a pose."""
PUSH_ANGLE = 0.5
"""Orientation error (rad) within which a push goes on (the gripper turns with the knob and
leads it)."""
AT_GRASP = 0.015
"""Distance (m) from the grasp (or contact) pose within which the gripper closes or operates."""
AT_HOLD = 0.03
"""Distance (m) from the moving handle's grasp pose within which a held handle is operated on
(the handle lags the gripper that pulls it)."""
AT_PUSH = 0.03
"""Distance (m) from the contact pose within which a closed-finger push goes on."""
CLOSED = 0.035
"""Finger opening (sum of both fingers, m) below which the fingers count as closed."""
OPENED = 0.075
"""Finger opening above which the fingers count as open (fully open reads ~0.08, closed on the
kettle's thick handle ~0.068)."""
FINGER_STILL = 0.03
"""Rate of change of the finger opening (m/s) below which closing fingers have come to rest
(the fingers' sum, not each: a handle pushed sideways moves both fingers the same way)."""
TRANSIT_TAU = 0.35
"""Time constant (s) of a joint-space move's final approach to its goal."""
AT_EXIT = 0.09
"""Largest joint error (rad) at which the move below the open hinge door has arrived."""
PUSH_LEAD = 3.0
"""A push is commanded this many steps of travel ahead of the pushed joint (the compliant arm
lags the knob or lever it pushes)."""
PULL_LEAD = 2.0
"""A held handle is pulled this many steps of travel ahead of its joint (a damped door lags
the gripper)."""
OVERSHOOT = 0.3
"""How far past its planned end (fraction of the path) an operate motion may be commanded
while the joint has not reached its target."""
KETTLE_HOLD = 0.07
"""Largest distance (m) between the gripper and the kettle's handle while it is carried."""
SETTLED = 0.01
"""Height (m) above its resting height below which the kettle stands on the stove."""


@dataclass(frozen=True)
class FeedbackStyle:
    """One trajectory's demonstrator: the plan style, and the seed of its plans' random grasp
    offsets and amounts (fixed per subtask, so that they are the same at every step)."""

    expert: ExpertStyle
    plan_seed: int

    @classmethod
    def sample(cls, rng: np.random.Generator, noise: float) -> FeedbackStyle:
        return cls(ExpertStyle.sample(rng, noise), int(rng.integers(2**31)))


@dataclass(frozen=True)
class Command:
    """One step's decision: the joint velocity, the gripper command and the phase's name."""

    velocity: np.ndarray
    grip: float
    phase: str
    finished: bool = False
    """The subtask is achieved and the arm is clear of it."""


class FeedbackExpert:
    """State-feedback demonstrator for the named-layout FrankaKitchenEnv observation.

    `command(obs, name, style)` decides from the observation alone; `action(obs, name, style,
    rng)` turns it into the env action, with the style's Gaussian action noise drawn from rng.
    """

    def __init__(self, model: mujoco.MjModel, dt: float, initial_qpos: np.ndarray):
        self.model = model
        self.dt = float(dt)
        self.kin = ArmKinematics(model)
        self.servo = ServoFeedForward(model, dt)
        self.scratch = mujoco.MjData(model)
        self.canon = mujoco.MjData(model)
        self.initial_qpos = np.asarray(initial_qpos, dtype=np.float64).copy()
        self._plans: dict[tuple[str, FeedbackStyle], _Canonical] = {}
        self.clean_action = np.zeros(9, dtype=np.float32)
        """The last `action()`'s action before its noise (what the expert meant to do)."""

    # -- the observation's state ------------------------------------------------------------
    def _load(self, obs: np.ndarray) -> None:
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        if obs.shape != (39,):
            raise ValueError(f"FeedbackExpert reads the named 39-value observation, "
                             f"got shape {obs.shape}")
        qpos = self.initial_qpos.copy()
        qpos[:9], qpos[9:30] = obs[:9], obs[18:39]
        qpos[26:30] /= np.linalg.norm(qpos[26:30])
        self.scratch.qpos[:] = qpos
        self.scratch.qvel[:] = 0.0
        self.scratch.qvel[:9] = obs[9:18]
        mujoco.mj_forward(self.model, self.scratch)

    def _canonical(self, name: str, style: FeedbackStyle) -> _Canonical:
        """The subtask's plan at its canonical state (its joint at 0, the kettle at its reset
        pose; the random draws seeded by the style) and its pre-grasp configuration. The plan
        reads only the subtask's own object, whose canonical pose is fixed, so both are
        functions of (name, style) and are made once."""
        key = (name, style)
        if key not in self._plans:
            self.canon.qpos[:] = self.scratch.qpos
            if name == "kettle":
                self.canon.qpos[23:30] = self.initial_qpos[23:30]
            else:
                self.canon.qpos[self._qpos_address(name)] = 0.0
            mujoco.mj_kinematics(self.model, self.canon)
            variant, nominal = PREGRASP_TABLE[name]
            rng = np.random.default_rng([style.plan_seed, SUBTASKS.index(name)])
            plan = plan_subtask(self.canon, name, style.expert, rng, variant)
            q_pre = self.kin.solve(nominal, *plan.pregrasp, posture=nominal, iters=40, tol=1e-6)
            handle = self.canon.site("kettle_site").xpos.copy()
            self._plans[key] = _Canonical(plan, q_pre, handle)
        return self._plans[key]

    def _qpos_address(self, name: str) -> int:
        return int(self.model.jnt_qposadr[self.model.joint(JOINT_TASKS[name].joint).id])

    # -- motions: joint velocities --------------------------------------------------------------
    def _limits(self, style: FeedbackStyle) -> np.ndarray:
        scale = min(1.0, style.expert.speed)
        return self.servo.speed_limits(self.scratch.qfrc_bias[:ARM]) * scale

    def _to_config(self, q: np.ndarray, goal: np.ndarray, style: FeedbackStyle) -> np.ndarray:
        """Straight joint-space motion at the speed limits, slowing exponentially near goal."""
        error = goal - q
        seconds = max(float(np.max(np.abs(error) / self._limits(style))), TRANSIT_TAU)
        return error / seconds

    def _to_pose(self, q: np.ndarray, pos: np.ndarray, rot: np.ndarray, posture: np.ndarray,
                 style: FeedbackStyle) -> np.ndarray:
        """The joint velocity that moves the gripper to (pos, rot) in one step, slowed to the
        speed limits."""
        goal = self.kin.solve(q, pos, rot, posture=posture, iters=8)
        velocity = (goal - q) / self.dt
        ratio = float(np.max(np.abs(velocity) / self._limits(style)))
        return velocity / max(ratio, 1.0)

    def _step_length(self, style: FeedbackStyle, factor: float = 1.0) -> float:
        return LINEAR_SPEED * style.expert.speed * factor * self.dt

    # -- the decision -----------------------------------------------------------------------
    def command(self, obs: np.ndarray, name: str | None, style: FeedbackStyle) -> Command:
        """What to do at this observation for subtask `name` (None: hold still)."""
        self._load(obs)
        q = self.scratch.qpos[:ARM].copy()
        opening = float(self.scratch.qpos[7] + self.scratch.qpos[8])
        if name is None:
            return Command(np.zeros(ARM), 1.0 if opening > CLOSED else -1.0, "idle")
        canonical = self._canonical(name, style)
        pos, rot = self.kin.fk(q)
        closing_speed = abs(float(self.scratch.qvel[7] + self.scratch.qvel[8]))
        state = _Gripper(q, pos, rot, opening, closing_speed)
        if name == "kettle":
            return self._kettle(canonical, state, style)
        return self._joint_task(name, canonical.plan, canonical.q_pre, state, style)

    def action(self, obs: np.ndarray, name: str | None, style: FeedbackStyle,
               rng: np.random.Generator | None = None) -> tuple[np.ndarray, Command]:
        """The env action (float32, 9) for `command(obs, name, style)`, and that command."""
        cmd = self.command(obs, name, style)
        q = self.scratch.qpos[:ARM]
        base = np.asarray(obs, dtype=np.float64)[:9]
        action = self.servo.action(self.scratch, base, q + cmd.velocity * self.dt, cmd.velocity,
                                   cmd.grip)
        self.clean_action = np.clip(action, -1.0, 1.0).astype(np.float32)
        if rng is not None and style.expert.action_noise > 0:
            action[:ARM] += rng.normal(0.0, style.expert.action_noise, ARM)
        return np.clip(action, -1.0, 1.0).astype(np.float32), cmd

    def _joint_task(self, name: str, plan: Plan, q_pre: np.ndarray, g: _Gripper,
                    style: FeedbackStyle) -> Command:
        task = JOINT_TASKS[name]
        assert plan.joint is not None
        _, target, end = plan.joint
        theta = float(self.scratch.qpos[self._qpos_address(name)])
        segments = {seg.phase: seg for seg in plan.segments}
        operate, approach = segments["operate"], segments["approach"]
        assert operate.pose_at is not None and approach.pose_at is not None
        s_now = min(max(theta / end, 0.0), 1.0) if end != 0.0 else 1.0
        grasp_pos, grasp_rot = operate.pose_at(s_now)
        pre_offset = float(np.linalg.norm(approach.pose_at(0.0)[0] - approach.pose_at(1.0)[0]))
        axis = grasp_rot[:, 2]
        pre_pos = grasp_pos - pre_offset * axis
        grip = plan.grip
        done = (theta - target) * np.sign(end) >= 0.0
        if done:
            if task.grasp and g.opening < OPENED:
                return Command(np.zeros(ARM), 1.0, "release")
            if np.linalg.norm(grasp_pos - g.pos) < RETREAT - 0.01:
                back = g.pos - self._step_length(style) * axis
                return Command(self._to_pose(g.q, back, g.rot, q_pre, style), grip, "retreat")
            if task.exit is not None:
                q_exit = self.kin.solve(q_pre, np.asarray(task.exit), g.rot, posture=q_pre,
                                        iters=60)
                if float(np.max(np.abs(q_exit - g.q))) > AT_EXIT:
                    return Command(self._to_config(g.q, q_exit, style), grip, "exit")
            return Command(np.zeros(ARM), grip, "finished", finished=True)
        at = np.linalg.norm(g.pos - grasp_pos)
        angle = _angle(g.rot, grasp_rot)
        aligned = angle < TUBE_ANGLE
        if task.grasp and at < AT_GRASP and aligned and not g.holding:
            return Command(np.zeros(ARM), -1.0, "close")
        if (aligned and g.holding and at < AT_HOLD) if task.grasp else (
            angle < PUSH_ANGLE and at < AT_PUSH
        ):
            seconds = max(operate.length / LINEAR_SPEED, operate.angle / ANGULAR_SPEED)
            ds = self.dt * style.expert.speed / max(seconds, 1e-6)
            ahead = ds * (PULL_LEAD if task.grasp else PUSH_LEAD)
            pos, rot = operate.pose_at(min(s_now + ahead, 1.0 + OVERSHOOT))
            return Command(self._to_pose(g.q, pos, rot, q_pre, style), -1.0, "operate")
        goal = self.kin.solve(q_pre, pre_pos, grasp_rot, posture=q_pre, iters=20)
        start = self.kin.fk(goal)[0]  # the pre-grasp pose as reached (joint limits)
        on_line, s_line = _on_line(g.pos, start, grasp_pos)
        if on_line and aligned:
            pos = _ahead(start, grasp_pos, s_line, self._step_length(style))
            return Command(self._to_pose(g.q, pos, grasp_rot, q_pre, style), grip, "approach")
        return Command(self._to_config(g.q, goal, style), grip, "transit")

    def _kettle(self, canonical: _Canonical, g: _Gripper, style: FeedbackStyle) -> Command:
        plan, q_pre = canonical.plan, canonical.q_pre
        lines = [seg for seg in plan.segments if seg.pose_at is not None]
        stage, approach, lift, carry, lower = (seg.pose_at for seg in lines[:5])  # type: ignore
        rot = stage(0.0)[1]
        grasp_pos = approach(1.0)[0]
        place_pos = lower(1.0)[0]
        handle = self.scratch.site("kettle_site").xpos.copy()
        offset = handle - canonical.kettle_handle  # the kettle's displacement
        resting = float(self.scratch.qpos[25] - self.initial_qpos[25]) < SETTLED
        placed = resting and np.linalg.norm(offset - (place_pos - grasp_pos)) < 0.03
        if placed:
            behind = float((handle - g.pos) @ rot[:, 2])
            near = np.linalg.norm(handle - g.pos) < RETREAT + 0.02
            if near and g.opening < OPENED:
                return Command(np.zeros(ARM), 1.0, "release")
            if near and behind < RETREAT:
                back = g.pos - self._step_length(style) * rot[:, 2]
                return Command(self._to_pose(g.q, back, g.rot, q_pre, style), 1.0, "retreat")
            return Command(np.zeros(ARM), 1.0, "finished", finished=True)
        carried = g.holding and np.linalg.norm(handle - g.pos) < KETTLE_HOLD
        if carried:
            path = [grasp_pos, lift(1.0)[0], carry(1.0)[0], place_pos]
            pos, phase = _along(g.pos, path, self._step_length(style, 0.6),
                                ("lift", "carry", "lower"))
            return Command(self._to_pose(g.q, pos, rot, q_pre, style), -1.0, phase)
        grasp_now = grasp_pos + offset
        aligned = _angle(g.rot, rot) < TUBE_ANGLE
        if np.linalg.norm(g.pos - grasp_now) < AT_GRASP and aligned:
            return Command(np.zeros(ARM), -1.0, "close")
        stage_pos, pre_pos = stage(0.0)[0] + offset, approach(0.0)[0] + offset
        goal = self.kin.solve(q_pre, stage_pos, rot, posture=q_pre, iters=20)
        start = self.kin.fk(goal)[0]  # the staging pose as reached (joint limits)
        if aligned:
            for p0, p1 in ((pre_pos, grasp_now), (start, pre_pos)):
                on_line, s_line = _on_line(g.pos, p0, p1)
                if on_line:
                    pos = _ahead(p0, p1, s_line, self._step_length(style))
                    return Command(self._to_pose(g.q, pos, rot, q_pre, style), 1.0, "approach")
        return Command(self._to_config(g.q, goal, style), 1.0, "transit")


SUBTASK_BUDGET = 200
"""Steps a `FeedbackDriver` spends on one subtask before it gives up and moves on."""


class FeedbackDriver:
    """Runs a chain of subtasks with a `FeedbackExpert` (the `KitchenExpert` interface).

    Before each subtask it idles a random 0..style.max_pause steps; it moves on once the
    expert reports the subtask finished, or after SUBTASK_BUDGET steps. `label` is the index
    (into SUBTASKS) of the subtask the last action pursued (-1 idle), `phase` its phase, and
    `done` turns True once every subtask was attempted.
    """

    def __init__(self, env, subtasks: Sequence[str], rng: np.random.Generator,
                 style: FeedbackStyle):
        check_subtasks(subtasks)
        self.expert = FeedbackExpert(env.model, env.dt, env.initial_qpos)
        self.subtasks = tuple(subtasks)
        self.rng = rng
        self.style = style
        self.label, self.phase, self.done = -1, "idle", False
        self._position = 0
        self._pause = self._draw_pause()
        self._spent = 0

    @property
    def clean_action(self) -> np.ndarray:
        """The last `act()`'s action before its noise (what the expert meant to do)."""
        return self.expert.clean_action

    def _draw_pause(self) -> int:
        return int(self.rng.integers(0, self.style.expert.max_pause + 1))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The next action for observation `obs` (float32, 9)."""
        while self._position < len(self.subtasks):
            name = self.subtasks[self._position]
            if self._pause > 0:
                self._pause -= 1
                action, _ = self.expert.action(obs, None, self.style, self.rng)
                self.label, self.phase = -1, "idle:pause"
                return action
            action, cmd = self.expert.action(obs, name, self.style, self.rng)
            if not cmd.finished and self._spent < SUBTASK_BUDGET:
                self._spent += 1
                self.label, self.phase = SUBTASKS.index(name), f"{name}:{cmd.phase}"
                return action
            self._position += 1
            self._spent = 0
            self._pause = self._draw_pause() if self._position < len(self.subtasks) else 0
        self.done, self.label, self.phase = True, -1, "idle"
        action, _ = self.expert.action(obs, None, self.style, self.rng)
        return action


@dataclass(frozen=True)
class _Canonical:
    """What a subtask's plan fixes for a style: the plan, its pre-grasp arm configuration and
    the kettle handle's position in the canonical state."""

    plan: Plan
    q_pre: np.ndarray
    kettle_handle: np.ndarray


@dataclass(frozen=True)
class _Gripper:
    q: np.ndarray
    pos: np.ndarray
    rot: np.ndarray
    opening: float
    finger_speed: float

    @property
    def holding(self) -> bool:
        """The fingers are not open and have come to rest (on a handle, or on nothing)."""
        return self.opening < OPENED and self.finger_speed < FINGER_STILL


def _angle(r0: np.ndarray, r1: np.ndarray) -> float:
    return float(np.linalg.norm(matrix_to_rotvec(r1 @ r0.T)))


def _on_line(pos: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> tuple[bool, float]:
    """Whether pos lies within TUBE of the segment p0-p1, and its projection's fraction."""
    d = p1 - p0
    s = float(np.clip((pos - p0) @ d / max(float(d @ d), 1e-12), 0.0, 1.0))
    return bool(np.linalg.norm(p0 + d * s - pos) < TUBE), s


def _ahead(p0: np.ndarray, p1: np.ndarray, s: float, step: float) -> np.ndarray:
    """The point `step` (m) further along the segment p0-p1 than its fraction s, at most p1."""
    length = float(np.linalg.norm(p1 - p0))
    return p0 + (p1 - p0) * min(s + step / max(length, 1e-6), 1.0)


def _along(pos: np.ndarray, points: Sequence[np.ndarray], step: float,
           names: Sequence[str]) -> tuple[np.ndarray, str]:
    """The point `step` further along the polyline from pos's projection onto its nearest
    segment (later segments win ties), and that segment's name."""
    best, best_dist = 0, np.inf
    for i, (p0, p1) in enumerate(zip(points[:-1], points[1:], strict=True)):
        _, s = _on_line(pos, p0, p1)
        dist = float(np.linalg.norm(p0 + (p1 - p0) * s - pos))
        if dist <= best_dist + 0.005:
            best, best_dist = i, dist
    p0, p1 = points[best], points[best + 1]
    _, s = _on_line(pos, p0, p1)
    left = (1.0 - s) * float(np.linalg.norm(p1 - p0))
    if step <= left or best == len(points) - 2:
        return _ahead(p0, p1, s, step), names[best]
    p2 = points[best + 2]
    extra = min(step - left, float(np.linalg.norm(p2 - p1)))
    return p1 + (p2 - p1) / max(float(np.linalg.norm(p2 - p1)), 1e-6) * extra, names[best + 1]
