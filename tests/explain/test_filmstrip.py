"""The filmstrip of an evaluated episode: frame choice, offscreen rendering, layout, skipping."""

from __future__ import annotations

import ctypes.util

import numpy as np
import pytest
from PIL import Image

from skilltree.explain import filmstrip
from skilltree.explain.filmstrip import (
    FRAME_PIXELS,
    Frame,
    RendererUnavailable,
    draw_filmstrip,
    pick_frames,
    render_states,
    renderer_problem,
    save_filmstrip,
    strip_size,
    write_filmstrip,
)


def test_a_frame_at_the_start_at_every_switch_and_at_the_end():
    skills = [3, 3, 1, 1, 4, 3]
    completions = [(1, "open drawer"), (4, "unlock window")]
    frames, every = pick_frames(skills, completions, env_steps=[0, 10, 20, 30, 40, 50, 57])
    assert every == 1
    assert [(f.step, f.env_step, f.skill) for f in frames] == [
        (0, 0, 3), (2, 20, 1), (4, 40, 4), (5, 50, 3), (6, 57, None)]
    assert [f.done for f in frames] == [(), ("open drawer",), ("open drawer",),
                                        ("open drawer", "unlock window"),
                                        ("open drawer", "unlock window")]
    assert frames[1].title() == "env step 20: skill 1" and frames[-1].title().startswith("end")


def test_many_switches_get_every_nth_switch():
    skills = [i % 2 for i in range(31)]  # 30 switches
    frames, every = pick_frames(skills, [], env_steps=list(range(0, 320, 10)), max_frames=8)
    assert every == 5 and len(frames) == 8  # start, switches 5, 10, ..., 30, end
    assert [f.step for f in frames] == [0, 5, 10, 15, 20, 25, 30, 31]
    with pytest.raises(ValueError, match="env_steps"):
        pick_frames(skills, [], env_steps=[0, 10])


def test_layout_has_the_documented_size(tmp_path):
    frames = np.zeros((7, FRAME_PIXELS, FRAME_PIXELS, 3), np.uint8)
    labels = [Frame(i, 10 * i, i, ("open drawer",) * i) for i in range(7)]
    path = save_filmstrip(draw_filmstrip(frames, labels), tmp_path / "strip.png")
    assert strip_size(7) == (6 * FRAME_PIXELS, 2 * (FRAME_PIXELS + filmstrip.LABEL_PIXELS))
    assert Image.open(path).size == strip_size(7)
    with pytest.raises(ValueError, match="frames"):
        draw_filmstrip(frames[:, :10], labels)


def test_no_renderer_gives_one_message_and_no_file(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    assert "libosmesa6" in renderer_problem()
    out = write_filmstrip("calvin", [0, 1], [], [0, 10, 20], [{}, {}, {}],
                          tmp_path / "filmstrip.png")
    assert out == {"skipped": renderer_problem()} and not (tmp_path / "filmstrip.png").exists()
    with pytest.raises(RendererUnavailable, match="no 3-D scene"):
        render_states("minikitchen", [{}])


def test_a_failing_renderer_is_reported_not_raised(monkeypatch):
    pytest.importorskip("ogbench")
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    with pytest.raises(RendererUnavailable, match="MUJOCO_GL=no-such-backend.*MUJOCO_GL"):
        render_states("calvin", [{"qpos": np.zeros(3)}])


def test_a_few_steps_of_scene_render_to_a_strip(tmp_path):
    pytest.importorskip("ogbench")
    if renderer_problem() is not None:
        pytest.skip(renderer_problem())
    from skilltree.envs.scene import SceneTaskEnv

    env = SceneTaskEnv(())
    env.reset(seed=0)
    states, rng = [env.get_state()], np.random.default_rng(0)
    for _ in range(2):
        for _ in range(8):
            env.step(rng.uniform(-1, 1, 5).astype(np.float32))
        states.append(env.get_state())
    env.close()
    # One renderer child for the whole test (each costs seconds): the strip holds the frames.
    out = write_filmstrip("calvin", [0, 5], [(1, "open drawer")], [0, 8, 16], states,
                          tmp_path / "filmstrip.png")
    assert out["every_nth_switch"] == 1 and [f["step"] for f in out["frames"]] == [0, 1, 2]
    assert out["frames"][2]["done"] == ["open drawer"]
    strip = Image.open(tmp_path / "filmstrip.png").convert("RGB")
    assert strip.size == strip_size(3) == (720, 304)
    images = np.stack([np.asarray(strip.crop((i * FRAME_PIXELS, 0, (i + 1) * FRAME_PIXELS,
                                              FRAME_PIXELS))) for i in range(3)])
    assert images.std() > 10 and not np.array_equal(images[0], images[2])  # the arm moved
