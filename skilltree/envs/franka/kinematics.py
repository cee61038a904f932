"""Rotations, forward kinematics and IK of the Franka arm's `end_effector` site.

The expert's Cartesian motions (straight lines, arcs about a hinge, twists about a knob axis)
become joint references through `ArmKinematics.solve`: damped least-squares IK (`mj_jacSite`,
6-D error, null-space pull towards a posture), which stays well behaved near singularities.
"""

from __future__ import annotations

import mujoco
import numpy as np

ARM = 7
"""Arm joints; the two finger joints are commanded by a binary open/close action."""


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

