"""Group-policy distillation by advantage-weighted regression as pure tensor functions.

Paper Section 3.2. Shapes: a leading agent axis N and a state axis B where it matters; the
continuous part is a diagonal Gaussian over n_cont dims (summed), the discrete part a
categorical over n_disc choices. An absent part (size 0) contributes 0.
"""
from __future__ import annotations

import math

import torch

_LOG_2PI = math.log(2.0 * math.pi)


def categorical_cross_entropy(p_agent: torch.Tensor, g_logits: torch.Tensor,
                              agent_logits: bool = False) -> torch.Tensor:
    """-sum_a pi_i(a|s) log pi_g(a|s) over the full distribution, [..., n_disc] -> [...].

    Paper Eq. (reg_disc). `p_agent` holds the agent's probabilities, or its logits when
    `agent_logits` is true; the target is the whole softmax, not a one-hot of the chosen gear.
    """
    p = torch.softmax(p_agent, dim=-1) if agent_logits else p_agent
    return -(p * torch.log_softmax(g_logits, dim=-1)).sum(-1)


def gaussian_cross_entropy(mu_i: torch.Tensor, sigma_i: torch.Tensor, mu_g: torch.Tensor,
                           sigma_g: torch.Tensor) -> torch.Tensor:
    """Closed-form cross-entropy H(N(mu_i, sigma_i), N(mu_g, sigma_g)), summed over dims.

    Paper Eq. (reg_cont): 1/2 log(2 pi sigma_g^2) + (sigma_i^2 + (mu_i - mu_g)^2) / (2 sigma_g^2).
    """
    ce = 0.5 * _LOG_2PI + torch.log(sigma_g) + (sigma_i ** 2 + (mu_i - mu_g) ** 2) / (2.0 * sigma_g ** 2)
    return ce.sum(-1)


def state_value(q_samples: torch.Tensor) -> torch.Tensor:
    """V_i(s) = 1/M sum_j Q_i(s, a_j) over the last axis (the M sampled actions).

    Paper Eq. (value). Accumulated in float64 so that M large finite float32 values cannot
    overflow the sum; the result (a mean, so within the inputs' range) keeps the input dtype.
    """
    return q_samples.double().mean(-1).to(q_samples.dtype)


def log_advantage_weights(q_greedy: torch.Tensor, v: torch.Tensor, beta: float) -> torch.Tensor:
    """log zeta = (Q_i(s, a_g) - V_i(s)) / beta, in float64 (exact for any finite float32 Q, V).

    Paper Eq. (advantage), in log space.
    """
    return (q_greedy.double() - v.double()) / float(beta)


def advantage_weights(q_greedy: torch.Tensor, v: torch.Tensor, beta: float,
                      mask: torch.Tensor | None = None) -> torch.Tensor:
    """zeta = exp((Q_i(s, a_g) - V_i(s)) / beta), rescaled by one constant to mean 1.

    Paper Eq. (advantage). zeta_{i,s} / mean_{j,s'} zeta_{j,s'} = (N B) softmax(log zeta) over
    every agent and state at once, computed in float64 as exp(log zeta - max) / sum(...): every
    exponent is <= 0 and the sum is >= 1, so the result is finite (in [0, N B]) for all finite
    critic values. The rescaling is one positive constant for the whole loss of
    Eq. (regression), so the minimiser, and every agent's and state's relative weight, are the
    paper's; only the loss scale changes (to which Adam is invariant up to its epsilon).
    `mask` (bool, same shape) marks valid entries; masked-out entries get weight 0.
    """
    logw = log_advantage_weights(q_greedy, v, beta)
    if mask is None:
        mask = torch.ones_like(logw, dtype=torch.bool)
    logw = logw.masked_fill(~mask, -math.inf)
    count = mask.sum().clamp_min(1).double()
    w = torch.exp(logw - logw.max())
    w = w / w.sum() * count
    return w.to(q_greedy.dtype)


def group_regression_loss(zeta: torch.Tensor, ce_disc: torch.Tensor, ce_cont: torch.Tensor) -> torch.Tensor:
    """sum_i E_s[zeta_i(s) (L_d,i(s) + L_c,i(s))] for [N, B] tensors: paper Eq. (regression)."""
    return (zeta * (ce_disc + ce_cont)).mean(-1).sum()


