"""A filmstrip of one evaluated episode in the real scene, for the MuJoCo families.

The explain stage records simulator snapshots of its recorded episode at every high-level step;
this module picks the frames (the first step, every skill switch, the end), draws those states
with MuJoCo's offscreen renderer, and lays them out left to right, each labelled with the
step, the skill that starts there and the subtasks completed before it.

Rendering runs in a child process (`python -m skilltree.explain.filmstrip`) with
`MUJOCO_GL=osmesa` unless the caller set MUJOCO_GL: MuJoCo and dm_control pick their OpenGL
backend once, at import, so the simulating process cannot switch to an offscreen one, and a
missing or crashing OpenGL library then costs only the filmstrip. Without a renderer the
filmstrip is skipped with one line saying why (`RendererUnavailable`).
"""

from __future__ import annotations

import ctypes.util
import math
import os
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from skilltree.config.presets import resolve_preset
from skilltree.envs.factory import RENDERED_FAMILIES, make_render_env
from skilltree.errors import SkillTreeError
from skilltree.io import atomic_path, read_json, write_json
from skilltree.tensorfiles import load_tensors, save_tensors

MAX_FRAMES = 12
"""At most this many frames: with more skill switches, every n-th switch gets one."""
FRAME_PIXELS = 240
"""Frames are scaled to FRAME_PIXELS x FRAME_PIXELS."""
COLUMNS = 6
"""Frames per row of the strip."""
LABEL_PIXELS = 64
"""Height of the label band under each frame (a title and up to three lines of subtasks)."""
RENDER_TIMEOUT_S = 600
"""Seconds the rendering child may take before the filmstrip is skipped."""


class RendererUnavailable(SkillTreeError):
    """No offscreen OpenGL renderer could draw the scene; the message says why."""


@dataclass(frozen=True)
class Frame:
    """One frame of the strip: the state at the start of high-level step `step`."""

    step: int
    """High-level step (index into the recorded episode's skills); len(skills) for the end."""
    env_step: int
    skill: int | None
    """The skill chosen at this step; None for the end of the episode."""
    done: tuple[str, ...]
    """Subtasks completed before this step, in the order they happened."""

    def title(self) -> str:
        if self.skill is None:
            return f"end, env step {self.env_step}"
        return f"env step {self.env_step}: skill {self.skill}"


def pick_frames(skills: Sequence[int], completions: Sequence[tuple[int, str]],
                env_steps: Sequence[int], max_frames: int = MAX_FRAMES) -> tuple[list[Frame], int]:
    """The frames of an episode and `every` (1: a frame at every skill switch).

    `skills[i]` is the skill of high-level step i, `env_steps[i]` the env steps before it
    (len(skills) + 1 entries, the last the episode's length), `completions` (high-level step,
    subtask) in order. Frames: step 0, every `every`-th skill switch, and the end, with `every`
    the smallest that keeps them within `max_frames`.
    """
    if len(env_steps) != len(skills) + 1:
        raise ValueError(f"env_steps needs {len(skills) + 1} entries, got {len(env_steps)}")
    if max_frames < 3:
        raise ValueError(f"max_frames must be >= 3, got {max_frames}")
    switches = [i for i in range(1, len(skills)) if skills[i] != skills[i - 1]]
    every = max(1, math.ceil(len(switches) / (max_frames - 2)))
    chosen = [0, *switches[every - 1 :: every], len(skills)]

    def done_before(step: int) -> tuple[str, ...]:
        return tuple(name for s, name in completions if s < step)

    frames = [Frame(i, int(env_steps[i]), int(skills[i]) if i < len(skills) else None,
                    done_before(i)) for i in chosen]
    return frames, every


def renderer_problem() -> str | None:
    """Why offscreen rendering cannot work here, or None when it may (the child reports the
    rest): the OSMesa library is looked up when MUJOCO_GL is osmesa or unset."""
    backend = os.environ.get("MUJOCO_GL", "osmesa").lower()
    if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        return ("offscreen rendering needs the OSMesa library (Debian: apt-get install "
                "libosmesa6) or another MUJOCO_GL backend")
    return None


def render_states(preset_name: str, snapshots: Sequence[Mapping[str, np.ndarray]],
                  timeout_s: float = RENDER_TIMEOUT_S) -> np.ndarray:
    """(N, FRAME_PIXELS, FRAME_PIXELS, 3) uint8 frames of `snapshots` (`get_state()` dicts of
    the preset's env), drawn in a child process; `RendererUnavailable` when none can be."""
    if not snapshots:
        raise ValueError("render_states: no snapshot to draw")
    if resolve_preset(preset_name).family not in RENDERED_FAMILIES:
        raise RendererUnavailable(f"--env {preset_name} has no 3-D scene to render")
    problem = renderer_problem()
    if problem is not None:
        raise RendererUnavailable(problem)
    backend = os.environ.get("MUJOCO_GL", "osmesa")
    env = {**os.environ, "MUJOCO_GL": backend}
    if backend.lower() in ("osmesa", "egl"):
        env.setdefault("PYOPENGL_PLATFORM", backend.lower())
    with tempfile.TemporaryDirectory(prefix="skilltree-filmstrip-") as tmp:
        states, frames = Path(tmp) / "states.safetensors", Path(tmp) / "frames.safetensors"
        flat = {f"{i:04d}/{k}": np.asarray(v) for i, snap in enumerate(snapshots)
                for k, v in snap.items()}
        save_tensors(states, flat)
        # save_tensors stores a 0-d array as shape (1,): the shapes travel beside it
        write_json(states.with_suffix(".json"), {k: list(v.shape) for k, v in flat.items()})
        try:
            child = subprocess.run(
                [sys.executable, "-m", "skilltree.explain.filmstrip", preset_name, str(states),
                 str(frames)], env=env, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise RendererUnavailable(f"the renderer did not finish in {timeout_s:.0f} s "
                                      f"(MUJOCO_GL={backend})") from None
        if child.returncode != 0 or not frames.exists():
            lines = [ln for ln in child.stderr.splitlines() if ln.strip()]
            why = lines[-1].strip() if lines else f"exit status {child.returncode}"
            raise RendererUnavailable(f"the renderer failed (MUJOCO_GL={backend}): {why}")
        return load_tensors(frames, as_numpy=True)["frames"]


def _render_child(preset_name: str, states_path: str, frames_path: str) -> None:
    """The child process: draw each stored snapshot with the preset's render env."""
    flat = load_tensors(states_path, as_numpy=True)
    shapes = read_json(Path(states_path).with_suffix(".json"))
    snapshots: dict[int, dict[str, np.ndarray]] = {}
    for key, value in flat.items():
        index, name = key.split("/", 1)
        snapshots.setdefault(int(index), {})[name] = value.reshape(shapes[key])
    env = make_render_env(resolve_preset(preset_name))
    try:
        env.reset(seed=0)
        frames = []
        for i in sorted(snapshots):
            env.set_state(snapshots[i])
            image = Image.fromarray(np.asarray(env.render(), dtype=np.uint8))
            frames.append(np.asarray(image.resize((FRAME_PIXELS, FRAME_PIXELS),
                                                  Image.Resampling.LANCZOS)))
    finally:
        env.close()
    save_tensors(frames_path, {"frames": np.stack(frames)})


def strip_size(num_frames: int) -> tuple[int, int]:
    """(width, height) in pixels of a strip of `num_frames` frames."""
    cols = min(num_frames, COLUMNS)
    rows = math.ceil(num_frames / COLUMNS)
    return cols * FRAME_PIXELS, rows * (FRAME_PIXELS + LABEL_PIXELS)


def draw_filmstrip(frames: np.ndarray, labels: Sequence[Frame]) -> Image.Image:
    """The frames in rows of COLUMNS, each over its label band (`strip_size`)."""
    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[1:] != (FRAME_PIXELS, FRAME_PIXELS, 3):
        raise ValueError(f"frames must be (N, {FRAME_PIXELS}, {FRAME_PIXELS}, 3), "
                         f"got {frames.shape}")
    if len(frames) != len(labels) or not len(frames):
        raise ValueError(f"{len(frames)} frames for {len(labels)} labels")
    strip = Image.new("RGB", strip_size(len(frames)), "white")
    draw = ImageDraw.Draw(strip)
    font = ImageFont.load_default(size=12)
    width = max(10, FRAME_PIXELS // 7)  # characters per label line at this font size
    for i, (frame, label) in enumerate(zip(frames, labels, strict=True)):
        x = (i % COLUMNS) * FRAME_PIXELS
        y = (i // COLUMNS) * (FRAME_PIXELS + LABEL_PIXELS)
        strip.paste(Image.fromarray(frame), (x, y))
        draw.rectangle([x, y, x + FRAME_PIXELS - 1, y + FRAME_PIXELS - 1], outline="black")
        done = "done: " + (", ".join(label.done) if label.done else "nothing yet")
        lines = textwrap.wrap(done, width, max_lines=3, placeholder=" ...")
        draw.text((x + 4, y + FRAME_PIXELS + 3), label.title(), fill="black", font=font)
        for j, line in enumerate(lines):
            draw.text((x + 4, y + FRAME_PIXELS + 18 + 14 * j), line, fill=(60, 60, 60),
                      font=font)
    return strip


def save_filmstrip(image: Image.Image, path: str | os.PathLike[str]) -> Path:
    """Write the strip as PNG, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG")
    return path


def write_filmstrip(env_name: str, skills: Sequence[int], completions: Sequence[tuple[int, str]],
                    env_steps: Sequence[int], snapshots: Sequence[Mapping[str, np.ndarray]],
                    path: str | os.PathLike[str]) -> dict[str, Any]:
    """Pick, render and write the filmstrip of a recorded episode (`pick_frames`; `snapshots`
    has one state per entry of `env_steps`) to `path`; return what explain.json records: the
    frames and `every`, or {"skipped": why} when no renderer could draw them."""
    frames, every = pick_frames(skills, completions, env_steps)
    try:
        images = render_states(env_name, [snapshots[f.step] for f in frames])
    except RendererUnavailable as exc:
        return {"skipped": str(exc)}
    save_filmstrip(draw_filmstrip(images, frames), path)
    return {"file": Path(path).name, "every_nth_switch": every,
            "frames": [{"step": f.step, "env_step": f.env_step, "skill": f.skill,
                        "done": list(f.done)} for f in frames]}


if __name__ == "__main__":
    try:
        _render_child(*sys.argv[1:4])
    except Exception as exc:  # the parent reports the last line and skips the filmstrip
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        sys.exit(1)
