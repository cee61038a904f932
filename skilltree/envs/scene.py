"""CALVIN-like tasks on OGBench's `scene` (real MuJoCo physics, shipped scripted oracles).

The scene: a UR5e arm with a 2F-85 gripper at a table with one cube, a drawer, a sliding window
and two buttons. Each button toggles a lock: the drawer button (OGBench's button 0) locks or
unlocks the drawer, the window button (button 1) the window; a locked drawer or window does
not move. A button's lamp is white when its lock is open and red when it is closed.

Observation (31 named features): the 18 robot features of `skilltree.envs.manipspace`, then
the cube (x, y, z, quaternion w, x, y, z), the drawer lock (1 = unlocked) and its button's
plunger depth (m), the window lock and its plunger depth, the drawer's slide position (m,
-0.16 open .. 0 closed) and the window's (0 closed .. 0.2 open).

Atomic subtasks (14), each a change of the privileged state (`SUBTASK_RULES`): open / close the
drawer (past -0.12 / above -0.04 m) and the window (past 0.16 / below 0.04 m), lock / unlock
each of them with its button, put the cube in the drawer, take it out of the drawer onto the
table, move the cube 10 cm forward / back / left / right (+x / -x / +y / -y, seen from the
robot) of where it started.

`Scene-CALVIN-v0` is the paper's CALVIN chain: open drawer -> "turn on the light bulb" (the
window button, unlocking the window) -> "move the slider" (open the window) -> "turn on the
LED" (the drawer button, locking the drawer), 360 steps, from `CALVIN_START` (drawer unlocked
and closed, window locked and closed; arm pose and cube position random). The locks make part
of the order physical: the window cannot move before its button is pressed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from ogbench.manipspace import lie
from ogbench.manipspace.envs.scene_env import SceneEnv

from skilltree.envs.manipspace import BatchedTaskEnv, ManipSpaceTaskEnv, quat_yaw
from skilltree.subtasks import CALVIN, CALVIN_START, SCENE_SUBTASKS  # noqa: F401 (re-exported)

SUBTASKS: tuple[str, ...] = SCENE_SUBTASKS
CALVIN_HORIZON = 360
OBJECT_FEATURES: tuple[str, ...] = (
    "cube_x", "cube_y", "cube_z", "cube_qw", "cube_qx", "cube_qy", "cube_qz",
    "drawer_unlocked", "drawer_button_depth", "window_unlocked", "window_button_depth",
    "drawer_pos", "window_pos",
)
START_KEYS = ("drawer_unlocked", "window_unlocked", "drawer_pos", "window_pos", "cube_pos",
              "cube_yaw")
"""Keys of a `start` mapping; a missing key keeps OGBench's random value."""

DRAWER_OPEN, DRAWER_CLOSED = -0.12, -0.04
WINDOW_OPEN, WINDOW_CLOSED = 0.16, 0.04
ON_TABLE_Z = 0.03
"""A cube whose centre is below this height (it rests at 0.02) is on the table."""
MOVE_DISTANCE = 0.10
TABLE = np.array([[0.28, -0.08], [0.48, 0.18]])
"""Free table area (x, y) where the oracles put the cube (clear of drawer, window, buttons)."""
WORKSPACE = np.array([[0.05, -0.55, -0.18], [0.8, 0.55, 0.55]])
"""A cube outside this box was thrown out by an unstable contact (a fault)."""
DRAWER_INSIDE = np.array([0.33, -0.24, 0.066])
"""Where the oracle puts the cube in the open drawer (OGBench's drawer centre)."""

SUBTASK_RULES: dict[str, str] = {
    "open drawer": "drawer slide < -0.12 m, not so before",
    "close drawer": "drawer slide > -0.04 m, not so before",
    "open window": "window slide > 0.16 m, not so before",
    "close window": "window slide < 0.04 m, not so before",
    "unlock drawer": "drawer lock open, closed before",
    "lock drawer": "drawer lock closed, open before",
    "unlock window": "window lock open, closed before",
    "lock window": "window lock closed, open before",
    "put cube in drawer": "cube inside the drawer box below 0.1 m, outside before",
    "take cube out of drawer": "cube on the table outside the drawer, inside before",
    "move cube forward": "cube on the table, x >= start x + 0.10 m",
    "move cube back": "cube on the table, x <= start x - 0.10 m",
    "move cube left": "cube on the table, y >= start y + 0.10 m",
    "move cube right": "cube on the table, y <= start y - 0.10 m",
}
"""Each subtask's condition in words (documentation; `SceneTaskEnv._predicates` computes it)."""


class SceneTaskEnv(ManipSpaceTaskEnv):
    """OGBench `scene` with CALVIN-like subtasks and an ordered task.

    `tasks`: any ordered list of `SUBTASKS` (() = play: no reward, never terminates).
    `start`: object states to start from (`START_KEYS`; `CALVIN_START` for the CALVIN chain);
    None keeps OGBench's randomised play start (random locks, drawer and window positions, cube
    pose). The arm pose is always random. Truncates itself at `max_episode_steps` (360).
    """

    SUBTASKS = SUBTASKS
    OBJECT_FEATURES = OBJECT_FEATURES
    DEFAULT_MAX_STEPS = CALVIN_HORIZON
    START_KEYS = START_KEYS
    FAMILY = "Scene"

    def _make_sim(self) -> SceneEnv:
        return SceneEnv(env_type="scene", ob_type="states", terminate_at_goal=False,
                        mode="data_collection", visualize_info=False)

    # -- state access ----------------------------------------------------------------------
    @property
    def _buttons(self) -> np.ndarray:
        return np.asarray(self._sim._cur_button_states, dtype=np.int64)

    def _joint_qpos(self, name: str) -> np.ndarray:
        return self.data.joint(name).qpos

    def cube_pos(self) -> np.ndarray:
        return self._joint_qpos("object_joint_0")[:3].copy()

    def cube_yaw(self) -> float:
        return float(quat_yaw(self._joint_qpos("object_joint_0")[3:]))

    def drawer_pos(self) -> float:
        return float(self._joint_qpos("drawer_slide")[0])

    def window_pos(self) -> float:
        return float(self._joint_qpos("window_slide")[0])

    def cube_in_drawer(self) -> bool:
        """OGBench's drawer box test (it moves with the drawer), below the drawer's rim."""
        pos = self.cube_pos()
        handle_y = self.data.site("drawer_handle_center").xpos[1]
        low = np.array([0.21, handle_y - 0.27, 0.0])
        high = np.array([0.45, handle_y - 0.07, 0.1])
        return bool(np.all(low <= pos) and np.all(pos <= high))

    def cube_on_table(self) -> bool:
        return bool(self.cube_pos()[2] < ON_TABLE_Z and not self.cube_in_drawer())

    def _object_features(self) -> np.ndarray:
        b = self._buttons
        return np.concatenate([
            self._joint_qpos("object_joint_0"),
            [b[0], self._joint_qpos("buttonbox_joint_0")[0],
             b[1], self._joint_qpos("buttonbox_joint_1")[0],
             self.drawer_pos(), self.window_pos()],
        ])

    def _object_bounds(self) -> tuple[list[float], list[float]]:
        low = [-5.0, -5.0, -5.0, -1.5, -1.5, -1.5, -1.5, -0.5, -0.1, -0.5, -0.1, -0.3, -0.1]
        high = [5.0, 5.0, 5.0, 1.5, 1.5, 1.5, 1.5, 1.5, 0.1, 1.5, 0.1, 0.1, 0.3]
        return low, high

    def _write_objects(self, qpos: np.ndarray, features: np.ndarray) -> dict[str, np.ndarray]:
        m = self.model
        cube = m.joint("object_joint_0").qposadr[0]
        qpos[cube : cube + 3] = features[0:3]
        qpos[cube + 3 : cube + 7] = features[3:7] / np.linalg.norm(features[3:7])
        qpos[m.joint("buttonbox_joint_0").qposadr[0]] = features[8]
        qpos[m.joint("buttonbox_joint_1").qposadr[0]] = features[10]
        qpos[m.joint("drawer_slide").qposadr[0]] = features[11]
        qpos[m.joint("window_slide").qposadr[0]] = features[12]
        buttons = (np.asarray(features[[7, 9]]) > 0.5).astype(np.int64)
        return {"button_states": buttons}

    def _sim_state_extra(self) -> dict[str, np.ndarray]:
        return {"button_states": self._buttons.copy()}

    def _write_sim_state(self, qpos: np.ndarray, qvel: np.ndarray,
                         extra: Mapping[str, np.ndarray]) -> None:
        buttons = np.asarray(extra["button_states"], dtype=np.int64).reshape(2)
        self._sim.set_state(qpos, qvel, buttons.copy())

    def _apply_start(self, start: dict[str, Any] | None) -> None:
        if not start:
            return
        qpos, qvel = self.data.qpos.copy(), np.zeros(self.model.nv)
        m = self.model
        buttons = self._buttons.copy()
        if "drawer_unlocked" in start:
            buttons[0] = int(start["drawer_unlocked"])
        if "window_unlocked" in start:
            buttons[1] = int(start["window_unlocked"])
        if "drawer_pos" in start:
            qpos[m.joint("drawer_slide").qposadr[0]] = float(start["drawer_pos"])
        if "window_pos" in start:
            qpos[m.joint("window_slide").qposadr[0]] = float(start["window_pos"])
        cube = m.joint("object_joint_0").qposadr[0]
        if "cube_pos" in start:
            qpos[cube : cube + 3] = np.asarray(start["cube_pos"], dtype=np.float64)
        if "cube_yaw" in start:
            qpos[cube + 3 : cube + 7] = lie.SO3.from_z_radians(float(start["cube_yaw"])).wxyz
        self._sim.set_state(qpos, qvel, buttons)

    def _start_refs(self) -> np.ndarray:
        return self.cube_pos()

    def _objects_out_of_bounds(self) -> str | None:
        pos = self.cube_pos()
        if np.any(pos < WORKSPACE[0]) or np.any(pos > WORKSPACE[1]):
            return f"cube thrown out of the workspace to {np.round(pos, 3).tolist()}"
        return None

    def _predicates(self) -> tuple[np.ndarray, np.ndarray]:
        drawer, window, (b0, b1) = self.drawer_pos(), self.window_pos(), self._buttons
        in_drawer, on_table = self.cube_in_drawer(), self.cube_on_table()
        moved = self.cube_pos()[:2] - self._refs[:2]
        result = {
            "open drawer": drawer < DRAWER_OPEN,
            "close drawer": drawer > DRAWER_CLOSED,
            "open window": window > WINDOW_OPEN,
            "close window": window < WINDOW_CLOSED,
            "unlock drawer": b0 == 1, "lock drawer": b0 == 0,
            "unlock window": b1 == 1, "lock window": b1 == 0,
            "put cube in drawer": in_drawer,
            "take cube out of drawer": on_table,
            "move cube forward": on_table and moved[0] >= MOVE_DISTANCE,
            "move cube back": on_table and moved[0] <= -MOVE_DISTANCE,
            "move cube left": on_table and moved[1] >= MOVE_DISTANCE,
            "move cube right": on_table and moved[1] <= -MOVE_DISTANCE,
        }
        before = {name: not value for name, value in result.items()}
        before["take cube out of drawer"] = in_drawer
        for name in SUBTASKS[10:]:  # moves compare to the start position, not to a before
            before[name] = True
        return (np.array([result[n] for n in SUBTASKS]), np.array([before[n] for n in SUBTASKS]))

    # -- oracle targets (privileged; used by the play generator) ---------------------------
    def feasible_subtasks(self) -> list[str]:
        """Subtasks the shipped oracles can do from the current state."""
        b0, b1 = self._buttons
        drawer, window = self.drawer_pos(), self.window_pos()
        out = ["unlock drawer" if b0 == 0 else "lock drawer",
               "unlock window" if b1 == 0 else "lock window"]
        if b0 == 1 and drawer > DRAWER_OPEN + 0.01:
            out.append("open drawer")
        if b0 == 1 and drawer < DRAWER_CLOSED - 0.01:
            out.append("close drawer")
        if b1 == 1 and window < WINDOW_OPEN - 0.01:
            out.append("open window")
        if b1 == 1 and window > WINDOW_CLOSED + 0.01:
            out.append("close window")
        drawer_open = drawer < DRAWER_OPEN - 0.02
        if self.cube_in_drawer():
            if drawer_open:
                out.append("take cube out of drawer")
            return out
        if not self.cube_on_table():
            return out
        if drawer_open:
            out.append("put cube in drawer")
        for name in SUBTASKS[10:]:
            if self._move_target(name) is not None:
                out.append(name)
        return out

    def _move_target(self, name: str, rng: np.random.Generator | None = None):
        """Target (x, y) for a move subtask 0.12-0.15 m from the start along its axis (within
        the free table), or None when the table has no room for 0.12 m."""
        axis, sign = {"move cube forward": (0, 1), "move cube back": (0, -1),
                      "move cube left": (1, 1), "move cube right": (1, -1)}[name]
        room = TABLE[1, axis] - self._refs[axis] if sign > 0 else self._refs[axis] - TABLE[0, axis]
        longest = min(0.15, float(room))
        if longest < 0.12:
            return None
        target = self.cube_pos()[:2].copy()
        distance = 0.12 if rng is None else float(rng.uniform(0.12, longest))
        target[axis] = self._refs[axis] + sign * distance
        target[1 - axis] = np.clip(target[1 - axis], TABLE[0, 1 - axis], TABLE[1, 1 - axis])
        return target

    def oracle_target(self, name: str, rng: np.random.Generator) -> tuple[str, dict[str, Any]]:
        """(oracle kind, the `privileged/target_*` info keys it reads) for subtask `name`."""
        yaw = self.cube_yaw()
        if name in ("unlock drawer", "lock drawer", "unlock window", "lock window"):
            button = 0 if "drawer" in name else 1
            return "button", {
                "privileged/target_button": button,
                "privileged/target_button_state": 1 - int(self._buttons[button]),
                "privileged/target_button_top_pos":
                    self.data.site(f"btntop_{button}").xpos.copy(),
            }
        if name in ("open drawer", "close drawer", "open window", "close window"):
            part = "drawer" if "drawer" in name else "window"
            goal = {"open drawer": -0.16, "close drawer": 0.0, "open window": 0.2,
                    "close window": 0.0}[name]
            joint = self.model.joint(f"{part}_slide").id
            now = self.drawer_pos() if part == "drawer" else self.window_pos()
            handle = self.data.site(f"{part}_handle_center").xpos.copy()
            target = handle + (goal - now) * self.data.xaxis[joint]
            return part, {f"privileged/target_{part}_handle_pos": target}
        if name == "put cube in drawer":
            target = DRAWER_INSIDE + np.array([*rng.uniform(-0.005, 0.005, 2), 0.0])
        elif name == "take cube out of drawer":
            target = np.array([*rng.uniform(TABLE[0], TABLE[1]), 0.02])
        else:
            target = np.array([*self._move_target(name, rng), 0.02])
        return "cube", {
            "privileged/target_block": 0,
            "privileged/target_block_pos": target,
            "privileged/target_block_yaw": np.array([yaw]),
        }


SUBTASK_STARTS: dict[str, dict[str, Any]] = {
    "open drawer": {"drawer_unlocked": 1, "drawer_pos": 0.0},
    "close drawer": {"drawer_unlocked": 1, "drawer_pos": -0.16},
    "open window": {"window_unlocked": 1, "window_pos": 0.0},
    "close window": {"window_unlocked": 1, "window_pos": 0.2},
    "unlock drawer": {"drawer_unlocked": 0},
    "lock drawer": {"drawer_unlocked": 1},
    "unlock window": {"window_unlocked": 0},
    "lock window": {"window_unlocked": 1},
    "put cube in drawer": {"drawer_pos": -0.16, "cube_pos": [0.38, 0.05, 0.02]},
    "take cube out of drawer": {"drawer_pos": -0.16, "cube_pos": list(DRAWER_INSIDE)},
    "move cube forward": {"cube_pos": [0.30, 0.05, 0.02]},
    "move cube back": {"cube_pos": [0.45, 0.05, 0.02]},
    "move cube left": {"cube_pos": [0.38, -0.02, 0.02]},
    "move cube right": {"cube_pos": [0.38, 0.15, 0.02]},
}
"""A start from which each subtask is feasible (for checking the oracles one subtask at a
time); unspecified objects keep the random play start."""


class BatchedSceneEnv(BatchedTaskEnv):
    """N `SceneTaskEnv`s behind the batched-env protocol (see `BatchedTaskEnv`).

    `start` defaults to `CALVIN_START` for a task and to the random play start for `tasks=()`
    (the closed-loop check replays play data on the play env)."""

    def __init__(self, num_envs: int, tasks: Sequence[str] = CALVIN,
                 max_episode_steps: int = CALVIN_HORIZON, seed: int | None = None,
                 start: Mapping[str, Any] | None | Literal["auto"] = "auto"):
        tasks = tuple(tasks)
        if start == "auto":
            start = CALVIN_START if tasks else None
        super().__init__(
            lambda: SceneTaskEnv(tasks, max_episode_steps=max_episode_steps, start=start),
            num_envs, seed,
        )


def register_scene_envs() -> None:
    """Register `Scene-v0` (kwargs `tasks`, `start`; default play) and `Scene-CALVIN-v0`.

    Idempotent; `import skilltree` already does this when ogbench is installed.
    """
    from skilltree.envs import SCENE_IDS, register_ids

    register_ids(SCENE_IDS, "skilltree.envs.scene:SceneTaskEnv")
