"""The distillation maths on hand-made numbers (paper Eqs. reg_disc, reg_cont, value, advantage, regression)."""
import math

import numpy as np
import pytest
import torch
from torch.distributions import Categorical, Normal, kl_divergence

from fleet_ray.sharing.distill import (advantage_weights, categorical_cross_entropy, gaussian_cross_entropy,
                                       group_regression_loss, state_value)


def test_categorical_cross_entropy_uses_the_full_distribution():
    p = torch.tensor([[0.2, 0.3, 0.5]])
    q = torch.tensor([[0.1, 0.2, 0.7]])
    expected = -(0.2 * math.log(0.1) + 0.3 * math.log(0.2) + 0.5 * math.log(0.7))
    got = categorical_cross_entropy(p, torch.log(q) + 7.0)  # logits up to a constant
    assert got.item() == pytest.approx(expected, rel=1e-6)
    # the same from the agent's logits
    got_logits = categorical_cross_entropy(torch.log(p) - 3.0, torch.log(q), agent_logits=True)
    assert got_logits.item() == pytest.approx(expected, rel=1e-6)
    # not the one-hot of the most likely gear: that would be -log 0.7 here
    assert abs(got.item() + math.log(0.7)) > 0.5
    # minimised (= entropy of p) when the group matches the agent
    assert categorical_cross_entropy(p, torch.log(p)).item() == pytest.approx(Categorical(probs=p).entropy().item(), rel=1e-6)


def test_gaussian_cross_entropy_closed_form():
    mu_i, s_i, mu_g, s_g = 0.3, 0.5, -0.2, 0.7
    expected = 0.5 * math.log(2 * math.pi * s_g ** 2) + (s_i ** 2 + (mu_i - mu_g) ** 2) / (2 * s_g ** 2)
    t = lambda x: torch.tensor([[x]])
    assert gaussian_cross_entropy(t(mu_i), t(s_i), t(mu_g), t(s_g)).item() == pytest.approx(expected, rel=1e-6)
    # = H(p) + KL(p || q), summed over independent dims
    mi, si = torch.tensor([[0.3, -0.4]]), torch.tensor([[0.5, 0.2]])
    mg, sg = torch.tensor([[-0.2, 0.1]]), torch.tensor([[0.7, 0.3]])
    ref = (Normal(mi, si).entropy() + kl_divergence(Normal(mi, si), Normal(mg, sg))).sum(-1)
    assert torch.allclose(gaussian_cross_entropy(mi, si, mg, sg), ref, atol=1e-6)
    # an absent continuous part contributes nothing
    e = torch.zeros(4, 0)
    assert torch.equal(gaussian_cross_entropy(e, e, e, e), torch.zeros(4))


def test_state_value_is_the_mean_over_sampled_actions_and_cannot_overflow():
    q = torch.tensor([[1.0, 2.0, 6.0], [-3.0, 0.0, 0.0]])
    assert torch.allclose(state_value(q), torch.tensor([3.0, -1.0]))
    big = torch.full((2, 30), 3.0e38)  # a float32 sum of these overflows; the mean does not
    assert torch.isfinite(state_value(big)).all() and state_value(big).dtype == torch.float32


def test_advantage_weights_equal_exp_advantage_over_beta_up_to_one_constant():
    q_g = torch.tensor([[1.0, 0.5], [2.0, -1.0]])
    v = torch.tensor([[0.0, 1.0], [0.5, -1.5]])
    beta = 0.8
    zeta = np.exp((q_g.numpy().astype(np.float64) - v.numpy()) / beta)
    w = advantage_weights(q_g, v, beta)
    assert np.allclose(w.numpy(), zeta / zeta.mean(), rtol=1e-6)
    assert w.mean().item() == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("scale", [1e6, 3.0e38])
def test_advantage_weights_finite_for_huge_critic_values(scale):
    q_g = torch.tensor([[scale, -scale, 0.0], [0.5 * scale, scale, -scale]])
    v = torch.tensor([[-scale, scale, 0.0], [0.0, -scale, scale]])
    w = advantage_weights(q_g, v, 0.8)
    assert torch.isfinite(w).all() and (w >= 0).all()
    assert w.sum().item() == pytest.approx(6.0, rel=1e-5)
    # the largest advantage (2 * scale, at [0, 0] and [1, 1]) takes all the weight, shared equally
    assert w[0, 0].item() == pytest.approx(3.0, rel=1e-5) and w[1, 1].item() == pytest.approx(3.0, rel=1e-5)


def test_advantage_weights_mask_zeroes_padding():
    q_g, v = torch.tensor([[1.0, 9.0]]), torch.zeros(1, 2)
    w = advantage_weights(q_g, v, 0.8, mask=torch.tensor([[True, False]]))
    assert w.tolist() == [[1.0, 0.0]]


def test_group_regression_loss_is_the_advantage_weighted_sum_over_agents():
    zeta = torch.tensor([[1.0, 3.0], [0.5, 0.5]])
    ce_d = torch.tensor([[1.0, 2.0], [4.0, 0.0]])
    ce_c = torch.tensor([[0.5, 0.0], [0.0, 2.0]])
    expected = (1.0 * 1.5 + 3.0 * 2.0) / 2 + (0.5 * 4.0 + 0.5 * 2.0) / 2
    assert group_regression_loss(zeta, ce_d, ce_c).item() == pytest.approx(expected)
