"""Hybrid MPO losses as pure functions (paper Appendix A; Abdolmaleki et al. 2018; Neunert et al. 2020).

Shapes: M sampled actions per state, B states, D continuous dims, K categories. A `mask [B]`
(1 = use the state) lets the learner drop terminal states; every mean over states is masked.
Every loss returns `(loss, diagnostics)` where diagnostics are detached scalar tensors.
An absent action part (D = 0 or K = 0) gives zero loss terms.
"""
from __future__ import annotations

import math

import torch
from torch.nn import functional as F

Diag = dict[str, torch.Tensor]
_LOG_2PI = math.log(2.0 * math.pi)


def positive(param: torch.Tensor) -> torch.Tensor:
    """A dual variable kept positive: softplus of its free parameter (Acme's projection)."""
    return F.softplus(param) + 1e-8


def inverse_positive(value: float) -> float:
    """The free parameter whose `positive` is `value` (for initialisation)."""
    return value + math.log(-math.expm1(-value))


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the last axis (states) of x [..., B] with weights mask [B]."""
    return (x * mask).sum(-1) / mask.sum().clamp_min(1.0)


def gaussian_log_prob(a: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Per-dimension log N(a | mean, std); broadcasts, returns [..., D]."""
    return -0.5 * ((a - mean) / std) ** 2 - torch.log(std) - 0.5 * _LOG_2PI


def gaussian_kl(mean_p: torch.Tensor, std_p: torch.Tensor, mean_q: torch.Tensor, std_q: torch.Tensor) -> torch.Tensor:
    """Per-dimension KL(N(mean_p, std_p) || N(mean_q, std_q)), closed form; [..., D]."""
    return torch.log(std_q / std_p) + (std_p ** 2 + (mean_p - mean_q) ** 2) / (2.0 * std_q ** 2) - 0.5


def categorical_kl(logits_p: torch.Tensor, logits_q: torch.Tensor) -> torch.Tensor:
    """KL(Cat(p) || Cat(q)) = sum_k p_k (log p_k - log q_k); [...]. Zero for K = 0."""
    logp, logq = F.log_softmax(logits_p, -1), F.log_softmax(logits_q, -1)
    return (logp.exp() * (logp - logq)).sum(-1)


def step_bound_scale(policy_steps: int, halflife: float) -> float:
    """The factor on every policy KL bound after `policy_steps` policy steps: 1 / (1 + n / H), or 1 for
    H = 0. Not in the paper (its bounds are constant): a two-timescale schedule in the sense of Konda &
    Tsitsiklis, "Actor-Critic Algorithms" (2000), where the policy's steps shrink against the critic's.
    A step's size grows as the square root of its KL bound, so noise in the critic's action gaps adds up
    as sum(1 / (1 + n / H)) ~ H log n while a gap of one sign is followed as ~ sqrt(H n)."""
    if halflife < 0 or policy_steps < 0:
        raise ValueError(f"policy_steps ({policy_steps}) and halflife ({halflife}) must be >= 0")
    return 1.0 if halflife == 0 else 1.0 / (1.0 + policy_steps / halflife)


def estep_weights(q_values: torch.Tensor, temperature: torch.Tensor, epsilon: float,
                  mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Diag]:
    """E-step, MPO Eq. (7)-(9): q(a|s) ∝ pi_k(a|s) exp(Q/eta) over M samples, and the temperature dual.

    q_values [M, B] (no gradient), temperature eta scalar (with gradient). Returns the weights
    [M, B] (no gradient), the dual loss g(eta) = eta*eps + eta * E_s[logmeanexp_j Q_j/eta], and
    diagnostics. Minimising g over eta enforces E_s KL(q || pi_k) <= eps.
    """
    q = q_values.detach()
    tempered = q / temperature
    weights = torch.softmax(tempered.detach(), dim=0)
    log_mean_exp = torch.logsumexp(tempered, dim=0) - math.log(q.shape[0])
    loss = temperature * epsilon + temperature * masked_mean(log_mean_exp, mask)
    # KL(q || uniform over the M samples), the quantity the bound constrains.
    kl_q = masked_mean((weights * torch.log(weights.clamp_min(1e-30) * q.shape[0])).sum(0), mask)
    return weights, loss, {"temperature": temperature.detach(), "kl_estep": kl_q.detach()}


def categorical_estep_exact(q_values: torch.Tensor, target_logits: torch.Tensor, temperature: torch.Tensor,
                            epsilon: float, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Diag]:
    """E-step for a categorical part by enumeration, MPO Eq. (7)-(9) with the sum over the K actions
    in place of the sample mean: q(k|s) = pi_k(k|s) exp(Q(s, k)/eta) / Z(s),
    g(eta) = eta*eps + eta * E_s log sum_k pi_k(k|s) exp(Q(s, k)/eta).

    q_values [K, B] (no gradient; Q of each action with the continuous part at the target policy's
    mean), target_logits [B, K]. Returns weights [K, B] (exactly 0 where pi_k(k|s) = 0), the dual
    loss and diagnostics (kl_estep = E_s KL(q || pi_k)). Not in the paper: docs/learner.md."""
    q = q_values.detach()
    log_prior = torch.log_softmax(target_logits.detach(), -1).transpose(0, 1)  # [K, B]
    tempered = q / temperature
    logits = log_prior + tempered
    weights = torch.softmax(logits.detach(), dim=0)
    loss = temperature * epsilon + temperature * masked_mean(torch.logsumexp(logits, dim=0), mask)
    kl_q = masked_mean((weights * (torch.log(weights.clamp_min(1e-30)) - log_prior)).nan_to_num(0.0).sum(0), mask)
    return weights, loss, {"temperature": temperature.detach(), "kl_estep": kl_q.detach()}


def gaussian_mstep_loss(mean: torch.Tensor, std: torch.Tensor, target_mean: torch.Tensor, target_std: torch.Tensor,
                        actions: torch.Tensor, weights: torch.Tensor, alpha_mean: torch.Tensor,
                        alpha_std: torch.Tensor, epsilon_mean: float, epsilon_std: float,
                        mask: torch.Tensor) -> tuple[torch.Tensor, Diag]:
    """M-step for the Gaussian, decoupled mean / std (Abdolmaleki et al. 2018 Sec. 4.2.1).

    mean/std [B, D] online, target_* [B, D] (the reference pi_k, no gradient), actions [M, B, D],
    weights [M, B], alpha_* [D] positive multipliers (with gradient). Loss:
      -E_s sum_j w_j [log N(a_j|mu, sigma_k) + log N(a_j|mu_k, sigma)]
      + sg(alpha_mu) KL_mu + sg(alpha_sigma) KL_sigma + alpha_mu (eps_mu - sg KL_mu) + alpha_sigma (eps_sigma - sg KL_sigma)
    with per-dimension KL_mu = E_s KL(N(mu_k, sigma_k) || N(mu, sigma_k)), KL_sigma = E_s KL(N(mu_k, sigma_k) || N(mu_k, sigma)).
    """
    if mean.shape[-1] == 0:
        zero = mean.sum() * 0.0
        return zero, {}
    tm, ts = target_mean.detach(), target_std.detach()
    w = weights.detach().unsqueeze(-1)  # [M, B, 1]
    logp_mean = gaussian_log_prob(actions, mean, ts)  # pi with online mean, reference std
    logp_std = gaussian_log_prob(actions, tm, std)  # pi with reference mean, online std
    nll_mean = -masked_mean((w * logp_mean).sum(0).transpose(0, 1), mask)  # [D]
    nll_std = -masked_mean((w * logp_std).sum(0).transpose(0, 1), mask)
    kl_mean = masked_mean(gaussian_kl(tm, ts, mean, ts).transpose(0, 1), mask)  # [D]
    kl_std = masked_mean(gaussian_kl(tm, ts, tm, std).transpose(0, 1), mask)
    penalty = alpha_mean.detach() * kl_mean + alpha_std.detach() * kl_std
    dual = alpha_mean * (epsilon_mean - kl_mean.detach()) + alpha_std * (epsilon_std - kl_std.detach())
    loss = (nll_mean + nll_std + penalty + dual).sum()
    return loss, {"nll_c": (nll_mean + nll_std).sum().detach(), "kl_mean": kl_mean.sum().detach(),
                  "kl_std": kl_std.sum().detach(), "alpha_mean": alpha_mean.detach().mean(),
                  "alpha_std": alpha_std.detach().mean(), "std": masked_mean(std.detach().mean(-1), mask)}


def categorical_mstep_loss(logits: torch.Tensor, target_logits: torch.Tensor, actions: torch.Tensor,
                           weights: torch.Tensor, alpha: torch.Tensor, epsilon: float,
                           mask: torch.Tensor) -> tuple[torch.Tensor, Diag]:
    """M-step for the categorical (Neunert et al. 2020 Eq. 6): weighted ML under KL(pi_k^d || pi^d) <= eps_d.

    logits [B, K] online, target_logits [B, K] reference, actions [M, B] long, weights [M, B].
    """
    if logits.shape[-1] == 0:
        zero = logits.sum() * 0.0
        return zero, {}
    logp = F.log_softmax(logits, -1)  # [B, K]
    logp_a = logp.unsqueeze(0).expand(actions.shape[0], -1, -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    nll = -masked_mean((weights.detach() * logp_a).sum(0), mask)
    kl = masked_mean(categorical_kl(target_logits.detach(), logits), mask)
    loss = nll + alpha.detach() * kl + alpha * (epsilon - kl.detach())
    return loss, {"nll_d": nll.detach(), "kl_discrete": kl.detach(), "alpha_discrete": alpha.detach()}


GROUP_KL_FORMS = ("band", "penalty")


def group_kl_loss(mean: torch.Tensor, std: torch.Tensor, logits: torch.Tensor, group_mean: torch.Tensor,
                  group_std: torch.Tensor, group_logits: torch.Tensor, lambda_c: float, lambda_d: float,
                  tolerance_c: float, tolerance_d: float, mask: torch.Tensor,
                  form: str = "band") -> tuple[torch.Tensor, Diag]:
    """Forward KL to the group policy, paper Eq. (agent): lambda_c KL(pi_g^c||pi_i^c) + lambda_d KL(pi_g^d||pi_i^d).

    For independent factors KL(pi_g || pi_i) = KL_c + KL_d exactly (the pi_g^d, pi_g^c factors in
    Eq. (agent) integrate to 1). Two forms:
    - "band": each part penalised only above its tolerance eps_g, lambda * max(0, E_s KL - eps_g);
    - "penalty": a fixed-weight penalty that always acts, lambda_d E_s KL_d + lambda_c E_s KL_mu, where
      KL_mu = (mu_i - mu_g)^2 / (2 sigma_i^2) is the mean part of the Gaussian KL (the form of the
      paper's authors' published code; the tolerances are not used).
    Gradient flows into the agent policy only. `group_active` is 1 where the loss is non-zero."""
    kl_c = masked_mean(gaussian_kl(group_mean.detach(), group_std.detach(), mean, std).sum(-1), mask)
    kl_d = masked_mean(categorical_kl(group_logits.detach(), logits), mask)
    if form == "band":
        loss = lambda_c * F.relu(kl_c - tolerance_c) + lambda_d * F.relu(kl_d - tolerance_d)
    elif form == "penalty":
        kl_mu = masked_mean(((mean - group_mean.detach()) ** 2 / (2.0 * std ** 2)).sum(-1), mask)
        loss = lambda_c * kl_mu + lambda_d * kl_d
    else:
        raise ValueError(f"group KL form {form!r}: expected one of {GROUP_KL_FORMS}")
    return loss, {"kl_group_c": kl_c.detach(), "kl_group_d": kl_d.detach(), "loss_group": loss.detach(),
                  "group_active": (loss.detach() > 0).float()}


def anchor_kl_loss(mean: torch.Tensor, std: torch.Tensor, logits: torch.Tensor, anchor_mean: torch.Tensor,
                   anchor_std: torch.Tensor, anchor_logits: torch.Tensor, alpha_c: torch.Tensor,
                   alpha_d: torch.Tensor, epsilon_c: float, epsilon_d: float,
                   mask: torch.Tensor) -> tuple[torch.Tensor, Diag]:
    """Trust region around the starting policy pi_0 (not in the paper; docs/learner.md, "The anchor"):
    E_s KL(pi_0^c || pi^c) <= eps_c and E_s KL(pi_0^d || pi^d) <= eps_d, each as a Lagrangian with its
    own multiplier, in the form of the M-step constraints (Abdolmaleki et al. 2018 Eq. 10):
    sg(alpha) KL + alpha (eps - sg KL). The per-step M-step bounds limit how far one step moves from
    the lagging target policy; this bounds where a long run of steps can end up. A part whose bound
    is 0 is unconstrained (its terms are absent)."""
    loss, diag = mean.sum() * 0.0, {}
    if epsilon_c > 0 and mean.shape[-1]:
        kl_c = masked_mean(gaussian_kl(anchor_mean.detach(), anchor_std.detach(), mean, std).sum(-1), mask)
        loss = loss + alpha_c.detach() * kl_c + alpha_c * (epsilon_c - kl_c.detach())
        diag.update(kl_anchor_c=kl_c.detach(), alpha_anchor_c=alpha_c.detach())
    if epsilon_d > 0 and logits.shape[-1]:
        kl_d = masked_mean(categorical_kl(anchor_logits.detach(), logits), mask)
        loss = loss + alpha_d.detach() * kl_d + alpha_d * (epsilon_d - kl_d.detach())
        diag.update(kl_anchor_d=kl_d.detach(), alpha_anchor_d=alpha_d.detach())
    return loss, diag
