"""`run_all` trusts a finished stage only while its recorded artifacts read back as written: a
damaged one makes that stage, and every stage after it, run again."""

from __future__ import annotations

from skilltree.config import build_config
from skilltree.io import write_json
from skilltree.pipeline import run as pipeline_run
from skilltree.pipeline.artifacts import prepare


def test_a_damaged_artifact_reruns_its_stage_and_the_later_ones(tmp_path, monkeypatch, capsys):
    calls: list[str] = []

    def fake(stage: str):
        def run(cfg):
            calls.append(stage)
            rd = prepare(cfg)
            out = rd.file(f"{stage}.out.json")
            write_json(out, {"stage": stage})
            rd.mark_done(stage, cfg.stage_fingerprint(stage), artifacts=[out])
            return {}
        return run

    monkeypatch.setattr(pipeline_run, "STAGES", {s: fake(s) for s in pipeline_run.STAGES})
    cfg = build_config("minikitchen-mkbl", "tiny", {"runs_root": str(tmp_path)})
    pipeline_run.run_all(cfg)
    assert calls == list(pipeline_run.STAGES)
    calls.clear()
    pipeline_run.run_all(cfg)
    assert calls == []  # everything finished and intact
    damaged = cfg.run_dir_path / "train.out.json"
    damaged.write_text(damaged.read_text().replace("train", "tr4in"))
    capsys.readouterr()
    pipeline_run.run_all(cfg)
    assert calls == ["train", "distill", "evaluate", "explain"]
    assert "content differs from when it was written" in capsys.readouterr().out
