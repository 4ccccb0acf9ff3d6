"""MPO losses on hand-made numbers (fleet_ray.agents.mpo)."""
import math

import pytest
import torch
from torch.distributions import Categorical, Normal, kl_divergence

from fleet_ray.agents import mpo


def test_gaussian_kl_closed_form():
    # KL(N(0,1) || N(1,2)) = log 2 + (1 + 1) / 8 - 1/2
    kl = mpo.gaussian_kl(torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([1.0]), torch.tensor([2.0]))
    assert kl.item() == pytest.approx(math.log(2.0) + 0.25 - 0.5, abs=1e-6)
    g = torch.Generator().manual_seed(0)
    mp, mq = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    sp, sq = torch.rand(5, 3, generator=g) + 0.1, torch.rand(5, 3, generator=g) + 0.1
    ref = kl_divergence(Normal(mp, sp), Normal(mq, sq))
    assert torch.allclose(mpo.gaussian_kl(mp, sp, mq, sq), ref, atol=1e-5)
    assert torch.allclose(mpo.gaussian_kl(mp, sp, mp, sp), torch.zeros(5, 3), atol=1e-7)


def test_categorical_kl_closed_form():
    # p = [1/2, 1/2], q = [1/4, 3/4]: 1/2 log 2 + 1/2 log(2/3)
    kl = mpo.categorical_kl(torch.log(torch.tensor([0.5, 0.5])), torch.log(torch.tensor([0.25, 0.75])))
    assert kl.item() == pytest.approx(0.5 * math.log(2.0) + 0.5 * math.log(2.0 / 3.0), abs=1e-6)
    g = torch.Generator().manual_seed(1)
    lp, lq = torch.randn(4, 3, generator=g), torch.randn(4, 3, generator=g)
    assert torch.allclose(mpo.categorical_kl(lp, lq), kl_divergence(Categorical(logits=lp), Categorical(logits=lq)),
                          atol=1e-6)
    assert mpo.categorical_kl(torch.zeros(2, 0), torch.zeros(2, 0)).abs().sum() == 0  # absent part


def test_temperature_dual_value_and_gradient():
    # Q = [1, 3] for one state (M = 2), eta = 2, eps = 0.1.
    q = torch.tensor([[1.0], [3.0]])
    eta = torch.tensor(2.0, requires_grad=True)
    weights, loss, _ = mpo.estep_weights(q, eta, 0.1, torch.ones(1))
    lme = math.log((math.exp(0.5) + math.exp(1.5)) / 2.0)
    assert loss.item() == pytest.approx(2.0 * 0.1 + 2.0 * lme, abs=1e-6)
    w = [math.exp(0.5) / (math.exp(0.5) + math.exp(1.5)), math.exp(1.5) / (math.exp(0.5) + math.exp(1.5))]
    assert weights[:, 0].tolist() == pytest.approx(w, abs=1e-6)
    loss.backward()
    # d/deta [eta eps + eta lme(Q/eta)] = eps + lme - sum_j w_j Q_j / eta
    assert eta.grad.item() == pytest.approx(0.1 + lme - (w[0] * 1.0 + w[1] * 3.0) / 2.0, abs=1e-6)


def test_estep_weights_masked_states_do_not_count():
    q = torch.tensor([[1.0, 100.0], [3.0, -100.0]])
    eta = torch.tensor(2.0)
    _, loss_masked, _ = mpo.estep_weights(q, eta, 0.1, torch.tensor([1.0, 0.0]))
    _, loss_one, _ = mpo.estep_weights(q[:, :1], eta, 0.1, torch.ones(1))
    assert loss_masked.item() == pytest.approx(loss_one.item(), abs=1e-6)


def test_positive_dual_and_inverse():
    for v in (1e-3, 1.0, 10.0):
        assert mpo.positive(torch.tensor(mpo.inverse_positive(v))).item() == pytest.approx(v, rel=1e-4)
    assert mpo.positive(torch.tensor(-50.0)).item() > 0


def test_gaussian_mstep_moves_mean_towards_weighted_action_and_multiplier_follows_kl():
    mean = torch.zeros(1, 1, requires_grad=True)
    std = torch.ones(1, 1)
    actions = torch.tensor([[[-1.0]], [[1.0]]])  # M = 2 samples, B = 1, D = 1
    weights = torch.tensor([[0.1], [0.9]])
    alpha_m = torch.ones(1, requires_grad=True)
    alpha_s = torch.ones(1, requires_grad=True)
    loss, diag = mpo.gaussian_mstep_loss(mean, std, torch.zeros(1, 1), std, actions, weights, alpha_m, alpha_s,
                                         0.1, 0.001, torch.ones(1))
    loss.backward()
    assert mean.grad.item() < 0  # gradient descent raises the mean towards the heavily weighted +1
    assert diag["kl_mean"].item() == pytest.approx(0.0, abs=1e-7)
    assert alpha_m.grad.item() == pytest.approx(0.1, abs=1e-6)  # d/dalpha alpha (eps - KL), KL = 0


def test_categorical_mstep_kl_penalty_and_dual():
    logits = torch.tensor([[2.0, 0.0]], requires_grad=True)
    target = torch.zeros(1, 2)
    alpha = torch.tensor(1.0, requires_grad=True)
    actions = torch.tensor([[0], [1]])
    loss, diag = mpo.categorical_mstep_loss(logits, target, actions, torch.tensor([[0.5], [0.5]]), alpha, 0.1,
                                            torch.ones(1))
    kl = mpo.categorical_kl(target, logits.detach())
    assert diag["kl_discrete"].item() == pytest.approx(kl.item(), abs=1e-6)
    loss.backward()
    assert alpha.grad.item() == pytest.approx(0.1 - kl.item(), abs=1e-6)


def _group_loss(shift: float, tol: float = 0.0):
    mean, std, logits = torch.zeros(4, 1), torch.ones(4, 1), torch.zeros(4, 3)
    g_mean, g_std, g_logits = mean + shift, std * (1.0 + shift), logits + torch.tensor([shift, 0.0, -shift])
    return mpo.group_kl_loss(mean, std, logits, g_mean, g_std, g_logits, 0.8, 0.6, tol, tol, torch.ones(4))


def test_group_kl_zero_when_equal_and_grows_with_separation():
    loss0, d0 = _group_loss(0.0)
    assert loss0.item() == pytest.approx(0.0, abs=1e-7)
    assert d0["kl_group_c"].item() == pytest.approx(0.0, abs=1e-7)
    assert d0["kl_group_d"].item() == pytest.approx(0.0, abs=1e-7)
    losses = [_group_loss(s)[0].item() for s in (0.1, 0.3, 0.6, 1.0)]
    assert all(b > a > 0 for a, b in zip(losses, losses[1:]))
    # Eq. (agent) weighting: lambda_c KL_c + lambda_d KL_d
    loss, d = _group_loss(0.5)
    assert loss.item() == pytest.approx(0.8 * d["kl_group_c"].item() + 0.6 * d["kl_group_d"].item(), rel=1e-6)


def test_group_kl_tolerance_is_a_free_band():
    loss, d = _group_loss(0.1, tol=0.05)
    assert d["kl_group_c"].item() < 0.05 and d["kl_group_d"].item() < 0.05
    assert loss.item() == 0.0
    loss, d = _group_loss(1.0, tol=0.05)
    expected = 0.8 * (d["kl_group_c"].item() - 0.05) + 0.6 * (d["kl_group_d"].item() - 0.05)
    assert loss.item() == pytest.approx(expected, rel=1e-6)


def test_group_kl_penalty_form_always_acts_on_the_gear_kl_and_the_torque_mean():
    """The fixed-weight form: lambda_d KL_d + lambda_c (mu_i - mu_g)^2 / (2 sigma_i^2), on hand-made numbers,
    non-zero where the band form is inside its free band, blind to the group's std."""
    mean, std, logits = torch.zeros(2, 1), torch.full((2, 1), 0.5), torch.zeros(2, 3)
    g_logits = torch.log(torch.tensor([[0.4, 0.3, 0.3]])).expand(2, 3)
    kl_d = 0.4 * math.log(0.4 / (1 / 3)) + 2 * 0.3 * math.log(0.3 / (1 / 3))  # KL(pi_g || pi_i), uniform pi_i
    for g_std in (0.5, 2.0):  # the group's std does not enter the mean part
        loss, d = mpo.group_kl_loss(mean, std, logits, mean + 0.1, torch.full((2, 1), g_std), g_logits, 0.1, 0.2,
                                    0.05, 0.05, torch.ones(2), form="penalty")
        assert loss.item() == pytest.approx(0.2 * kl_d + 0.1 * 0.1 ** 2 / (2 * 0.25), rel=1e-5)
        assert d["group_active"].item() == 1.0
    band, d = mpo.group_kl_loss(mean, std, logits, mean + 0.1, std, g_logits, 0.1, 0.2, 0.05, 0.05, torch.ones(2))
    assert d["kl_group_d"].item() < 0.05 and band.item() == 0.0 and d["group_active"].item() == 0.0
    with pytest.raises(ValueError, match="'huber'"):
        mpo.group_kl_loss(mean, std, logits, mean, std, logits, 0.1, 0.2, 0.0, 0.0, torch.ones(2), form="huber")


def test_group_pull_is_the_gradient_norm_ratio_at_the_outputs():
    from fleet_ray.agents.learner import group_pull
    mean = torch.ones(3, 1, requires_grad=True)
    loss_g = (2.0 * mean).sum()   # gradient 2 per state
    loss_m = (0.5 * mean).sum()   # gradient 0.5 per state
    assert group_pull(loss_g, loss_m, (mean,)).item() == pytest.approx(4.0)
    assert group_pull(loss_g * 0.0, loss_m, (mean,)).item() == 0.0  # an inactive group term pulls nothing


def test_group_kl_gradient_reaches_only_the_agent():
    mean = torch.zeros(2, 1, requires_grad=True)
    g_mean = torch.ones(2, 1, requires_grad=True)
    loss, _ = mpo.group_kl_loss(mean, torch.ones(2, 1), torch.zeros(2, 0), g_mean, torch.ones(2, 1),
                                torch.zeros(2, 0), 0.8, 0.6, 0.0, 0.0, torch.ones(2))
    loss.backward()
    assert mean.grad.abs().sum() > 0 and g_mean.grad is None


def test_step_bound_scale_halves_at_the_halflife_and_is_one_when_off():
    assert mpo.step_bound_scale(0, 800.0) == 1.0
    assert mpo.step_bound_scale(800, 800.0) == 0.5
    assert mpo.step_bound_scale(2400, 800.0) == 0.25
    assert mpo.step_bound_scale(10**6, 0.0) == 1.0
    with pytest.raises(ValueError, match="halflife"):
        mpo.step_bound_scale(5, -1.0)
