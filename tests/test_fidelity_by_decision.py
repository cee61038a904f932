"""`benchmarks/fidelity_by_decision.py`: a tree's held-out agreement per decision index, on the
held-out split the fit used."""

from __future__ import annotations

import json

import numpy as np

from skilltree.distill import DistillConfig, HighLevelDataset, fit_distilled_tree
from skilltree.runs import RunDir
from tests.benchmark_scripts import load_benchmark

fbd = load_benchmark("fidelity_by_decision")


def test_agreement_per_decision_on_the_fits_own_heldout_split(tmp_path) -> None:
    # 20 trajectories of 3 decisions: at decisions 1 and 2 the state tells the skill (x = 0 ->
    # skill 0, x = 1 -> skill 1); at decision 3 the state is always x = 2 and the skill is the
    # trajectory's parity, which no tree can tell apart.
    n = 20
    x = np.tile([0.0, 1.0, 2.0], n)[:, None]
    skill = np.stack([[0, 1, t % 2] for t in range(n)]).ravel()
    data = HighLevelDataset(states=x, labels=skill, trajectory_ids=np.repeat(np.arange(n), 3),
                            completed=np.full(n, 3), policy_probs=np.eye(2)[skill] * 0.9 + 0.05)
    cfg = DistillConfig(dc_threshold=2, heldout_fraction=0.25, seed=3, criterion="gini")
    tree, report = fit_distilled_tree(data, ["x"], ["a", "b"], cfg)
    run = RunDir(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    data.save(run.checkpoints / "distill_rollouts.safetensors")
    tree.save(run.checkpoints / "distilled_DCD.json")
    (run.path / "distill.json").write_text(json.dumps({"variants": {"DC+D": {
        **report, "dc_threshold_used": 2, "checkpoint": "checkpoints/distilled_DCD.json"}}}))
    (run.path / "config.json").write_text(json.dumps({"seed": 3,
                                                      "distill": {"heldout_fraction": 0.25}}))

    out = fbd.by_decision(run, ["DC+D"], decisions=4)["DC+D"]
    assert out["heldout"] == report["fidelity"]  # the same split and tree as the fit's
    assert out["n_heldout_trajectories"] == 5
    first, second, third, fourth = out["by_decision"]
    assert first == second == 1.0 and fourth is None
    # every trajectory passes the cleaning, so the fit's held-out split is the plain one
    _, heldout = data.split_by_trajectory(0.25, np.random.default_rng(3))
    leaf = int(tree.predict(np.array([[2.0]]))[0])
    parity = heldout.most_likely()[heldout.decision_index() == 2]
    assert third == float(np.mean(parity == leaf)) and third < 1.0
    line = fbd.markdown({"run": {"DC+D": out}}, 4).splitlines()[2]
    assert line.startswith("| run | DC+D | gini | 5 | 1.00 | 1.00 |")
    assert line.endswith(f" | - | {out['heldout']:.3f} |")
