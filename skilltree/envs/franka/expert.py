"""The scripted Franka Kitchen expert: chains subtask plans into joint references and actions.

A `KitchenExpert` runs each subtask's `Plan` (`plans.py`) from its frozen pre-grasp
configuration (`pregrasp.py`): a joint-space move to the pre-grasp pose, then the Cartesian
segments by IK, time-scaled so that no joint exceeds the speed its servo sustains, and turns the
resulting joint reference into actions with the servo feed-forward (`motion.py`). A subtask whose
condition does not hold afterwards is tried once more from the current state.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from skilltree.envs.franka.kinematics import ARM, ArmKinematics
from skilltree.envs.franka.motion import (
    ANGULAR_SPEED,
    LINEAR_SPEED,
    ServoFeedForward,
    profile_duration,
    smooth_profile,
)
from skilltree.envs.franka.plans import ExpertStyle, Segment, line, plan_subtask
from skilltree.envs.franka.pregrasp import PREGRASP_TABLE
from skilltree.envs.kitchen import SUBTASKS, FrankaKitchenEnv, subtask_conditions

Reference = Iterator[tuple[np.ndarray, float, str]]
"""A motion primitive's output: (q_des, grip, phase) per env step."""

MAX_STALL = 4
"""Steps a closed-loop push may sit at the end of its path without reaching its target."""


def check_subtasks(names: Sequence[str]) -> None:
    """Raise ValueError naming the first of `names` that is not a Kitchen subtask."""
    for name in names:
        if name not in SUBTASKS:
            raise ValueError(f"unknown Kitchen subtask '{name}'; valid: {', '.join(SUBTASKS)}")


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
        check_subtasks(subtasks)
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
        self.clean_action = np.zeros(9, dtype=np.float32)
        """The last `act()`'s action before its noise (what the expert meant to do)."""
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
        self.clean_action = np.clip(action, -1.0, 1.0).astype(np.float32)
        if self.style.action_noise > 0:
            action[:ARM] += self.rng.normal(0.0, self.style.action_noise, ARM)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # -- script -------------------------------------------------------------------------------
    def _run(self) -> Iterator[tuple[np.ndarray, float, int, str]]:
        """The whole script: per step (q_des, grip, subtask label, 'subtask:phase')."""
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

    def _execute(self, name: str) -> Reference:
        """One attempt at subtask `name`: pre-grasp transit, then the plan's segments."""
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
    def _hold(self, steps: int, phase: str) -> Reference:
        for _ in range(steps):
            yield self.q_ref.copy(), self.grip, phase

    def _joint_move(self, q_goal: np.ndarray, phase: str = "transit") -> Reference:
        """Joint-space move to q_goal on a `smooth_profile`, at the servo's speed limits."""
        q_start = self.q_ref.copy()
        delta = q_goal - q_start
        limits = self.servo.speed_limits(self.servo.gravity(q_start), self.servo.gravity(q_goal))
        duration = float(np.max(np.abs(delta) / (limits * self._joint_scale)))
        steps = profile_duration(duration, self.dt)
        for k in range(1, steps + 1):
            yield q_start + delta * smooth_profile(k / steps), self.grip, phase

    def _path(self, seg: Segment, posture: np.ndarray) -> Reference:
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

