"""The protocol's seed families never meet: for every development and table seed, training,
validation, development evaluation, distillation, DAgger, explanation and test start states are
drawn from different generator seeds."""

from __future__ import annotations

import itertools
from dataclasses import replace

import pytest

from skilltree import protocol
from skilltree.cli import main
from skilltree.config import build_config
from skilltree.config.evaluate import EvaluateConfig
from skilltree.config.run import config_problems


def test_development_and_table_seeds_are_disjoint() -> None:
    assert not set(protocol.DEVELOPMENT_SEEDS) & set(protocol.TABLE_SEEDS)


def test_every_role_has_its_own_start_states_for_every_seed() -> None:
    seeds = [*protocol.DEVELOPMENT_SEEDS, *protocol.TABLE_SEEDS]
    by_role: dict[str, set[int]] = {}
    for s in seeds:
        for role, values in protocol.role_seeds(s).items():
            by_role.setdefault(role, set()).update(values)
    for (a, sa), (b, sb) in itertools.combinations(by_role.items(), 2):
        assert not sa & sb, f"{a} and {b} share start-state seeds {sorted(sa & sb)[:5]}"


def test_dagger_rounds_stay_below_the_explanation_seeds() -> None:
    last = protocol.dagger_seed(max(protocol.TABLE_SEEDS), protocol.MAX_DAGGER_ROUNDS + 1)
    assert last < protocol.EXPLAIN_EPISODE_OFFSET


def test_the_splits_map_to_their_offsets() -> None:
    assert protocol.evaluation_offset("development") == protocol.DEVELOPMENT_OFFSET
    assert protocol.evaluation_offset("test") == protocol.TEST_OFFSET


def test_the_final_table_reads_its_split() -> None:
    assert EvaluateConfig().start_seed(3) == 3 + protocol.DEVELOPMENT_OFFSET
    assert EvaluateConfig(split="test").start_seed(101) == 101 + protocol.TEST_OFFSET
    assert EvaluateConfig(seed_offset=7).start_seed(3) == 10  # an explicit offset wins


@pytest.mark.parametrize(("seed", "split", "ok"), [
    (0, "development", True), (101, "test", True), (101, "development", False),
    (0, "test", False)])
def test_test_states_and_table_seeds_go_together(seed, split, ok) -> None:
    cfg = build_config("minikitchen-mkbl", "tiny")
    cfg = replace(cfg, seed=seed, evaluate=replace(cfg.evaluate, split=split))
    problems = [p for p in config_problems(cfg) if "reserved" in p]
    assert (problems == []) == ok, problems


def test_the_cli_refuses_a_table_seed_in_development(tmp_path, capsys) -> None:
    assert main(["train", "--seed", "102", "--runs-root", str(tmp_path)]) == 1
    assert "seed 102 is reserved for final tables" in capsys.readouterr().err
