"""Retrace targets on hand-made numbers (fleet_ray.agents.retrace)."""
import numpy as np
import pytest
import torch

from fleet_ray.agents.retrace import retrace_targets

GAMMA = 0.9


def _inputs(N=3, T=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = torch.randn(N, T, generator=g)
    v = torch.randn(N, T, generator=g)
    q_next = torch.randn(N, T, generator=g)
    return r, torch.full((N, T), GAMMA), v, q_next


def test_equals_n_step_return_on_policy_lambda_one():
    r, d, v, _ = _inputs()
    q_next = v.clone()  # on-policy with V(s') = Q'(s', a'): the corrections cancel
    out = retrace_targets(r, d, v, q_next, torch.zeros_like(r), torch.ones_like(r), 1.0)
    T = r.shape[1]
    for t in range(T):
        ret = sum(GAMMA ** (k - t) * r[:, k] for k in range(t, T)) + GAMMA ** (T - t) * v[:, T - 1]
        assert torch.allclose(out[:, t], ret, atol=1e-5)


def _reference(r, d, v, q_next, log_ratio, cont, lam):
    """Munos et al. 2016 in its sum form: G_t = Q'_t + sum_s gamma^(s-t) (prod c) delta_s (numpy loops)."""
    r, d, v, qn, lr, cont = (x.numpy().astype(np.float64) for x in (r, d, v, q_next, log_ratio, cont))
    N, T = r.shape
    # Q'(s_t, a_t) for t >= 1 is q_next[:, t-1]; for t = 0 it cancels (use 0).
    qt = np.concatenate([np.zeros((N, 1)), qn[:, :-1]], 1)
    out = np.zeros((N, T))
    for n in range(N):
        for t in range(T):
            total, trace = qt[n, t], 1.0
            for s in range(t, T):
                delta = r[n, s] + d[n, s] * v[n, s] - qt[n, s]
                total += trace * delta
                if s == T - 1 or cont[n, s] == 0:
                    break
                trace *= d[n, s] * lam * min(1.0, np.exp(lr[n, s]))
            out[n, t] = total
    return out


def test_matches_sum_form_with_truncated_traces_and_cuts():
    r, d, v, q_next = _inputs(N=4, seed=3)
    g = torch.Generator().manual_seed(4)
    log_ratio = torch.randn(r.shape, generator=g)  # some ratios > 1 (truncated to 1), some < 1
    cont = torch.ones_like(r)
    cont[1, 2] = 0.0  # an episode boundary inside sequence 1
    d = d.clone()
    d[2, 3] = 0.0  # a termination inside sequence 2
    cont[2, 3] = 0.0
    out = retrace_targets(r, d, v, q_next, log_ratio, cont, 0.8)
    ref = _reference(r, d, v, q_next, log_ratio, cont, 0.8)
    assert np.allclose(out.numpy(), ref, atol=1e-5)


def test_zero_trace_gives_one_step_td_and_cut_ignores_tail():
    r, d, v, q_next = _inputs()
    out = retrace_targets(r, d, v, q_next, torch.full_like(r, -1e9), torch.ones_like(r), 1.0)
    assert torch.allclose(out, r + GAMMA * v, atol=1e-6)
    cont = torch.zeros_like(r)
    q_nan = torch.full_like(r, float("nan"))  # unused values behind a cut must not leak (not even NaN)
    out = retrace_targets(r, d, v, q_nan, torch.zeros_like(r), cont, 1.0)
    assert torch.allclose(out, r + GAMMA * v, atol=1e-6)


def test_ratio_above_one_is_truncated_and_lambda_scales():
    r, d, v, q_next = _inputs(N=1, T=2)
    big = torch.full_like(r, 5.0)  # pi/mu = e^5, truncated to 1
    one = torch.zeros_like(r)
    cont = torch.ones_like(r)
    assert torch.allclose(retrace_targets(r, d, v, q_next, big, cont, 1.0),
                          retrace_targets(r, d, v, q_next, one, cont, 1.0))
    out = retrace_targets(r, d, v, q_next, one, cont, 0.5)
    g1 = r[0, 1] + GAMMA * v[0, 1]
    expected = r[0, 0] + GAMMA * (v[0, 0] + 0.5 * (g1 - q_next[0, 0]))
    assert out[0, 0].item() == pytest.approx(expected.item(), abs=1e-6)
