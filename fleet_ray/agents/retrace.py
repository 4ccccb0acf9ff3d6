"""Retrace critic target as a pure function (Munos et al. 2016; paper Appendix A).

Layout: N sequences of T transitions, all tensors [N, T]. Position t holds transition
(s_t, a_t, r_t, s'_t). "continues[t]" is 1 when transition t+1 of the sequence follows t in the
same episode (no termination, truncation or break in the stored stream); where it is 0 the trace
is cut and the tail of the sequence does not leak into the target of t.
"""
from __future__ import annotations

import torch


def retrace_targets(rewards: torch.Tensor, discounts: torch.Tensor, v_next: torch.Tensor,
                    q_next: torch.Tensor, log_ratio_next: torch.Tensor, continues: torch.Tensor,
                    lam: float) -> torch.Tensor:
    """Retrace targets, computed backwards over the sequence (Munos et al. 2016, Eq. 3):

        G_t = r_t + d_t [ V(s'_t) + k_t c_{t+1} (G_{t+1} - Q'(s_{t+1}, a_{t+1})) ],
        c_{t+1} = lambda * min(1, pi(a_{t+1}|s_{t+1}) / mu(a_{t+1}|s_{t+1})),

    with d_t = gamma (1 - terminated_t), k_t = continues[t], V(s) = E_{a~pi} Q'(s, a) and at the
    last position G_{T-1} = r_{T-1} + d_{T-1} V(s'_{T-1}).

    rewards, discounts, v_next [N, T]; q_next[:, t] = Q'(s_{t+1}, a_{t+1}) and log_ratio_next[:, t] =
    log pi(a_{t+1}|s_{t+1}) - log mu(a_{t+1}|s_{t+1}) (both for t < T-1; the last column is unused);
    continues [N, T]. Returns targets [N, T] (no gradient).
    """
    with torch.no_grad():
        c_next = lam * torch.clamp(torch.exp(torch.clamp(log_ratio_next, max=0.0)), max=1.0)
        T = rewards.shape[1]
        targets = torch.empty_like(rewards)
        g = rewards[:, T - 1] + discounts[:, T - 1] * v_next[:, T - 1]
        targets[:, T - 1] = g
        for t in range(T - 2, -1, -1):
            correction = torch.where(continues[:, t] > 0, c_next[:, t] * (g - q_next[:, t]),
                                     torch.zeros_like(g))
            g = rewards[:, t] + discounts[:, t] * (v_next[:, t] + correction)
            targets[:, t] = g
        return targets
