"""Franka Kitchen (gymnasium-robotics `FrankaKitchen-v1`) with the paper's ordered tasks.

FrankaKitchen rewards every completed subtask in any order; SkillTree's benchmark tasks are
ordered (MKBL: microwave, kettle, bottom burner, light switch; MLSH: microwave, light switch,
slide cabinet, hinge cabinet): +1 only for the next subtask in order, the episode ends when all are
done or at 280 steps. This module wraps the MuJoCo simulation of FrankaKitchen-v1 into a Gymnasium
env with that reward, a flat float32 observation with named features (or the paper's 60-dim D4RL
layout, see `layout`), copies of every observation (FrankaKitchen's share memory between calls),
and simulator faults (NaN state, MuJoCo instability warnings) turned into a truncated episode with
`info["fault"]` instead of an exception in the middle of a long run.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv as _RoboticsKitchen

from skilltree.envs.kitchen.layout import (
    D4RL_FEATURES,
    NAMED_FEATURES,
    OBS_LAYOUTS,
    SUBTASKS,
    feature_bounds,
    goal_vector,
    subtask_conditions,
)
from skilltree.envs.sim_state import generator_words, restore_generator_words, snapshot_qpos_qvel
from skilltree.envs.tasks import OrderedTaskTracker

logger = logging.getLogger(__name__)

_UNSTABLE = {
    "BADQPOS": mujoco.mjtWarning.mjWARN_BADQPOS,
    "BADQVEL": mujoco.mjtWarning.mjWARN_BADQVEL,
    "BADQACC": mujoco.mjtWarning.mjWARN_BADQACC,
}
"""MuJoCo warnings that mean the state blew up (MuJoCo then silently resets the data)."""


class FrankaKitchenEnv(gymnasium.Env):
    """FrankaKitchen-v1 with an ordered task, a flat float32 observation and fault handling.

    `tasks` is any ordered list of the seven subtasks; () is play mode (reward always 0, never
    terminates). Actions are FrankaKitchen's: 9 joint velocities in [-1, 1] (2 rad/s at 1; the
    servo target is re-based every step on the observed joint positions, see `servo_base`).
    The env truncates itself at `max_episode_steps` (register without a TimeLimit).
    """

    metadata = {"render_modes": ["rgb_array", "depth_array", "human"], "render_fps": 12}

    def __init__(
        self,
        tasks: Sequence[str] = (),
        obs_layout: str = "named",
        max_episode_steps: int = 280,
        robot_noise_ratio: float = 0.01,
        object_noise_ratio: float = 0.0005,
        render_mode: str | None = None,
    ):
        if obs_layout not in OBS_LAYOUTS:
            raise ValueError(f"unknown obs_layout '{obs_layout}'; valid: {', '.join(OBS_LAYOUTS)}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.tasks = tuple(str(t) for t in tasks)
        self._progress = OrderedTaskTracker(SUBTASKS, self.tasks, num_envs=1)
        self.subtasks = SUBTASKS
        self.obs_layout = obs_layout
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = render_mode
        self.feature_names = NAMED_FEATURES if obs_layout == "named" else D4RL_FEATURES
        # Inner env with no task: its any-order reward and termination are ignored here.
        self._sim = _RoboticsKitchen(
            tasks_to_complete=[],
            terminate_on_tasks_completed=False,
            object_noise_ratio=object_noise_ratio,
            robot_noise_ratio=robot_noise_ratio,
            render_mode=render_mode,
        )
        self._goal = goal_vector(self.tasks)
        dim = len(self.feature_names)
        low, high = feature_bounds(self.model, obs_layout)
        self.observation_space = spaces.Box(low, high, shape=(dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(9,), dtype=np.float32)
        self._elapsed = 0
        self._fault: str | None = None
        self._last_obs = np.zeros(dim, dtype=np.float32)

    # -- MuJoCo access for scripted experts (privileged state) -----------------------------
    @property
    def model(self) -> mujoco.MjModel:
        return self._sim.model

    @property
    def data(self) -> mujoco.MjData:
        return self._sim.data

    @property
    def servo_base(self) -> np.ndarray:
        """(9,) the observed (noisy) robot qpos that the next action's velocity is added to:
        the position servo target is `servo_base + 2 * action * 0.08`."""
        return self._sim.robot_env._last_robot_qpos.copy()

    @property
    def initial_qpos(self) -> np.ndarray:
        """(30,) the simulator state every reset starts from."""
        return np.asarray(self._sim.robot_env.init_qpos, dtype=np.float64).copy()

    @property
    def dt(self) -> float:
        return float(self._sim.robot_env.dt)

    @property
    def elapsed(self) -> int:
        return self._elapsed

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset to FrankaKitchen's fixed start (only observation noise is seeded).

        `options={"state": s}` starts from a `get_state()` snapshot instead,
        `options={"observation": obs}` from the state an observation describes.
        """
        super().reset(seed=seed)
        raw, _ = self._sim.reset(seed=seed)
        self._elapsed = 0
        self._fault = None
        options = options or {}
        if "state" in options:
            self._write_state(options["state"])
            raw = self._sim_observation()
            self._restore_noise(options["state"])
        elif "observation" in options:
            raw = self._write_observation(options["observation"])
        self._progress.reset()
        obs = self._observe(raw["observation"])
        return obs, self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (9,):
            raise ValueError(f"Kitchen actions have 9 values, got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"non-finite Kitchen action {action.tolist()}")
        if self._fault is not None:  # the state is invalid: keep reporting the fault
            return self._last_obs.copy(), 0.0, False, True, self._info()
        before = {k: int(self.data.warning[w].number) for k, w in _UNSTABLE.items()}
        self._elapsed += 1
        try:
            raw, _, _, _, _ = self._sim.step(action)
        except mujoco.FatalError as err:
            self._fault = f"MuJoCo error at step {self._elapsed}: {err}"
        else:
            self._fault = self._detect_fault(before, raw["observation"])
        if self._fault is not None:
            logger.warning("Kitchen episode truncated by a simulator fault: %s", self._fault)
            return self._last_obs.copy(), 0.0, False, True, self._info()
        reward, _ = self._progress.update(subtask_conditions(self.data.qpos)[None])
        terminated = bool(self._progress.all_done[0])
        truncated = self._elapsed >= self.max_episode_steps and not terminated
        obs = self._observe(raw["observation"])
        return obs, float(reward[0]), terminated, truncated, self._info()

    def render(self):
        return self._sim.render()

    def close(self) -> None:
        self._sim.close()

    # -- state snapshots ---------------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray]:
        """Everything the dynamics depend on: qpos (30), qvel (29), the servo base (9), the
        solver's warm start (29, for bit-exact replays), the observation-noise generator (the
        servo re-bases on noisy observations), the step count and the task progress."""
        return {
            "qpos": self.data.qpos.copy(),
            "qvel": self.data.qvel.copy(),
            "qacc_warmstart": self.data.qacc_warmstart.copy(),
            "servo_base": self.servo_base,
            "noise_rng": generator_words(self._sim.robot_env.np_random),
            "elapsed": np.array(self._elapsed, dtype=np.int64),
            **{f"progress_{k}": v for k, v in self._progress.get_state().items()},
        }

    def set_state(self, state: dict[str, np.ndarray]) -> np.ndarray:
        """Restore a `get_state()` snapshot (mid-episode); return an observation of that state
        (freshly noised; the draws after it are the snapshot's)."""
        self._write_state(state)
        if "elapsed" in state:
            self._elapsed = int(state["elapsed"])
        progress = {k[len("progress_"):]: v for k, v in state.items() if k.startswith("progress_")}
        if progress:
            self._progress.set_state(progress)
        self._fault = None
        obs = self._observe(self._sim_observation()["observation"])
        self._restore_noise(state)
        return obs

    def reset_to_observation(self, obs: np.ndarray, seed: int | None = None) -> np.ndarray:
        """Reset to the state an observation of this env's layout describes; return its obs.

        Positions come from the observation (robot and objects), robot velocities too in the
        named layout; object velocities are zero. Observations carry FrankaKitchen's small noise
        (~1e-3 rad on the robot), so the state matches the recorded one to that precision.
        ``seed`` seeds that noise (unseeded, FrankaKitchen draws it from fresh OS entropy).
        """
        obs_new, _ = self.reset(seed=seed, options={"observation": obs})
        return obs_new

    # -- internals ---------------------------------------------------------------------------
    def _write_state(self, state: dict[str, np.ndarray]) -> None:
        qpos, qvel = snapshot_qpos_qvel(state, self.model, "Kitchen")
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        if "qacc_warmstart" in state:
            self.data.qacc_warmstart[:] = np.asarray(state["qacc_warmstart"], dtype=np.float64)
        base = state.get("servo_base", qpos[:9])
        self._sim.robot_env._last_robot_qpos = np.asarray(base, dtype=np.float64).copy()

    def _restore_noise(self, state: dict[str, np.ndarray]) -> None:
        """Rewind the noise generator to the snapshot's (after observing the restored state,
        whose fresh noise must not shift the draws that follow)."""
        if "noise_rng" in state:
            restore_generator_words(self._sim.robot_env.np_random, state["noise_rng"])

    def _write_observation(self, obs: np.ndarray) -> dict[str, Any]:
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        if obs.shape != self.observation_space.shape:
            raise ValueError(
                f"expected a {self.obs_layout} observation of shape "
                f"{self.observation_space.shape}, got {obs.shape}"
            )
        qpos = self.data.qpos.copy()
        qvel = np.zeros(self.model.nv)
        if self.obs_layout == "named":
            qpos[:9], qvel[:9], qpos[9:] = obs[:9], obs[9:18], obs[18:39]
        else:
            qpos[:9], qpos[9:] = obs[:9], obs[9:30]
        qpos[26:30] /= np.linalg.norm(qpos[26:30])  # the kettle quaternion carries noise
        self._write_state({"qpos": qpos, "qvel": qvel, "servo_base": obs[:9]})
        return self._sim_observation()

    def _sim_observation(self) -> dict[str, Any]:
        """FrankaKitchen's observation of the current state (fresh noise, servo base kept)."""
        base = self._sim.robot_env._last_robot_qpos.copy()
        raw = self._sim._get_obs(self._sim.robot_env._get_obs())
        self._sim.robot_env._last_robot_qpos = base
        return raw

    def _detect_fault(self, before: dict[str, int], raw: np.ndarray) -> str | None:
        for name, w in _UNSTABLE.items():
            if int(self.data.warning[w].number) > before[name]:
                return (
                    f"MuJoCo warning {name} at step {self._elapsed} (unstable simulation; "
                    f"MuJoCo reset the state)"
                )
        if not (
            np.all(np.isfinite(self.data.qpos))
            and np.all(np.isfinite(self.data.qvel))
            and np.all(np.isfinite(raw))
        ):
            return f"non-finite simulator state at step {self._elapsed}"
        return None

    def _observe(self, raw: np.ndarray) -> np.ndarray:
        if self.obs_layout == "named":
            obs = np.asarray(raw[:39], dtype=np.float32).copy()
        else:
            obs = np.concatenate([raw[:9], raw[18:39], self._goal]).astype(np.float32)
        self._last_obs = obs
        return obs.copy()

    def _info(self) -> dict[str, Any]:
        tracker = self._progress
        info: dict[str, Any] = {
            "tasks_completed": tracker.completed_names(0),
            "tasks_out_of_order": tracker.out_of_order_names(0),
            "num_completed": int(tracker.progress[0]),
            "subtask_done": dict(zip(SUBTASKS, map(bool, tracker.subtask_done[0]), strict=True)),
            "elapsed": self._elapsed,
        }
        if self._fault is not None:
            info["fault"] = self._fault
        return info


def register_kitchen_envs() -> None:
    """Register `Kitchen-v0` (kwarg `tasks`, default play), `Kitchen-MKBL-v0`, `Kitchen-MLSH-v0`.

    Idempotent; `import skilltree` already does this when gymnasium-robotics is installed. No
    TimeLimit is added: the env truncates itself at `max_episode_steps` (280).
    """
    from skilltree.envs import KITCHEN_IDS, register_ids

    register_ids(KITCHEN_IDS, "skilltree.envs.kitchen:FrankaKitchenEnv")
