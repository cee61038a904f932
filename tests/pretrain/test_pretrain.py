"""Stage-1 training loop: artifacts, metrics, exact resume, and the closed-loop check.

Uses a tiny point-mass world (state (x, y), action = velocity) whose scripted demonstrations
move to the four sides; the four "subtasks" are reaching each side.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import skilltree.pretrain as pt
import skilltree.pretrain.loop as pt_loop
from skilltree.checkpoint import CheckpointStore, CheckpointWarning
from skilltree.data.episode import Episode
from skilltree.data.windows import split_by_trajectory
from skilltree.envs.minikitchen import FEATURE_NAMES, SUBTASKS, generate_play_episodes
from skilltree.errors import ArtifactError
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.pretrain import PretrainConfig, closed_loop_check, pretrain
from skilltree.runs import RunDir, read_metrics

SIDES = np.array([[0.8, 0.0], [-0.8, 0.0], [0.0, 0.8], [0.0, -0.8]], dtype=np.float32)
SPEED = 0.05


class PointWorld:
    """Batched point mass: x <- x + 0.05 * clip(a); subtask j is done once the point has been
    more than 0.6 along side j's direction (right, left, up, down)."""

    def __init__(self, num_envs: int, max_episode_steps: int = 1000):
        self.n = num_envs
        self.pos = np.zeros((num_envs, 2), dtype=np.float32)
        self.done = np.zeros((num_envs, 4), dtype=bool)

    def reset_to_observations(self, obs: np.ndarray) -> np.ndarray:
        self.pos = np.asarray(obs, dtype=np.float32).copy()
        self.done[:] = False
        return self.pos.copy()

    def step(self, actions: np.ndarray):
        self.pos = self.pos + SPEED * np.clip(np.asarray(actions, dtype=np.float32), -1, 1)
        self.done |= (self.pos @ (SIDES.T / 0.8)) > 0.6
        zeros = np.zeros(self.n, dtype=bool)
        return (
            self.pos.copy(),
            np.zeros(self.n, np.float32),
            zeros,
            zeros,
            {"subtask_done": self.done.copy()},
        )


def demo(rng: np.random.Generator, ep_id: int) -> Episode:
    """Visit two different sides (then the centre), proportional control with noise."""
    sides = rng.choice(4, size=2, replace=False)
    pos = rng.uniform(-0.1, 0.1, size=2).astype(np.float32)
    obs, act, labels = [pos.copy()], [], []
    for target, label in [
        (SIDES[sides[0]], sides[0]),
        (np.zeros(2, np.float32), -1),
        (SIDES[sides[1]], sides[1]),
    ]:
        for _ in range(18):
            a = np.clip(6.0 * (target - pos) + rng.normal(0, 0.05, 2), -1, 1).astype(np.float32)
            pos = pos + SPEED * a
            obs.append(pos.copy())
            act.append(a)
            labels.append(label)
    z = np.zeros(len(act), dtype=np.float32)
    return Episode(
        np.array(obs),
        np.array(act),
        z,
        z.astype(bool),
        z.astype(bool),
        subtasks=np.array(labels),
        id=ep_id,
    )


def episodes(n: int = 60, seed: int = 0) -> list[Episode]:
    rng = np.random.default_rng(seed)
    return [demo(rng, i) for i in range(n)]


def tiny(**kw) -> PretrainConfig:
    base = dict(
        steps=30,
        batch_size=32,
        num_skills=4,
        latent_dim=3,
        horizon=6,
        encoder_hidden=16,
        decoder_hidden=16,
        decoder_layers=2,
        prior_depth=2,
        val_windows=64,
        log_every=5,
        eval_every=10,
        checkpoint_every=10,
        num_threads=1,
        seed=3,
        lr_schedule="constant",
        decoder_steps=0,
        prior_refit_steps=20,
    )
    return PretrainConfig(**{**base, **kw})


def final_state(run_dir: RunDir) -> dict[str, torch.Tensor]:
    return SkillModel.load(run_dir.checkpoints / pt.FINAL_MODEL_NAME).state_dict()


def metric_rows(run_dir: RunDir) -> list[tuple[str, int, str, str]]:
    rows = read_metrics(run_dir.file("metrics.csv"))
    return sorted((r["stage"], int(r["step"]), r["name"], r["value"]) for r in rows)


def test_pretrain_writes_model_metrics_and_checkpoint(tmp_path) -> None:
    run = RunDir(tmp_path / "run")
    eps = episodes(30)
    summary = pretrain(tiny(steps=40), eps, ("x", "y"), run, resume=False, progress=False)
    assert summary["steps"] == 40 and summary["validation_on"] == "held_out"
    assert summary["train_episodes"] == 27 and summary["val_episodes"] == 3
    model = SkillModel.load(run.checkpoints / "skill_model")
    assert model.config.feature_names == ("x", "y") and model.prior.feature_names == ("x", "y")
    names = {name for _, _, name, _ in metric_rows(run)}
    for key in (
        "train/recon",
        "train/codebook",
        "train/commitment",
        "train/prior_ce",
        "train/prior_acc",
        "train/perplexity",
        "train/codes_used_interval",
        "val/recon",
        "val/prior_acc",
        "val/codes_used",
        "val/perplexity",
    ):
        assert key in names
    assert (run.path / "tb" / "pretrain").is_dir()
    assert CheckpointStore(run.checkpoints / "pretrain").steps() == [30, 40]  # the last two
    assert (run.path / "pretrain_summary.json").exists()


def test_prior_refit_raises_prior_accuracy_and_touches_only_the_prior(tmp_path) -> None:
    eps = episodes(40)
    run = RunDir(tmp_path / "run")
    cfg = tiny(steps=60, prior_refit_steps=0)
    pretrain(cfg, eps, None, run, resume=False, progress=False)
    model = SkillModel.load(run.checkpoints / pt.FINAL_MODEL_NAME)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    train_eps, val_eps = split_by_trajectory(eps, cfg.val_fraction, cfg.seed)
    report = pt.refit_prior(model, train_eps, val_eps, tiny(prior_refit_steps=300,
                                                            prior_refit_lr=3e-2))
    assert report["train_acc_after"] > report["train_acc_before"] + 0.05
    assert report["train_acc_after"] > 0.6  # four well-separated sides: a depth-2 tree fits
    assert set(report) == {"train_acc_before", "train_acc_after", "val_acc_before",
                           "val_acc_after"}
    for name, value in model.state_dict().items():
        assert torch.equal(value, before[name]) != name.startswith("prior."), name
    # The labels are the frozen encoder's: recomputing them gives the same indices.
    x, y = pt.window_labels(model, train_eps)
    assert x.shape == (len(y), 2) and torch.equal(
        torch.from_numpy(y), torch.from_numpy(pt.window_labels(model, train_eps)[1]))
    assert pt.refit_prior(model, train_eps, val_eps, tiny(prior_refit_steps=0)) == {}


def test_training_reduces_reconstruction_error(tmp_path) -> None:
    run = RunDir(tmp_path / "run")
    cfg = tiny(steps=400, eval_every=200, checkpoint_every=1000)
    pretrain(cfg, episodes(40), None, run, resume=False, progress=False)
    rows = read_metrics(run.file("metrics.csv"))
    recon = [float(r["value"]) for r in rows if r["name"] == "train/recon"]
    assert recon[-1] < 0.6 * recon[0]


@pytest.mark.parametrize("encoder", ["lstm", "mlp"])
def test_resume_after_interruption_equals_uninterrupted(tmp_path, monkeypatch, encoder) -> None:
    eps = episodes(20)
    # The learning-rate schedule and the decoder-step subsampling must resume exactly too.
    cfg = tiny(lr_schedule="cosine", decoder_steps=4, encoder=encoder)
    full = RunDir(tmp_path / "full")
    pretrain(cfg, eps, None, full, resume=False, progress=False)

    cut = RunDir(tmp_path / "cut")
    original = pt_loop.track_usage_and_revive
    calls = []

    def crash_at_25(*args):
        calls.append(1)
        if len(calls) == 25:  # the 25th step: after the checkpoint of step 20
            raise KeyboardInterrupt
        return original(*args)

    monkeypatch.setattr(pt_loop, "track_usage_and_revive", crash_at_25)
    with pytest.raises(KeyboardInterrupt):
        pretrain(cfg, eps, None, cut, resume=False, progress=False)
    monkeypatch.setattr(pt_loop, "track_usage_and_revive", original)
    assert not (cut.checkpoints / "skill_model.safetensors").exists()
    summary = pretrain(cfg, eps, None, cut, resume=True, progress=False)
    assert summary["resumed_from_step"] == 20

    a, b = final_state(full), final_state(cut)
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    # The rows logged between the checkpoint and the crash were replaced, not duplicated.
    assert metric_rows(cut) == metric_rows(full)


def test_resume_from_a_truncated_newest_checkpoint_uses_the_previous(tmp_path) -> None:
    """Killed after the step-30 checkpoint was cut short on disk: resume warns, naming the file,
    redoes steps 21-30 from the step-20 checkpoint and ends bitwise as an uninterrupted run."""
    eps = episodes(20)
    cfg = tiny(lr_schedule="cosine", decoder_steps=4)
    full = RunDir(tmp_path / "full")
    pretrain(cfg, eps, None, full, resume=False, progress=False)
    cut = RunDir(tmp_path / "cut")
    pretrain(cfg, eps, None, cut, resume=False, progress=False)
    store = CheckpointStore(cut.checkpoints / "pretrain")
    assert store.steps() == [20, 30]
    bad = store.path(30) / "tensors.safetensors"
    bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    with pytest.warns(CheckpointWarning, match=str(bad)):
        summary = pretrain(cfg, eps, None, cut, resume=True, progress=False)
    assert summary["resumed_from_step"] == 20
    a, b = final_state(full), final_state(cut)
    assert all(torch.equal(a[n], b[n]) for n in a)
    assert metric_rows(cut) == metric_rows(full)


def test_extending_a_finished_run_equals_a_longer_run(tmp_path) -> None:
    """With a constant learning rate `steps` may grow on resume; with cosine it may not."""
    eps = episodes(20)
    long = RunDir(tmp_path / "long")
    pretrain(tiny(steps=30), eps, None, long, resume=False, progress=False)
    short = RunDir(tmp_path / "short")
    pretrain(tiny(steps=20, checkpoint_every=10), eps, None, short, resume=False, progress=False)
    pretrain(tiny(steps=30), eps, None, short, resume=True, progress=False)
    a, b = final_state(long), final_state(short)
    assert all(torch.equal(a[n], b[n]) for n in a)
    cos = RunDir(tmp_path / "cos")
    pretrain(tiny(steps=20, lr_schedule="cosine"), eps, None, cos, resume=False, progress=False)
    with pytest.raises(ArtifactError, match="config differs"):
        pretrain(tiny(steps=30, lr_schedule="cosine"), eps, None, cos, resume=True, progress=False)


def test_cosine_learning_rate_values() -> None:
    cfg = PretrainConfig(lr=1e-3, steps=100, lr_schedule="cosine", min_lr_fraction=0.1)
    assert pt.learning_rate(cfg, 0) == pytest.approx(1e-3)
    assert pt.learning_rate(cfg, 50) == pytest.approx(1e-4 + 0.9e-3 * 0.5)
    assert pt.learning_rate(cfg, 100) == pytest.approx(1e-4)
    assert pt.learning_rate(PretrainConfig(lr=2e-3, lr_schedule="constant"), 77) == 2e-3


def test_resume_refuses_another_config_or_dataset(tmp_path) -> None:
    eps = episodes(20)
    run = RunDir(tmp_path / "run")
    pretrain(tiny(steps=20), eps, None, run, resume=False, progress=False)
    with pytest.raises(ArtifactError, match="config differs"):
        pretrain(tiny(steps=30, lr=5e-4), eps, None, run, resume=True, progress=False)
    with pytest.raises(ArtifactError, match="data differs"):
        pretrain(tiny(steps=30), episodes(20, seed=1), None, run, resume=True, progress=False)


def test_same_seed_same_model(tmp_path) -> None:
    eps = episodes(20)
    r1, r2, r3 = (RunDir(tmp_path / n) for n in ("a", "b", "c"))
    pretrain(tiny(steps=15), eps, None, r1, resume=False, progress=False)
    pretrain(tiny(steps=15), eps, None, r2, resume=False, progress=False)
    pretrain(tiny(steps=15, seed=4), eps, None, r3, resume=False, progress=False)
    a, b, c = final_state(r1), final_state(r2), final_state(r3)
    assert all(torch.equal(a[n], b[n]) for n in a)
    assert not torch.equal(a["codebook"], c["codebook"])


def test_closed_loop_check_reproduces_point_world_demos(tmp_path) -> None:
    run = RunDir(tmp_path / "run")
    cfg = tiny(
        steps=1000,
        batch_size=64,
        num_skills=8,
        encoder_hidden=32,
        decoder_hidden=32,
        eval_every=1000,
        checkpoint_every=10_000,
        val_fraction=0.0,
    )
    train = episodes(80)
    pretrain(cfg, train, None, run, resume=False, progress=False)
    model = SkillModel.load(run.checkpoints / "skill_model")
    held_out = episodes(20, seed=99)
    report = closed_loop_check(
        model,
        held_out,
        env_factory=lambda n, t: PointWorld(n, t),
        subtask_names=("right", "left", "up", "down"),
    )
    assert report["episodes"] == 20
    assert report["demo_completions"] == 40  # every demo reaches its two sides
    assert report["reproduction_rate"] >= 0.8, report
    assert set(report["per_subtask"]) == {"right", "left", "up", "down"}
    assert sum(v["demos"] for v in report["per_subtask"].values()) == 40
    first, second = report["rate_by_completion_order"]  # each demo completes exactly two
    assert (first + second) / 2 == pytest.approx(report["reproduction_rate"])

    # An untrained model (random decoder) reproduces far less: the check discriminates. (A
    # random constant direction still crosses about one of a demo's two sides.)
    torch.manual_seed(0)
    untrained = SkillModel(model.config)
    untrained.load_state_dict(
        {k: v for k, v in model.state_dict().items() if k in ("obs_mean", "obs_std")}, strict=False
    )
    bad = closed_loop_check(untrained, held_out, env_factory=lambda n, t: PointWorld(n, t))
    assert bad["reproduction_rate"] <= report["reproduction_rate"] - 0.3


@pytest.mark.slow
def test_default_minikitchen_run_uses_most_codes_and_reproduces_demos(tmp_path) -> None:
    """The default Stage-1 run on 600 MiniKitchen play trajectories (minutes; the measured
    numbers are in docs/design.md, "Training machinery"). The bounds guard against
    regressions; they are not targets."""
    train = generate_play_episodes(600, seed=0)
    # One thread: thread contention on a shared machine costs more than it gains.
    summary = pretrain(
        PretrainConfig(num_threads=1),
        train,
        FEATURE_NAMES,
        RunDir(tmp_path / "run"),
        resume=False,
        progress=False,
    )
    assert summary["val_codes_used"] >= 12
    model = SkillModel.load(tmp_path / "run" / "checkpoints" / "skill_model")
    demos = generate_play_episodes(200, seed=1)
    report = closed_loop_check(model, demos, subtask_names=SUBTASKS)
    assert report["reproduction_rate"] >= 0.55, report


def test_an_encoder_reading_ahead_trains_and_replays_point_world_demos(tmp_path) -> None:
    """With `encoder_steps` = 3h the windows, the prior refit's labels and the closed-loop
    check's codes all come from the longer context, the decoder still executes h steps, and
    the effect head (`effect_weight`) trains beside it."""
    run = RunDir(tmp_path / "run")
    cfg = tiny(steps=1000, batch_size=64, num_skills=8, encoder_hidden=32, decoder_hidden=32,
               eval_every=1000, checkpoint_every=10_000, val_fraction=0.0, encoder_steps=18,
               decoder_steps=4, effect_weight=1.0)
    pretrain(cfg, episodes(80), None, run, resume=False, progress=False)
    rows = read_metrics(run.file("metrics.csv"))
    effect = [float(r["value"]) for r in rows if r["name"] == "train/effect"]
    assert len(effect) > 10 and effect[-1] < effect[0]  # logged, and the head learns
    model = SkillModel.load(run.checkpoints / "skill_model")
    assert model.config.encoder_window == 18 and model.config.horizon == 6
    report = closed_loop_check(model, episodes(20, seed=99),
                               env_factory=lambda n, t: PointWorld(n, t))
    assert report["reproduction_rate"] >= 0.8, report


def test_decode_context_draws_the_decoders_steps_from_the_whole_context() -> None:
    rng = np.random.default_rng(0)

    def draw(cfg: PretrainConfig):
        window = SkillModelConfig.from_pretrain(cfg, 2, 2, None).decoder_window
        return pt_loop._decoder_steps(rng, cfg, window)

    short = draw(tiny(encoder_steps=18, decoder_steps=4))
    long = draw(tiny(encoder_steps=18, decoder_steps=4, decode_context=True))
    assert short.shape == long.shape == (32, 4)
    assert short.max() < 6 and long.max() >= 6 and long.max() < 18  # h = 6, context 18
    assert all(len(set(row.tolist())) == 4 for row in long)  # distinct steps per window
