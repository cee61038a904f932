"""A top-down picture of one MiniKitchen observation, drawn with NumPy alone (no plotting
library, so `render()` works wherever the environment does)."""

from __future__ import annotations

import numpy as np

from skilltree.envs.minikitchen.world import (
    BOTTOM,
    HINGE,
    KETTLE,
    KETTLE_GOAL,
    KETTLE_GOAL_RADIUS,
    LIGHT,
    LIGHT_MAX,
    LIGHT_X0,
    LIGHT_Y,
    MICROWAVE,
    OBS_DIM,
    ROT_PIVOT,
    SLIDE,
    SLIDE_MAX,
    SLIDE_X0,
    SLIDE_Y,
    TOP,
    handle_positions,
    holding_from_observation,
    subtask_conditions,
)

_BG = np.array([235, 232, 222], dtype=np.uint8)
_COLORS = {
    "todo": np.array([70, 90, 160], dtype=np.uint8),
    "done": np.array([40, 160, 70], dtype=np.uint8),
    "part": np.array([120, 120, 120], dtype=np.uint8),
    "goal": np.array([230, 170, 40], dtype=np.uint8),
    "open": np.array([200, 50, 50], dtype=np.uint8),
    "closed": np.array([40, 40, 40], dtype=np.uint8),
}


def _draw_segment(img: np.ndarray, a: np.ndarray, b: np.ndarray, width: float, color) -> None:
    """Paint points within width/2 of segment ab (world coordinates) onto img."""
    size = img.shape[0]
    lo = np.floor((np.minimum(a, b) - width) * size).astype(int).clip(0, size - 1)
    hi = np.ceil((np.maximum(a, b) + width) * size).astype(int).clip(0, size - 1)
    xs = (np.arange(lo[0], hi[0] + 1) + 0.5) / size
    ys = (np.arange(lo[1], hi[1] + 1) + 0.5) / size
    px, py = np.meshgrid(xs, ys)
    ab = b - a
    t = np.clip(((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / max(float(ab @ ab), 1e-12), 0, 1)
    dist = np.hypot(px - (a[0] + t * ab[0]), py - (a[1] + t * ab[1]))
    rows = size - 1 - np.arange(lo[1], hi[1] + 1)  # image row 0 is the top (y = 1)
    region = img[rows[:, None], np.arange(lo[0], hi[0] + 1)[None, :]]
    region[dist <= width / 2] = color
    img[rows[:, None], np.arange(lo[0], hi[0] + 1)[None, :]] = region


def render_observation(obs: np.ndarray, size: int = 256) -> np.ndarray:
    """A (size, size, 3) uint8 top-down picture of one observation (no plotting library)."""
    obs = np.asarray(obs, dtype=np.float64).reshape(OBS_DIM)
    q = obs[5:][None]
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = _BG
    handles = handle_positions(q)[0]
    done = subtask_conditions(q, np.array([holding_from_observation(obs[None])[0]]))[0]
    state = [_COLORS["done"] if d else _COLORS["todo"] for d in done]
    dot = 0.012
    # Kettle goal ring and the kettle.
    _draw_segment(img, KETTLE_GOAL, KETTLE_GOAL, 2 * KETTLE_GOAL_RADIUS, _COLORS["goal"])
    _draw_segment(img, KETTLE_GOAL, KETTLE_GOAL, 2 * KETTLE_GOAL_RADIUS - 0.01, _BG)
    # Doors (microwave, hinge) and knobs: pivot-to-handle bars.
    for i in (MICROWAVE, HINGE, BOTTOM, TOP):
        width = 0.015 if i in (MICROWAVE, HINGE) else 0.008
        _draw_segment(img, ROT_PIVOT[i], handles[i], width, state[i])
        _draw_segment(img, ROT_PIVOT[i], ROT_PIVOT[i], 0.02, _COLORS["part"])
    # Slide track and door, light lever track.
    slide_end = np.array([SLIDE_X0 + SLIDE_MAX, SLIDE_Y])
    _draw_segment(img, np.array([SLIDE_X0, SLIDE_Y]), slide_end, 0.004, _COLORS["part"])
    _draw_segment(img, handles[SLIDE] - [0.12, 0], handles[SLIDE], 0.015, state[SLIDE])
    light_lo = np.array([LIGHT_X0 - LIGHT_MAX, LIGHT_Y])
    _draw_segment(img, light_lo, np.array([LIGHT_X0, LIGHT_Y]), 0.004, _COLORS["part"])
    _draw_segment(img, handles[LIGHT] - [0, 0.03], handles[LIGHT] + [0, 0.03], 0.012, state[LIGHT])
    _draw_segment(img, handles[KETTLE], handles[KETTLE], 0.06, state[KETTLE])
    for i in (MICROWAVE, BOTTOM, TOP, SLIDE, HINGE):
        _draw_segment(img, handles[i], handles[i], dot, _COLORS["part"])
    grip = _COLORS["closed"] if obs[4] > 0.5 else _COLORS["open"]
    _draw_segment(img, obs[:2], obs[:2], 0.03, grip)
    return img
