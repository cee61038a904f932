"""Shared machinery of the OGBench manipulation families (`scene.py`, `cube.py`).

Each family wraps one OGBench manipspace simulation (a UR5e arm with a Robotiq 2F-85 gripper;
action: 5 values in [-1, 1], end-effector displacement x, y, z of up to 5 cm, yaw of up to
0.3 rad, and a relative gripper command, at 20 Hz) into a Gymnasium env with the interface of
`skilltree.envs.kitchen.FrankaKitchenEnv`, so that the pipeline drives it unchanged:

- a flat float32 observation with named features: the robot (6 joint angles, 6 joint
  velocities, the gripper's pinch point x/y/z, cos/sin of its yaw, the gripper closure in
  [0, 1]), then each object's state; no constant feature;
- atomic subtasks defined as *changes* of the privileged state: subtask s's condition holds at
  step t when its result predicate holds at t and its precondition held at some earlier step of
  the episode (the reset state included). "open drawer" = the drawer is open now and was not open
  before, so a subtask whose result already holds at reset is not done by standing still;
- the ordered task of `skilltree.envs.tasks.OrderedTaskTracker` (reward +1 only for the next
  subtask in order, out-of-order completions recorded and never rewarded, termination when all
  are done; `tasks=()` is play: never rewarded, never terminated);
- simulator faults (mujoco.FatalError, MuJoCo instability warnings, a non-finite state, an object
  thrown out of the workspace) end the episode as truncated with `info["fault"]` and a logged
  warning, instead of an exception in the middle of a long run;
- `get_state` / `set_state` for exact mid-episode snapshots, and `reset_to_observation` for the
  closed-loop check (the gripper's passive linkage, absent from the observation, comes from a
  free-space closing table).

`BatchedTaskEnv` puts N such envs behind the project's batched-env protocol (`LoopedBatchEnv`, as
`BatchedMiniKitchen` / `BatchedKitchenEnv`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, get_args

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from skilltree.envs.looped import LoopedBatchEnv
from skilltree.envs.sim_state import snapshot_qpos_qvel
from skilltree.envs.tasks import OrderedTaskTracker
from skilltree.errors import SkillTreeError

logger = logging.getLogger(__name__)

ARM_JOINTS: tuple[str, ...] = (
    "shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3",
)
GRIPPER_JOINTS: tuple[str, ...] = tuple(
    f"ur5e/robotiq/{side}_{part}_joint"
    for side in ("right", "left")
    for part in ("driver", "coupler", "spring_link", "follower")
)
DRIVER_RANGE = 0.8
"""Driver-joint travel of the 2F-85; OGBench's gripper closure is driver angle / 0.8."""
ROBOT_FEATURES: tuple[str, ...] = (
    *(f"{j}_angle" for j in ARM_JOINTS),
    *(f"{j}_vel" for j in ARM_JOINTS),
    "effector_x", "effector_y", "effector_z", "effector_yaw_cos", "effector_yaw_sin",
    "gripper_closure",
)
"""The 18 robot features every family's observation starts with."""
ACTION_DIM = 5
ObsLayout = Literal["absolute", "relational"]
"""'absolute': robot and object states; 'relational': then the family's relational features
(functions of those), which name the geometry a subtask acts on."""

_UNSTABLE = {
    "BADQPOS": mujoco.mjtWarning.mjWARN_BADQPOS,
    "BADQVEL": mujoco.mjtWarning.mjWARN_BADQVEL,
    "BADQACC": mujoco.mjtWarning.mjWARN_BADQACC,
}
"""MuJoCo warnings that mean the state blew up (MuJoCo then silently resets the data)."""
_GRIPPER_TABLES: dict[str, tuple[np.ndarray, np.ndarray]] = {}
"""Per family, (driver angles (G,), gripper joint angles (G, 8)) of a free-space closing."""


def quat_yaw(wxyz: np.ndarray) -> np.ndarray:
    """Yaw (rotation about world z) of unit quaternions, shape (..., 4) in w, x, y, z order,
    by the formula of OGBench's `lie.SO3.compute_yaw_radians` (vectorised, for whole
    observation arrays); shape (...)."""
    w, x, y, z = np.moveaxis(np.asarray(wxyz, dtype=np.float64), -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class ManipSpaceTaskEnv(gymnasium.Env):
    """Base class of the OGBench families; subclasses define the objects and subtasks.

    A subclass sets `SUBTASKS`, `OBJECT_FEATURES`, `DEFAULT_MAX_STEPS` and implements
    `_make_sim`, `_object_features`, `_write_objects`, `_apply_start`, `_start_refs`,
    `_predicates` and `_objects_out_of_bounds`.
    """

    SUBTASKS: tuple[str, ...] = ()
    OBJECT_FEATURES: tuple[str, ...] = ()
    DEFAULT_MAX_STEPS = 360
    FAMILY = ""
    START_KEYS: tuple[str, ...] = ()
    """The object states a family's `start` may set."""
    RELATIONAL_FEATURES: tuple[str, ...] = ()
    """Names of the family's relational features (`obs_layout="relational"`; none: the
    family has only the absolute layout)."""
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        tasks: Sequence[str] = (),
        max_episode_steps: int | None = None,
        start: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        obs_layout: ObsLayout = "absolute",
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if obs_layout not in get_args(ObsLayout):
            raise ValueError(f"obs_layout must be one of {list(get_args(ObsLayout))}, "
                             f"got {obs_layout!r}")
        if obs_layout == "relational" and not self.RELATIONAL_FEATURES:
            raise SkillTreeError(f"the {self.FAMILY} family has no relational observation "
                                 "layout (obs_layout='absolute')")
        steps = self.DEFAULT_MAX_STEPS if max_episode_steps is None else int(max_episode_steps)
        if steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {steps}")
        self.tasks = tuple(str(t) for t in tasks)
        self.subtasks = self.SUBTASKS
        self._progress = OrderedTaskTracker(self.SUBTASKS, self.tasks, num_envs=1)
        self.max_episode_steps = steps
        self.start = self._validate_start(start)
        self.render_mode = render_mode
        self.obs_layout = obs_layout
        self.absolute_dim = len(ROBOT_FEATURES) + len(self.OBJECT_FEATURES)
        self.feature_names = (*ROBOT_FEATURES, *self.OBJECT_FEATURES,
                              *(self.RELATIONAL_FEATURES if obs_layout == "relational" else ()))
        self._sim = self._make_sim()
        self._sim.reset(seed=0)  # compiles the MuJoCo model
        self.model: mujoco.MjModel = self._sim.model
        self.data: mujoco.MjData = self._sim.data
        m = self.model
        self._arm_q = np.array([m.joint(f"ur5e/{j}_joint").qposadr[0] for j in ARM_JOINTS])
        self._arm_v = np.array([m.joint(f"ur5e/{j}_joint").dofadr[0] for j in ARM_JOINTS])
        self._grip_q = np.array([m.joint(j).qposadr[0] for j in GRIPPER_JOINTS])
        self._grip_v = np.array([m.joint(j).dofadr[0] for j in GRIPPER_JOINTS])
        self._pinch = m.site("ur5e/robotiq/pinch").id
        self._n_substeps = int(round(self._sim.control_timestep() / self._sim.physics_timestep()))
        dim = len(self.feature_names)
        low, high = self._feature_bounds()
        self.observation_space = spaces.Box(low, high, shape=(dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self._elapsed = 0
        self._fault: str | None = None
        self._seen_before = np.zeros(len(self.SUBTASKS), dtype=bool)
        self._refs = np.zeros(0)
        self._last_obs = np.zeros(dim, dtype=np.float32)

    # -- family hooks ----------------------------------------------------------------------
    def _make_sim(self) -> Any:
        raise NotImplementedError

    def _validate_start(self, start: Mapping[str, Any] | None) -> dict[str, Any] | None:
        """`start` as a dict, refusing keys outside the family's `START_KEYS`."""
        if start is None:
            return None
        unknown = sorted(set(start) - set(self.START_KEYS))
        if unknown:
            raise SkillTreeError(f"{self.FAMILY} start: unknown keys {unknown}; "
                                 f"known: {self.START_KEYS}")
        return dict(start)

    def _object_features(self) -> np.ndarray:
        raise NotImplementedError

    def _write_objects(self, qpos: np.ndarray, features: np.ndarray) -> dict[str, np.ndarray]:
        """Write the object part of an observation into `qpos`; return the other simulator
        variables it sets (as `_sim_state_extra` names them)."""
        raise NotImplementedError

    def _apply_start(self, start: dict[str, Any] | None) -> None:
        """Set up the start state after OGBench's randomised reset (None: keep it)."""
        raise NotImplementedError

    def _start_refs(self) -> np.ndarray:
        """Reference values the subtask conditions compare to (e.g. cube start positions)."""
        return np.zeros(0)

    def _predicates(self) -> tuple[np.ndarray, np.ndarray]:
        """(result (S,), precondition (S,)) bool for the current state."""
        raise NotImplementedError

    def relational(self, absolute: np.ndarray) -> np.ndarray:
        """(N, len(RELATIONAL_FEATURES)) relational features of (N, `absolute_dim`)
        observations in the absolute layout (family hook, for families that have them)."""
        raise NotImplementedError

    def _relational_bounds(self) -> tuple[list[float], list[float]]:
        raise NotImplementedError

    def _objects_out_of_bounds(self) -> str | None:
        return None

    def _sim_state_extra(self) -> dict[str, np.ndarray]:
        """Simulator variables outside qpos/qvel (e.g. button states)."""
        return {}

    def _write_sim_state(self, qpos: np.ndarray, qvel: np.ndarray,
                         extra: Mapping[str, np.ndarray]) -> None:
        self._sim.set_state(qpos, qvel)

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: OGBench's randomised scene (arm pose, objects), then the env's
        `start` (or `options["start"]`), or the state `options["observation"]` describes."""
        super().reset(seed=seed)
        options = dict(options or {})
        self._sim.reset(seed=int(self.np_random.integers(2**31)))
        if options.get("observation") is not None:
            self._write_observation(options["observation"])
        else:
            start = self._validate_start(options["start"]) if "start" in options else self.start
            self._apply_start(start)
        mujoco.mj_forward(self.model, self.data)
        self._elapsed = 0
        self._fault = None
        self._progress.reset()
        self._refs = self._start_refs()
        self._seen_before = self._predicates()[1].copy()
        return self._observe(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One 50 ms control step; the action is clipped to [-1, 1]."""
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"{self.FAMILY} actions have 5 values, got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"non-finite {self.FAMILY} action {action.tolist()}")
        if self._fault is not None:  # the state is invalid: keep reporting the fault
            return self._last_obs.copy(), 0.0, False, True, self._info()
        self._elapsed += 1
        before = {k: int(self.data.warning[w].number) for k, w in _UNSTABLE.items()}
        try:
            self._sim.set_control(np.clip(action, -1.0, 1.0))
            self._sim.pre_step()
            mujoco.mj_step(self.model, self.data, nstep=self._n_substeps)
            mujoco.mj_rnePostConstraint(self.model, self.data)
            self._sim.post_step()
            # mj_step leaves positions of the last substep's start: refresh them, so that the
            # next action (relative to the gripper's pose) and the observation depend on qpos
            # only, as after set_state.
            mujoco.mj_kinematics(self.model, self.data)
        except mujoco.FatalError as err:
            self._fault = f"MuJoCo error at step {self._elapsed}: {err}"
        else:
            self._fault = self._detect_fault(before)
        if self._fault is not None:
            logger.warning("%s episode truncated by a simulator fault: %s", self.FAMILY,
                           self._fault)
            return self._last_obs.copy(), 0.0, False, True, self._info()
        result, precondition = self._predicates()
        reward, _ = self._progress.update((result & self._seen_before)[None])
        self._seen_before |= precondition
        terminated = bool(self._progress.all_done[0])
        truncated = self._elapsed >= self.max_episode_steps and not terminated
        return self._observe(), float(reward[0]), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._sim.render()

    def close(self) -> None:
        renderer = getattr(self._sim, "_renderer", None)  # OGBench's close leaves it open
        if renderer is not None:
            renderer.close()
            self._sim._renderer = None
        self._sim.close()

    # -- state snapshots -------------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray]:
        """Everything the dynamics and the task bookkeeping depend on: qpos, qvel, the solver's
        warm start (for bit-exact replays), simulator variables (button states), the step
        count, the subtask preconditions seen so far, the start references, the task progress."""
        return {
            "qpos": self.data.qpos.copy(),
            "qvel": self.data.qvel.copy(),
            "qacc_warmstart": self.data.qacc_warmstart.copy(),
            **self._sim_state_extra(),
            "elapsed": np.array(self._elapsed, dtype=np.int64),
            "seen_before": self._seen_before.copy(),
            "start_refs": self._refs.copy(),
            **{f"progress_{k}": v[0] for k, v in self._progress.get_state().items()},
        }

    def set_state(self, state: Mapping[str, np.ndarray]) -> np.ndarray:
        """Restore a `get_state()` snapshot (mid-episode); return the observation of that state."""
        qpos, qvel = snapshot_qpos_qvel(state, self.model, self.FAMILY)
        self._write_sim_state(qpos, qvel, state)
        if "qacc_warmstart" in state:
            self.data.qacc_warmstart[:] = np.asarray(state["qacc_warmstart"], dtype=np.float64)
        self._elapsed = int(state.get("elapsed", 0))
        self._seen_before = np.asarray(state["seen_before"], dtype=bool).copy()
        self._refs = np.asarray(state["start_refs"], dtype=np.float64).copy()
        progress = {k[len("progress_"):]: np.asarray(v)[None]
                    for k, v in state.items() if k.startswith("progress_")}
        if progress:
            self._progress.set_state(progress)
        self._fault = None
        return self._observe()

    def reset_to_observation(self, obs: np.ndarray, seed: int | None = None) -> np.ndarray:
        """Reset to the state an observation describes; return its observation.

        `obs` is in this env's layout or the absolute one (its leading features; relational
        features are functions of them). Robot joint angles and velocities and the object
        states come from the observation; the gripper linkage from its closure (free-space
        closing table); object velocities are zero. Task bookkeeping starts afresh from that
        state.
        """
        obs_new, _ = self.reset(seed=seed, options={"observation": obs})
        return obs_new

    # -- internals -------------------------------------------------------------------------
    def _write_observation(self, obs: np.ndarray) -> None:
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        if obs.shape not in (self.observation_space.shape, (self.absolute_dim,)):
            raise ValueError(
                f"expected a {self.FAMILY} observation of shape {self.observation_space.shape}"
                f" (or the absolute layout's ({self.absolute_dim},)), got {obs.shape}"
            )
        obs = obs[:self.absolute_dim]
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"non-finite {self.FAMILY} observation")
        driver, linkage = self._gripper_table()
        qpos = self.data.qpos.copy()
        qvel = np.zeros(self.model.nv)
        qpos[self._arm_q], qvel[self._arm_v] = obs[0:6], obs[6:12]
        closure = float(np.clip(obs[17], 0.0, 1.0)) * DRIVER_RANGE
        qpos[self._grip_q] = [np.interp(closure, driver, linkage[:, j]) for j in range(8)]
        qpos[self._grip_q[0]] = closure  # the closure feature is the right driver's angle
        extra = self._write_objects(qpos, obs[len(ROBOT_FEATURES):])
        self._write_sim_state(qpos, qvel, extra)

    def _gripper_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Gripper joint angles against the driver angle, from closing the gripper slowly in
        free space on a scratch copy (computed once per process and family)."""
        if self.FAMILY not in _GRIPPER_TABLES:
            scratch = mujoco.MjData(self.model)
            scratch.qpos[:] = self.data.qpos
            scratch.qpos[self._arm_q] = [-np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2,
                                         -np.pi / 2, 0.0]  # OGBench's home pose, high above
            scratch.qpos[self._grip_q] = 0.0
            arm_ctrl = scratch.qpos[self._arm_q].copy()
            mujoco.mj_forward(self.model, scratch)
            rows = []
            for command in np.linspace(0.0, 1.0, 26):
                scratch.ctrl[:6] = arm_ctrl
                scratch.ctrl[6] = 255.0 * command
                mujoco.mj_step(self.model, scratch, nstep=100)
                rows.append(scratch.qpos[self._grip_q].copy())
            table = np.array([np.zeros(8), *rows])  # all zero: the model's open reference
            order = np.argsort(table[:, 0], kind="stable")
            _GRIPPER_TABLES[self.FAMILY] = (table[order, 0], table[order])
        return _GRIPPER_TABLES[self.FAMILY]

    def _detect_fault(self, before: dict[str, int]) -> str | None:
        for name, w in _UNSTABLE.items():
            if int(self.data.warning[w].number) > before[name]:
                return (f"MuJoCo warning {name} at step {self._elapsed} (unstable simulation; "
                        f"MuJoCo reset the state)")
        if not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            return f"non-finite simulator state at step {self._elapsed}"
        reason = self._objects_out_of_bounds()
        if reason is not None:
            return f"{reason} at step {self._elapsed} (unstable contact)"
        return None

    def robot_features(self) -> np.ndarray:
        d = self.data
        yaw = quat_yaw(_mat_to_quat(d.site_xmat[self._pinch]))
        closure = np.clip(d.qpos[self._grip_q[0]] / DRIVER_RANGE, 0.0, 1.0)
        return np.concatenate([
            d.qpos[self._arm_q], d.qvel[self._arm_v], d.site_xpos[self._pinch],
            [np.cos(yaw), np.sin(yaw), closure],
        ])

    def _observe(self) -> np.ndarray:
        obs = np.concatenate([self.robot_features(), self._object_features()]).astype(np.float32)
        if self.obs_layout == "relational":
            obs = np.concatenate([obs, self.relational(obs[None])[0]])
        low, high = self.observation_space.low, self.observation_space.high
        if np.any(obs < low) or np.any(obs > high):  # only a blown-up state leaves the bounds
            obs = np.clip(obs, low, high)
        self._last_obs = obs
        return obs.copy()

    def _feature_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Loose physical bounds: joint angles +-2 pi (elbow +-pi) widened by 0.1, +-100 rad/s,
        positions within 5 m, unit ranges (widened by 0.5) for the rest (family hook)."""
        m = self.model
        lo = [m.jnt_range[m.joint(f"ur5e/{j}_joint").id, 0] - 0.1 for j in ARM_JOINTS]
        hi = [m.jnt_range[m.joint(f"ur5e/{j}_joint").id, 1] + 0.1 for j in ARM_JOINTS]
        low = [*lo, *[-100.0] * 6, -5.0, -5.0, -5.0, -1.5, -1.5, -0.5]
        high = [*hi, *[100.0] * 6, 5.0, 5.0, 5.0, 1.5, 1.5, 1.5]
        obj_low, obj_high = self._object_bounds()
        if self.obs_layout == "relational":
            rel_low, rel_high = self._relational_bounds()
            obj_low, obj_high = [*obj_low, *rel_low], [*obj_high, *rel_high]
        return (np.array([*low, *obj_low], dtype=np.float32),
                np.array([*high, *obj_high], dtype=np.float32))

    def _object_bounds(self) -> tuple[list[float], list[float]]:
        raise NotImplementedError

    def _info(self) -> dict[str, Any]:
        tracker = self._progress
        info: dict[str, Any] = {
            "tasks_completed": tracker.completed_names(0),
            "tasks_out_of_order": tracker.out_of_order_names(0),
            "num_completed": int(tracker.progress[0]),
            "subtask_done": dict(zip(self.SUBTASKS, map(bool, tracker.subtask_done[0]),
                                     strict=True)),
            "elapsed": self._elapsed,
        }
        if self._fault is not None:
            info["fault"] = self._fault
        return info

    # -- for the scripted oracles (privileged) ---------------------------------------------
    @property
    def sim(self) -> Any:
        """The OGBench simulation (its `compute_ob_info()` feeds the shipped oracles)."""
        return self._sim

    @property
    def subtask_done(self) -> np.ndarray:
        """(S,) bool completion events so far."""
        return self._progress.subtask_done[0].copy()


def _mat_to_quat(xmat: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(xmat, dtype=np.float64).reshape(-1))
    return quat


class BatchedTaskEnv(LoopedBatchEnv):
    """N envs of one family (each made by `make`) behind the batched-env protocol."""

    def __init__(
        self,
        make: Callable[[], ManipSpaceTaskEnv],
        num_envs: int,
        seed: int | None = None,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        super().__init__([make() for _ in range(num_envs)], act_dim=ACTION_DIM, seed=seed)
