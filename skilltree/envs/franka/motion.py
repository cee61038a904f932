"""Joint references to FrankaKitchen actions: the servo feed-forward and the speed profiles.

The primitives produce only a joint-space reference (q_des, v_des). The action puts the env's
position-servo target at q_des plus a feed-forward for the joint damping and gravity
(`ServoFeedForward`), because a plain target lags behind a moving reference on these heavily
damped joints. Planned speeds stay below the speed at which a joint's servo saturates, per joint
and per configuration (`ServoFeedForward.speed_limits`). Measured lags and saturation speeds:
docs/design.md, "Franka Kitchen expert".
"""

from __future__ import annotations

import mujoco
import numpy as np

from skilltree.envs.franka.kinematics import ARM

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
        force left after the load, over the damping, clipped to [0.3, 1.1]."""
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
        """(9,) action whose servo target is q_des plus the damping and gravity feed-forward at
        speed v_des, the fingers at `grip` (+1 open, -1 closed); clipped to [-1, 1]."""
        ff = (self.damping * v_des + data.qfrc_bias[:ARM]) / self.kp
        arm = (q_des + ff - servo_base[:ARM]) / (2.0 * self.dt)
        return np.clip(np.concatenate([arm, [grip, grip]]), -1.0, 1.0)


LINEAR_SPEED = 0.35
"""Nominal Cartesian speed of the gripper (m/s), before the joint-speed time scaling."""
ANGULAR_SPEED = 1.5
"""Nominal gripper rotation speed (rad/s)."""
