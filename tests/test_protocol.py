"""The protocol's seed families never meet: for every development and table seed, training,
validation, development evaluation, distillation, DAgger, explanation and test start states are
drawn from different generator seeds."""

from __future__ import annotations

import itertools

from skilltree import protocol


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
