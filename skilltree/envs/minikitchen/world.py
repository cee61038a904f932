"""MiniKitchen's world: its layout, its rules and their geometry, shared by the simulator
(`batched`), the picture (`render`) and the scripted experts (`expert`).

World (top-down, workspace [0, 1]^2, y up). A point gripper with velocity control and inertia::

    a = clip(action, -1, 1);  v <- v + K (a[:2] VMAX - v);  p <- clip(p + v, 0, 1)
    g <- g + GRIP_RATE (1[a[2] > 0] - g);  the grip is "closed" when g > 0.5 (2 steps to close)

Seven appliances with Kitchen's names. Every grasped handle is a point; grasping is sticky:
whenever the grip is closed, nothing is held, and an unblocked handle lies within GRASP_RADIUS of
the gripper, the nearest one is grasped and the gripper snaps onto it (velocity zeroed). Opening the
grip releases. While held, the handle follows the gripper's intended position projected onto the
appliance's path (an arc about a pivot, or a straight track, clamped at the joint limits) and the
gripper is pulled onto the handle, so a held handle and the gripper coincide. Because of this, what
is held is a function of the observation (`holding_from_observation`), and the observation is the
full physical state.

- microwave: door handle on an arc of radius 0.22 about the hinge (0.05, 0.80), closed at angle 0
  (handle (0.27, 0.80)), opening clockwise (toward -y) up to 1.5 rad; done: angle > 0.8.
- kettle: carried (it follows the gripper while held); done: released within 0.05 of the goal
  spot (0.62, 0.58). It starts near (0.45, 0.33), on the bottom burner.
- bottom burner / top burner: knob handles on a small arm (radius 0.05) about the knob centres
  (0.45, 0.30) / (0.62, 0.30), pointing -y at angle 0, twisted counter-clockwise up to 2.0 rad;
  done: angle > 1.2.
- light switch: a lever knob at (0.42 - pos, 0.60) that is pushed by a closed gripper (a fist),
  never grasped; an open gripper's fingers pass around it. A closed, free gripper (or one carrying
  the kettle) within 0.03 of the lever's y that crosses x = knob + 0.02 coming from the +x side
  pushes it toward -x (pos up to 0.15); one crossing x = knob - 0.02 from the -x side pushes it
  back; at a travel limit the lever stops the gripper in x. Done: pos > 0.10.
- slide cabinet: handle on a straight track (0.40 + pos, 0.85), pos in [0, 0.25] along +x;
  done: pos > 0.18.
- hinge cabinet: door handle on an arc of radius 0.22 about the hinge (0.98, 0.85), closed at
  (0.76, 0.85), opening toward -y up to 1.6 rad; done: angle > 0.9.

Order dependencies (both consistent with the paper's MKBL and MLSH sequences):

1. a burner knob cannot be grasped while the kettle's centre is within 0.10 of the knob's centre:
   at its start the kettle covers the bottom-burner knob, so the kettle must be moved first;
2. the slide cabinet cannot be grasped while the hinge-cabinet door is open more than 0.3 rad
   (the open door stands in front of the slide door's track): slide first, then hinge.

Reset randomises only quantities that appear in the observation (gripper start, kettle start,
small initial joint offsets), rounded to float32, so the first observation determines the state
exactly and `BatchedMiniKitchen.reset_to_observations` recreates it.

Tasks are ordered subtask lists (`tasks`, any order of any subset; () is play: reward 0, never
terminates). Completion events, in-order reward and termination: `skilltree.envs.tasks`.
"""

from __future__ import annotations

import numpy as np

from skilltree.envs.tasks import KITCHEN_SUBTASKS

SUBTASKS: tuple[str, ...] = KITCHEN_SUBTASKS

FEATURE_NAMES: tuple[str, ...] = (
    "gripper_x",
    "gripper_y",
    "gripper_vx",
    "gripper_vy",
    "gripper_grip",
    "microwave_angle",
    "kettle_x",
    "kettle_y",
    "bottom_burner_angle",
    "top_burner_angle",
    "light_switch_pos",
    "slide_cabinet_pos",
    "hinge_cabinet_angle",
)
"""Observation layout. Columns 5: are the object states `q` (one per subtask, kettle has two)."""
OBS_DIM = len(FEATURE_NAMES)
ACT_DIM = 3
MAX_EPISODE_STEPS = 280

# Subtask indices.
MICROWAVE, KETTLE, BOTTOM, TOP, LIGHT, SLIDE, HINGE = range(7)
# Object-state columns (q = obs[:, 5:]).
Q_MICROWAVE, Q_KETTLE_X, Q_KETTLE_Y, Q_BOTTOM, Q_TOP, Q_LIGHT, Q_SLIDE, Q_HINGE = range(8)

# Gripper dynamics.
K_VEL = 0.5
VMAX = 0.02
GRIP_RATE = 0.5
GRASP_RADIUS = 0.035

# Rotating joints, indexed by subtask (rows for kettle, light, slide are unused placeholders).
# handle = pivot + radius * (cos(phi0 + sign * angle), sin(phi0 + sign * angle)), angle in [0, max].
ROT_PIVOT = np.array(
    [[0.05, 0.80], [0, 0], [0.45, 0.30], [0.62, 0.30], [0, 0], [0, 0], [0.98, 0.85]]
)
ROT_RADIUS = np.array([0.22, 1.0, 0.05, 0.05, 1.0, 1.0, 0.22])
ROT_PHI0 = np.array([0.0, 0.0, -np.pi / 2, -np.pi / 2, 0.0, 0.0, np.pi])
ROT_SIGN = np.array([-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
ROT_MAX = np.array([1.5, 1.0, 2.0, 2.0, 1.0, 1.0, 1.6])
ROT_COL = np.array([Q_MICROWAVE, 0, Q_BOTTOM, Q_TOP, 0, 0, Q_HINGE])
IS_ROT = np.array([True, False, True, True, False, False, True])
GRASPABLE = np.array([True, True, True, True, False, True, True])

KETTLE_START = np.array([0.45, 0.33])
KETTLE_GOAL = np.array([0.62, 0.58])
KETTLE_GOAL_RADIUS = 0.05
KETTLE_BLOCK_RADIUS = 0.10
LIGHT_X0, LIGHT_Y, LIGHT_MAX = 0.42, 0.60, 0.15
LIGHT_HALF_WIDTH, LIGHT_CONTACT = 0.03, 0.02
SLIDE_X0, SLIDE_Y, SLIDE_MAX = 0.40, 0.85, 0.25
HINGE_BLOCKS_SLIDE = 0.3

GOAL_THRESHOLD = np.array([0.8, np.nan, 1.2, 1.2, 0.10, 0.18, 0.9])
"""Per-subtask done threshold on its joint (the kettle uses KETTLE_GOAL_RADIUS instead)."""
JOINT_MAX = np.array([1.5, np.nan, 2.0, 2.0, LIGHT_MAX, SLIDE_MAX, 1.6])
"""Per-subtask joint limit (for experts aiming between the threshold and the limit)."""

OBS_LOW = np.array([0, 0, -VMAX, -VMAX, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float32)
OBS_HIGH = np.array(
    [1, 1, VMAX, VMAX, 1, 1.5, 1, 1, 2.0, 2.0, LIGHT_MAX, SLIDE_MAX, 1.6], dtype=np.float32
)

# Reset distribution: low + U[0,1) * span for (gripper x, y, kettle x, y, 5 joints).
_START_LOW = np.array([0.40, 0.40, 0.435, 0.315, 0.0, 0.0, 0.0, 0.0, 0.0])
_START_SPAN = np.array([0.20, 0.12, 0.03, 0.03, 0.05, 0.10, 0.10, 0.01, 0.01])
_START_COLS = np.array([0, 1, 6, 7, 5, 8, 9, 10, 11])  # where each draw lands (hinge below)


def sample_start_observations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, OBS_DIM) float32 start observations; row i uses the rng's i-th block of 10 draws."""
    u = rng.random((n, 10))
    obs = np.zeros((n, OBS_DIM))
    obs[:, _START_COLS] = _START_LOW + u[:, :9] * _START_SPAN
    obs[:, 12] = 0.05 * u[:, 9]
    return obs.astype(np.float32)


def handle_positions(q: np.ndarray) -> np.ndarray:
    """(N, 7, 2) handle positions from object states q (N, 8); light = its lever knob."""
    n = q.shape[0]
    out = np.empty((n, 7, 2))
    angle = q[:, ROT_COL]  # (N, 7), meaningful on rotating joints
    phi = ROT_PHI0 + ROT_SIGN * angle
    out[:, :, 0] = ROT_PIVOT[:, 0] + ROT_RADIUS * np.cos(phi)
    out[:, :, 1] = ROT_PIVOT[:, 1] + ROT_RADIUS * np.sin(phi)
    out[:, KETTLE] = q[:, Q_KETTLE_X : Q_KETTLE_Y + 1]
    out[:, LIGHT, 0] = LIGHT_X0 - q[:, Q_LIGHT]
    out[:, LIGHT, 1] = LIGHT_Y
    out[:, SLIDE, 0] = SLIDE_X0 + q[:, Q_SLIDE]
    out[:, SLIDE, 1] = SLIDE_Y
    return out


def blocked_mask(q: np.ndarray) -> np.ndarray:
    """(N, 7) True where a handle cannot be grasped now (order rules 1 and 2; the light lever)."""
    kettle = q[:, Q_KETTLE_X : Q_KETTLE_Y + 1]
    out = np.zeros((q.shape[0], 7), dtype=bool)
    out[:, BOTTOM] = np.hypot(*(kettle - ROT_PIVOT[BOTTOM]).T) < KETTLE_BLOCK_RADIUS
    out[:, TOP] = np.hypot(*(kettle - ROT_PIVOT[TOP]).T) < KETTLE_BLOCK_RADIUS
    out[:, SLIDE] = q[:, Q_HINGE] > HINGE_BLOCKS_SLIDE
    out[:, LIGHT] = True
    return out


def grasp_candidate(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N,) index of the nearest unblocked handle within GRASP_RADIUS of p, or -1."""
    d = np.hypot(*(handle_positions(q) - p[:, None, :]).transpose(2, 0, 1))
    d[blocked_mask(q)] = np.inf
    nearest = np.argmin(d, axis=1)
    ok = d[np.arange(len(p)), nearest] < GRASP_RADIUS
    return np.where(ok, nearest, -1)


def holding_from_observation(obs: np.ndarray) -> np.ndarray:
    """(N,) index of the held subtask object (-1 for none), recovered from observations (N, D).

    It equals the simulator's own record: a held handle coincides with the gripper, and a closed
    grip with an unblocked handle in reach would already have grasped it.
    """
    obs = np.asarray(obs, dtype=np.float64)
    closed = obs[:, 4] > 0.5
    return np.where(closed, grasp_candidate(obs[:, :2], obs[:, 5:]), -1)


def subtask_conditions(q: np.ndarray, held: np.ndarray) -> np.ndarray:
    """(N, 7) bool: which subtask goal conditions hold (Kitchen's ||q - goal|| < eps analogue)."""
    cond = q[:, ROT_COL] > GOAL_THRESHOLD  # fills microwave, burners, hinge (others overwritten)
    kettle = q[:, Q_KETTLE_X : Q_KETTLE_Y + 1]
    cond[:, KETTLE] = (held != KETTLE) & (np.hypot(*(kettle - KETTLE_GOAL).T) < KETTLE_GOAL_RADIUS)
    cond[:, LIGHT] = q[:, Q_LIGHT] > GOAL_THRESHOLD[LIGHT]
    cond[:, SLIDE] = q[:, Q_SLIDE] > GOAL_THRESHOLD[SLIDE]
    return cond
