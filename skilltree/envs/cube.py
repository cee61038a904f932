"""Office-like tasks on OGBench's `cube` scene (real MuJoCo physics, shipped scripted oracles).

The paper's Office task (a WidowX arm puts several objects, each into its container, in
order) rebuilt with OGBench's three-cube scene: a UR5e arm with a 2F-85 gripper, cubes A (red),
B (blue) and C (orange), and three containers A, B, C: square pads of the cubes' colours marked
on the far edge of the table, at fixed places (as Office's trays), so the observation needs no
container features. Cubes start at random places and yaws in the near part of the table
(`START_REGION`, at least 7 cm apart), never in a container.

Observation (39 named features): the 18 robot features of `skilltree.envs.manipspace`, then for
each cube x, y, z and its quaternion w, x, y, z. With `obs_layout="relational"` 63 more follow
(`RELATIONAL_FEATURES`): per cube its offset from the effector and its yaw relative to the
gripper's, per cube and container, and per pair of cubes, the offset to that target; a
policy no longer has to compute the geometry a subtask acts on from absolute poses.

Atomic subtasks (18), each a change of the privileged state: put cube X in container K (9: the
cube rests on the table with its centre within 3 cm of the pad's centre, and was not in that
container before), take cube X out (3: the cube rests on the table clear of every pad, after
being in one), stack cube X on cube Y (6: X centred within 2 cm above Y, one cube height up,
and not so before).

`Cube-Office-v0` is the paper's chain: cube A into container A, then B into B, then C into C,
350 steps; putting a cube into its container before its turn is recorded as out of order and
never rewarded.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from ogbench.manipspace import lie
from ogbench.manipspace.envs.cube_env import CubeEnv

from skilltree.envs.manipspace import (
    ROBOT_FEATURES,
    BatchedTaskEnv,
    ManipSpaceTaskEnv,
    ObsLayout,
    quat_yaw,
)
from skilltree.errors import SkillTreeError
from skilltree.subtasks import CUBE_SUBTASKS, CUBES, OFFICE

CONTAINERS: dict[str, tuple[float, float]] = {"A": (0.53, -0.15), "B": (0.53, 0.0),
                                             "C": (0.53, 0.15)}
"""Container pad centres (x, y) on the table."""
PAD_HALF = 0.035
IN_CONTAINER = 0.03
"""A cube whose centre is within this (Chebyshev) distance of a pad's centre is in it."""
CLEAR_OF_PADS = 0.05
ON_TABLE_Z = 0.03
START_REGION = np.array([[0.30, -0.25], [0.44, 0.25]])
MIN_SEPARATION = 0.07
WORKSPACE = np.array([[0.05, -0.55, -0.18], [0.8, 0.55, 0.55]])
OFFICE_HORIZON = 350
_PAD_RGBA = {"A": (0.96, 0.26, 0.33, 0.5), "B": (0.35, 0.55, 0.91, 0.5),
             "C": (1.0, 0.69, 0.21, 0.5)}

PUT: tuple[str, ...] = CUBE_SUBTASKS[:9]
TAKE: tuple[str, ...] = CUBE_SUBTASKS[9:12]
STACK: tuple[str, ...] = CUBE_SUBTASKS[12:]
SUBTASKS: tuple[str, ...] = CUBE_SUBTASKS
OBJECT_FEATURES: tuple[str, ...] = tuple(
    f"cube_{x.lower()}_{f}" for x in CUBES for f in ("x", "y", "z", "qw", "qx", "qy", "qz")
)
START_KEYS = ("cube_positions", "cube_yaws")
CUBE_HEIGHT = 0.04
"""A stacked cube's centre is this far above the one below."""
_AXES = ("x", "y", "z")
_PAIRS: tuple[tuple[int, int], ...] = tuple((i, j) for i in range(3) for j in range(3) if i != j)
RELATIONAL_FEATURES: tuple[str, ...] = (
    *(f"cube_{x.lower()}_from_effector_{a}" for x in CUBES for a in _AXES),
    *(f"cube_{x.lower()}_turn{f}" for x in CUBES for f in ("_cos4", "_sin4", "")),
    *(f"container_{k.lower()}_from_cube_{x.lower()}_{a}" for x in CUBES for k in CUBES
      for a in _AXES),
    *(f"above_cube_{CUBES[j].lower()}_from_cube_{CUBES[i].lower()}_{a}" for i, j in _PAIRS
      for a in _AXES),
)
"""Names of `relational_features`: per cube its offset from the effector and its yaw relative
to the gripper's (cos / sin of 4x, and folded into [-45, 45) degrees, the grasp's symmetry);
per cube and container the container's centre minus the cube; per ordered pair of cubes the
spot one cube height above the second minus the first."""


def relational_features(obs: np.ndarray) -> np.ndarray:
    """(T, 63) `RELATIONAL_FEATURES` of (T, 39) Office-like observations: the geometry each
    subtask acts on (which cube, relative to the gripper and to its target), which the
    absolute features leave a policy to compute, quaternion yaws included."""
    obs = np.asarray(obs, dtype=np.float64)
    eff_at = ROBOT_FEATURES.index("effector_x")
    eff = obs[:, eff_at:eff_at + 3]
    eff_yaw = np.arctan2(obs[:, ROBOT_FEATURES.index("effector_yaw_sin")],
                         obs[:, ROBOT_FEATURES.index("effector_yaw_cos")])
    base = len(ROBOT_FEATURES)
    cubes = np.stack([obs[:, base + 7 * i:base + 7 * i + 3] for i in range(3)], axis=1)
    turn = np.stack([quat_yaw(obs[:, base + 7 * i + 3:base + 7 * i + 7]) for i in range(3)],
                    axis=1) - eff_yaw[:, None]
    pads = np.array([[*CONTAINERS[k], 0.02] for k in CUBES])
    above = cubes + np.array([0.0, 0.0, CUBE_HEIGHT])
    return np.concatenate([
        (cubes - eff[:, None]).reshape(len(obs), -1),
        np.stack([np.cos(4 * turn), np.sin(4 * turn),
                  (turn + np.pi / 4) % (np.pi / 2) - np.pi / 4], axis=2).reshape(len(obs), -1),
        (pads[None, None] - cubes[:, :, None]).reshape(len(obs), -1),
        np.concatenate([above[:, j] - cubes[:, i] for i, j in _PAIRS], axis=1),
    ], axis=1).astype(np.float32)


class _OfficeCubeSim(CubeEnv):
    """OGBench's three-cube scene with the container pads drawn on the table."""

    def add_objects(self, arena_mjcf):
        super().add_objects(arena_mjcf)
        for name, (x, y) in CONTAINERS.items():
            arena_mjcf.worldbody.add(
                "geom", name=f"container_{name}", type="box", size=[PAD_HALF, PAD_HALF, 0.001],
                pos=[x, y, 0.001], rgba=_PAD_RGBA[name], contype=0, conaffinity=0,
            )


class CubeTaskEnv(ManipSpaceTaskEnv):
    """OGBench `cube` (three cubes) with containers, Office-like subtasks and an ordered task.

    `tasks`: any ordered list of `SUBTASKS` (() = play: no reward, never terminates).
    `start`: fixed `cube_positions` (3 x 3) and/or `cube_yaws` (3); None draws them. The arm
    pose is always random. Truncates itself at `max_episode_steps` (350).
    """

    SUBTASKS = SUBTASKS
    OBJECT_FEATURES = OBJECT_FEATURES
    DEFAULT_MAX_STEPS = OFFICE_HORIZON
    START_KEYS = START_KEYS
    FAMILY = "Cube"
    RELATIONAL_FEATURES = RELATIONAL_FEATURES

    def _make_sim(self) -> CubeEnv:
        return _OfficeCubeSim(env_type="triple", ob_type="states", terminate_at_goal=False,
                              mode="data_collection", visualize_info=False)

    def _validate_start(self, start: Mapping[str, Any] | None) -> dict[str, Any] | None:
        start = super()._validate_start(start)
        if start is None:
            return None
        if "cube_positions" in start and np.shape(start["cube_positions"]) != (3, 3):
            raise SkillTreeError("Cube start: cube_positions must be 3 rows of x, y, z")
        if "cube_yaws" in start and np.shape(start["cube_yaws"]) != (3,):
            raise SkillTreeError("Cube start: cube_yaws must be 3 angles")
        return start

    # -- state access ----------------------------------------------------------------------
    def _adr(self, i: int) -> int:
        return int(self.model.joint(f"object_joint_{i}").qposadr[0])

    def cube_positions(self) -> np.ndarray:
        """(3, 3) cube centres."""
        return np.stack([self.data.qpos[self._adr(i) : self._adr(i) + 3] for i in range(3)])

    def cube_yaws(self) -> np.ndarray:
        return np.array([quat_yaw(self.data.qpos[self._adr(i) + 3 : self._adr(i) + 7])
                         for i in range(3)])

    def _relations(self) -> dict[str, np.ndarray]:
        pos = self.cube_positions()
        pads = np.array(list(CONTAINERS.values()))
        pad_dist = np.abs(pos[:, None, :2] - pads[None]).max(axis=2)  # (cube, container)
        on_table = pos[:, 2] < ON_TABLE_Z
        xy = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=2)
        dz = pos[:, None, 2] - pos[None, :, 2]
        return {
            "in": (pad_dist < IN_CONTAINER) & on_table[:, None],
            "clear": on_table & (pad_dist.min(axis=1) > CLEAR_OF_PADS),
            "stacked": (xy < 0.02) & (dz > 0.03) & (dz < 0.05),  # [x, y]: x on y
            "top": ~np.any((xy < 0.03) & (dz < -0.02), axis=1),
            "pad_taken": np.any(pad_dist < CLEAR_OF_PADS, axis=0),
            "on_table": on_table,
        }

    def _object_features(self) -> np.ndarray:
        return np.concatenate([self.data.qpos[self._adr(i) : self._adr(i) + 7] for i in range(3)])

    def _object_bounds(self) -> tuple[list[float], list[float]]:
        return ([-5.0] * 3 + [-1.5] * 4) * 3, ([5.0] * 3 + [1.5] * 4) * 3

    def relational(self, absolute: np.ndarray) -> np.ndarray:
        return relational_features(absolute)

    def _relational_bounds(self) -> tuple[list[float], list[float]]:
        # offsets between points within 5 m of the origin; the folded turn within 45 degrees
        low = [-10.0] * 9 + [-1.5, -1.5, -1.0] * 3 + [-10.0] * 45
        return low, [-v for v in low]

    def _write_objects(self, qpos: np.ndarray, features: np.ndarray) -> dict[str, np.ndarray]:
        for i in range(3):
            cube, adr = features[7 * i : 7 * i + 7], self._adr(i)
            qpos[adr : adr + 3] = cube[:3]
            qpos[adr + 3 : adr + 7] = cube[3:] / np.linalg.norm(cube[3:])
        return {}

    def _apply_start(self, start: dict[str, Any] | None) -> None:
        start = start or {}
        rng = self.np_random
        if "cube_positions" in start:
            positions = np.asarray(start["cube_positions"], dtype=np.float64)
        else:
            positions = np.zeros((3, 3))
            for i in range(3):
                for _ in range(1000):  # rejection sampling; the region fits 3 cubes easily
                    xy = rng.uniform(START_REGION[0], START_REGION[1])
                    if all(np.linalg.norm(xy - positions[j, :2]) >= MIN_SEPARATION
                           for j in range(i)):
                        break
                positions[i] = [*xy, 0.02]
        yaws = (np.asarray(start["cube_yaws"], dtype=np.float64) if "cube_yaws" in start
                else rng.uniform(0.0, 2 * np.pi, 3))
        qpos = self.data.qpos.copy()
        for i in range(3):
            qpos[self._adr(i) : self._adr(i) + 3] = positions[i]
            qpos[self._adr(i) + 3 : self._adr(i) + 7] = lie.SO3.from_z_radians(yaws[i]).wxyz
        self._sim.set_state(qpos, np.zeros(self.model.nv))

    def _objects_out_of_bounds(self) -> str | None:
        for name, pos in zip(CUBES, self.cube_positions(), strict=True):
            if np.any(pos < WORKSPACE[0]) or np.any(pos > WORKSPACE[1]):
                return f"cube {name} thrown out of the workspace to {np.round(pos, 3).tolist()}"
        return None

    def _predicates(self) -> tuple[np.ndarray, np.ndarray]:
        rel = self._relations()
        in_any = rel["in"].any(axis=1)
        pairs = [(i, j) for i in range(3) for j in range(3) if i != j]
        result = np.concatenate([
            rel["in"].reshape(-1), rel["clear"], [rel["stacked"][i, j] for i, j in pairs],
        ])
        before = np.concatenate([
            ~rel["in"].reshape(-1), in_any, [not rel["stacked"][i, j] for i, j in pairs],
        ])
        return result.astype(bool), before.astype(bool)

    # -- oracle targets (privileged; used by the play generator) ---------------------------
    def feasible_subtasks(self) -> list[str]:
        """Subtasks the shipped cube oracle can do from the current state."""
        rel = self._relations()
        out = []
        for i, x in enumerate(CUBES):
            if not rel["top"][i]:
                continue
            for k, name in enumerate(CUBES):
                if not rel["pad_taken"][k] and not rel["in"][i, k]:
                    out.append(f"put cube {x} in container {name}")
            if rel["in"][i].any():
                out.append(f"take cube {x} out")
            for j, y in enumerate(CUBES):
                if j != i and rel["top"][j] and rel["on_table"][j] and not rel["stacked"][i, j]:
                    out.append(f"stack cube {x} on cube {y}")
        return out

    def oracle_target(self, name: str, rng: np.random.Generator) -> tuple[str, dict[str, Any]]:
        """(oracle kind, the `privileged/target_*` info keys it reads) for subtask `name`."""
        words = name.split()
        cube = CUBES.index(words[2])
        pos, yaws = self.cube_positions(), self.cube_yaws()
        yaw = float(rng.uniform(0.0, 2 * np.pi))
        if name in PUT:
            target = np.array([*CONTAINERS[words[-1]], 0.02])
            target[:2] += rng.uniform(-0.005, 0.005, 2)
        elif name in TAKE:
            target = self._free_spot(rng, pos, cube)
        elif name in STACK:
            other = CUBES.index(words[-1])
            target, yaw = pos[other] + np.array([0.0, 0.0, CUBE_HEIGHT]), float(yaws[other])
        else:
            raise SkillTreeError(f"unknown Cube subtask {name!r}")
        return "cube", {
            "privileged/target_block": cube,
            "privileged/target_block_pos": target,
            "privileged/target_block_yaw": np.array([yaw]),
        }

    def _free_spot(self, rng: np.random.Generator, pos: np.ndarray, cube: int) -> np.ndarray:
        """A random table spot in the start region, as far from the other cubes as 50 draws
        give (at least MIN_SEPARATION when one of them is)."""
        others = np.delete(pos[:, :2], cube, axis=0)
        best, best_gap = None, -1.0
        for _ in range(50):
            xy = rng.uniform(START_REGION[0], START_REGION[1])
            gap = float(np.linalg.norm(others - xy, axis=1).min())
            if gap > best_gap:
                best, best_gap = xy, gap
            if gap >= MIN_SEPARATION:
                break
        return np.array([*best, 0.02])


def subtask_start(name: str) -> dict[str, Any]:
    """A start from which subtask `name` is feasible (for checking the oracle one subtask at a
    time): the cubes in a row in front of the containers, the cube to take out in the next
    cube's container."""
    positions = [[0.34, -0.15, 0.02], [0.34, 0.0, 0.02], [0.34, 0.15, 0.02]]
    if name in TAKE:
        cube = CUBES.index(name.split()[2])
        positions[cube] = [*CONTAINERS[CUBES[(cube + 1) % 3]], 0.02]
    return {"cube_positions": positions}


class BatchedCubeEnv(BatchedTaskEnv):
    """N `CubeTaskEnv`s behind the batched-env protocol (see `BatchedTaskEnv`)."""

    def __init__(self, num_envs: int, tasks: Sequence[str] = OFFICE,
                 max_episode_steps: int = OFFICE_HORIZON, seed: int | None = None,
                 start: Mapping[str, Any] | None = None, obs_layout: ObsLayout = "absolute"):
        tasks = tuple(tasks)
        super().__init__(
            lambda: CubeTaskEnv(tasks, max_episode_steps=max_episode_steps, start=start,
                                obs_layout=obs_layout),
            num_envs, seed,
        )


def register_cube_envs() -> None:
    """Register `Cube-v0` (kwarg `tasks`; default play) and `Cube-Office-v0`.

    Idempotent; `import skilltree` already does this when ogbench is installed.
    """
    from skilltree.envs import CUBE_IDS, register_ids

    register_ids(CUBE_IDS, "skilltree.envs.cube:CubeTaskEnv")
