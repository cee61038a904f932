"""Pure VQ functions against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from skilltree.models import vq


def test_nearest_code_hand_example() -> None:
    codebook = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    z_e = torch.tensor([[0.4, 0.0], [0.6, 0.1], [0.1, 1.2], [-3.0, -3.0]])
    assert vq.nearest_code(z_e, codebook).tolist() == [0, 1, 2, 0]
    d = vq.squared_distances(z_e[:1], codebook)
    torch.testing.assert_close(d, torch.tensor([[0.16, 0.36, 4.16]]))


def test_straight_through_forward_value_and_gradients() -> None:
    z_e = torch.tensor([[2.0, 2.5]], requires_grad=True)  # nearer to (3, 3) than to (0, 0)
    codebook = torch.tensor([[0.0, 0.0], [3.0, 3.0]], requires_grad=True)
    idx = vq.nearest_code(z_e, codebook)
    z = vq.straight_through(z_e, codebook[idx])
    torch.testing.assert_close(z, torch.tensor([[3.0, 3.0]]))
    (z * torch.tensor([[5.0, -7.0]])).sum().backward()
    # Identity to the encoder, nothing to the codebook through this path.
    torch.testing.assert_close(z_e.grad, torch.tensor([[5.0, -7.0]]))
    assert codebook.grad is None


def test_codebook_and_commitment_losses_hand_computed() -> None:
    z_e = torch.tensor([[1.0, 2.0], [0.0, -1.0]], requires_grad=True)
    z_q = torch.tensor([[0.0, 0.0], [1.0, 1.0]], requires_grad=True)
    # mean of squared differences: (1 + 4 + 1 + 4) / 4 = 2.5
    cb = vq.codebook_loss(z_e, z_q)
    commit = vq.commitment_loss(z_e, z_q)
    assert cb.item() == pytest.approx(2.5)
    assert commit.item() == pytest.approx(2.5)
    cb.backward()
    assert z_e.grad is None  # the codebook loss does not move the encoder
    torch.testing.assert_close(z_q.grad, 2 * (z_q - z_e).detach() / 4)
    z_q.grad = None
    commit.backward()
    assert z_q.grad is None  # the commitment loss does not move the codes
    torch.testing.assert_close(z_e.grad, 2 * (z_e - z_q).detach() / 4)


def test_perplexity_and_counts() -> None:
    assert vq.perplexity(torch.arange(8), 8).item() == pytest.approx(8.0)
    assert vq.perplexity(torch.zeros(10, dtype=torch.long), 8).item() == pytest.approx(1.0)
    # p = (1/2, 1/4, 1/4): H = 1.5 ln 2, exp(H) = 2^1.5
    idx = torch.tensor([0, 0, 1, 2])
    assert vq.perplexity(idx, 4).item() == pytest.approx(2**1.5, rel=1e-6)
    assert vq.code_counts(idx, 4).tolist() == [2, 1, 1, 0]
    assert math.isfinite(vq.perplexity(torch.tensor([], dtype=torch.long), 4).item())


def test_revive_dead_codes_resets_only_dead_codes_onto_candidates() -> None:
    codebook = torch.tensor([[0.0, 0.0], [9.0, 9.0], [1.0, 1.0], [-9.0, 9.0]])
    since = torch.tensor([0, 500, 100, 101])
    candidates = torch.tensor([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    before = codebook.clone()
    gen = torch.Generator().manual_seed(0)
    new, revived = vq.revive_dead_codes(codebook, since, candidates, 100, 0.0, gen)
    assert revived.tolist() == [False, True, False, True]  # 100 is not "more than 100"
    torch.testing.assert_close(codebook, before)  # pure
    torch.testing.assert_close(new[[0, 2]], before[[0, 2]])
    rows = {tuple(r) for r in new[[1, 3]].tolist()}
    assert len(rows) == 2 and rows <= {tuple(c) for c in candidates.tolist()}
    # Noise is added around the candidate.
    gen = torch.Generator().manual_seed(0)
    noisy, _ = vq.revive_dead_codes(codebook, since, candidates[:1], 100, 0.1, gen)
    assert (noisy[[1, 3]] - candidates[0]).abs().max() < 0.5
    assert not torch.equal(noisy[1], noisy[3])


def test_revival_undoes_a_constructed_collapse() -> None:
    """All data maps to code 0; after revival the same data spreads over several codes."""
    gen = torch.Generator().manual_seed(1)
    z_e = torch.randn(256, 3, generator=gen)
    codebook = torch.full((8, 3), 100.0)
    codebook[0] = 0.0
    since = torch.zeros(8, dtype=torch.long)
    for _ in range(60):  # 60 steps in which only code 0 is selected
        used = vq.code_counts(vq.nearest_code(z_e, codebook), 8) > 0
        since += 1
        since[used] = 0
    assert vq.nearest_code(z_e, codebook).unique().tolist() == [0]
    new, revived = vq.revive_dead_codes(codebook, since, z_e, 50, 0.01, gen)
    assert revived.sum() == 7
    assert vq.nearest_code(z_e, new).unique().numel() == 8
    assert vq.perplexity(vq.nearest_code(z_e, new), 8) > 3.0
