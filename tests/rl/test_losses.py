"""Stage 2 losses against hand-computed values on tiny cases."""

from __future__ import annotations

import math

import pytest
import torch

from skilltree.rl import losses

LN = math.log
# One state, K = 2: pi = (0.25, 0.75), prior = (0.5, 0.5), Q = (1, 2), alpha = 0.5.
KL = 0.25 * LN(0.25 / 0.5) + 0.75 * LN(0.75 / 0.5)  # 0.1308120...
EQ = 0.25 * 1 + 0.75 * 2  # 1.75


def _case():
    log_pi = torch.log(torch.tensor([[0.25, 0.75]]))
    log_prior = torch.log(torch.tensor([[0.5, 0.5]]))
    q = torch.tensor([[1.0, 2.0]])
    return log_pi, log_prior, q


def test_kl_and_entropy_hand_computed() -> None:
    log_pi, log_prior, _ = _case()
    assert KL == pytest.approx(0.1308120, abs=1e-6)
    assert losses.kl_to_prior(log_pi, log_prior).item() == pytest.approx(KL, rel=1e-6)
    assert losses.entropy(log_pi).item() == pytest.approx(-(0.25 * LN(0.25) + 0.75 * LN(0.75)))


def test_kl_is_zero_when_policy_equals_prior() -> None:
    log_p = torch.log_softmax(torch.randn(5, 4, generator=torch.Generator().manual_seed(0)), -1)
    torch.testing.assert_close(losses.kl_to_prior(log_p, log_p), torch.zeros(5))
    # and the target/policy losses then reduce to the plain expectations of Q
    q = torch.randn(5, 4)
    torch.testing.assert_close(losses.soft_value(log_p, log_p, q, 3.0), (log_p.exp() * q).sum(1))


def test_policy_loss_hand_computed() -> None:
    log_pi, log_prior, q = _case()
    # sum_k pi [alpha (log pi - log p) - Q] = alpha KL - E_pi Q
    expected = 0.5 * KL - EQ  # -1.684594
    assert losses.policy_loss(log_pi, log_prior, q, 0.5).item() == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(-1.684594, abs=1e-6)


def test_policy_loss_is_a_batch_mean_and_prefers_high_q() -> None:
    log_prior = torch.log(torch.full((2, 3), 1 / 3))
    q = torch.tensor([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])
    logits = torch.zeros(2, 3, requires_grad=True)
    loss = losses.policy_loss(torch.log_softmax(logits, -1), log_prior, q, 0.1)
    # at the uniform policy = prior: loss = -mean(E Q) = -(1/3 + 2/3) / 2
    assert loss.item() == pytest.approx(-0.5, rel=1e-6)
    loss.backward()
    # the gradient step raises the logit of the best skill in each state
    assert logits.grad[0].argmin().item() == 1 and logits.grad[1].argmin().item() == 0


def test_soft_target_bootstraps_on_truncation_not_termination() -> None:
    log_pi, log_prior, q = _case()
    log_pi, log_prior, q = (t.expand(3, 2) for t in (log_pi, log_prior, q))
    reward = torch.tensor([1.0, 1.0, 1.0])
    terminated = torch.tensor([False, True, False])  # row 2 stands for a truncated transition
    discount = torch.tensor([0.9, 0.9, 0.5])
    y = losses.soft_target(reward, terminated, discount, log_pi, log_prior, q, 0.5)
    v = EQ - 0.5 * KL  # 1.684594
    torch.testing.assert_close(y, torch.tensor([1 + 0.9 * v, 1.0, 1 + 0.5 * v]))


def test_step_discount_per_high_level_step() -> None:
    d = losses.step_discount(0.99, torch.tensor([10, 5, 0]), horizon=10)
    torch.testing.assert_close(d, torch.tensor([0.99, 0.99**0.5, 1.0]))


def test_critic_loss_sums_twin_mse() -> None:
    y = torch.tensor([1.0, 2.0])
    q1, q2 = torch.tensor([0.0, 2.0]), torch.tensor([1.0, 4.0])
    assert losses.critic_loss((q1, q2), y).item() == pytest.approx(0.5 + 2.0)


@pytest.mark.parametrize("kl, direction", [(2.0, +1), (1.0, -1)])
def test_alpha_rises_above_and_falls_below_target(kl: float, direction: int) -> None:
    log_alpha = torch.tensor(0.0, requires_grad=True)
    opt = torch.optim.SGD([log_alpha], lr=0.1)
    loss = losses.alpha_loss(log_alpha, torch.tensor([kl, kl]), delta=1.5)
    loss.backward()
    assert log_alpha.grad.item() == pytest.approx(1.5 - kl)
    opt.step()
    assert math.copysign(1, log_alpha.item()) == direction
    assert log_alpha.item() == pytest.approx(-0.1 * (1.5 - kl))


def test_alpha_loss_does_not_differentiate_kl() -> None:
    kl = torch.tensor([2.0], requires_grad=True)
    log_alpha = torch.tensor(0.3, requires_grad=True)
    losses.alpha_loss(log_alpha, kl, 1.5).backward()
    assert kl.grad is None
