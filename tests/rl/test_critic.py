"""The stacked twin factorised critic: members are independent critics, layer norm behaves."""

from __future__ import annotations

import torch

from skilltree.rl.critic import StackedLinear, TwinCritic, polyak_update


def _member_q(critic: TwinCritic, j: int, obs: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
    """Q of member j computed by hand from its slice of the stacked weights (no layer norm)."""
    def run(net, x):
        for mod in net:
            x = x @ mod.weight[j] + mod.bias[j, 0] if isinstance(mod, StackedLinear) else mod(x)
        return x

    trunk, emb = run(critic.phi, obs), run(critic.psi, codes)
    return trunk[:, :-1] @ emb.T + trunk[:, -1:]


def test_members_are_independent_factorised_critics() -> None:
    torch.manual_seed(0)
    critic = TwinCritic(5, 3, hidden=16, layers=2, embed_dim=6, code_hidden=8, layer_norm=False)
    obs, codes = torch.randn(7, 5), torch.randn(4, 3)
    q1, q2 = critic(obs, codes)
    assert q1.shape == q2.shape == (7, 4)
    torch.testing.assert_close(q1, _member_q(critic, 0, obs, codes))
    torch.testing.assert_close(q2, _member_q(critic, 1, obs, codes))
    assert not torch.allclose(q1, q2)  # initialised independently
    # Moving member 2's weights leaves member 1 untouched.
    with torch.no_grad():
        critic.phi[0].weight[1] += 1.0
    torch.testing.assert_close(critic(obs, codes)[0], q1)


def test_layer_norm_makes_the_trunk_invariant_to_its_first_layer_scale() -> None:
    torch.manual_seed(1)
    obs, codes = torch.randn(9, 5), torch.randn(4, 3)
    for layer_norm in (True, False):
        critic = TwinCritic(5, 3, hidden=16, layers=2, embed_dim=6, code_hidden=8,
                            layer_norm=layer_norm)
        before = critic(obs, codes)[0]
        with torch.no_grad():  # scale every pre-activation of the first hidden layer by 50
            critic.phi[0].weight.mul_(50.0)
            critic.phi[0].bias.mul_(50.0)
        after = critic(obs, codes)[0]
        assert torch.allclose(after, before, atol=1e-4) == layer_norm


def test_polyak_update_hand_values() -> None:
    target, source = [torch.tensor([0.0, 4.0])], [torch.tensor([2.0, 0.0])]
    polyak_update(target, source, 0.25)
    torch.testing.assert_close(target[0], torch.tensor([0.5, 3.0]))
