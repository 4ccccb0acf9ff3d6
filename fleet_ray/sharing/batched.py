"""What the group regression needs from one agent, from its networks at its own states.

`agent_targets` evaluates pi_i(.|s), Q_i(s, a_g) and V_i(s) (paper Eqs. value, advantage) for one
agent at its B states with ordinary PolicyNet / CriticNet modules. The same function runs on the
vehicle with its own networks (sharing.contribution=values: the vehicle sends the arrays,
`agent_values`) and on the coordinator with a template loaded with the agent's weights
(sharing.contribution=networks, the paper's protocol: the vehicle sends its networks). The M
actions of V_i are drawn on the CPU from a generator seeded by the contribution
(`AgentContribution.sample_seed`), so both places draw the same actions and both protocols give
the same targets (docs/sharing.md, "Contributions").

(The first design stacked the N agents' weights and ran a `torch.func.vmap` over the agent axis: in
bf16 on a CPU its batched products ran 1.7-2.4x slower than one ordinary product per agent, and
at N <= 20 the loop over agents costs nothing next to the 92,160 critic rows each agent's V needs;
docs/sharing.md.)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch
from torch import nn

from fleet_ray.agents.networks import ActionSpec, one_hot
from fleet_ray.core import AgentValues
from fleet_ray.sharing.distill import state_value
from fleet_ray.validation import require


def check_state_dict(d: Mapping[str, torch.Tensor] | None, template: nn.Module, what: str) -> None:
    """Refuse, by name, a state dict that is not of `template`'s architecture."""
    reference = template.state_dict()
    require(d is not None, what, None, f"the weights of a {type(template).__name__} (sharing.contribution=networks)")
    require(set(d.keys()) == set(reference.keys()), f"{what}.keys", sorted(d.keys()),
            f"the keys of a {type(template).__name__}: {sorted(reference.keys())}")
    for k, ref in reference.items():
        require(tuple(d[k].shape) == tuple(ref.shape), f"{what}[{k!r}].shape", tuple(d[k].shape), f"{tuple(ref.shape)}")


def load_agent(template: nn.Module, d: Mapping[str, torch.Tensor] | None, what: str) -> nn.Module:
    """`template` with agent weights `d` (checked; floating tensors cast to the template's float32)."""
    check_state_dict(d, template, what)
    template.load_state_dict({k: torch.as_tensor(v) for k, v in d.items()})
    return template


def value_generator(seed: int) -> torch.Generator:
    """The CPU generator of one contribution's M value actions (the same stream on every device)."""
    return torch.Generator().manual_seed(int(seed))


def greedy_actions(mean: torch.Tensor, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The greedy (maximum-probability) action a_g: the Gaussian mean and the argmax category."""
    return mean, logits.argmax(-1) if logits.shape[-1] else logits.new_zeros(logits.shape[:-1], dtype=torch.long)


def sample_value_actions(spec: ActionSpec, mode: str, num_samples: int, mean: torch.Tensor, std: torch.Tensor,
                         logits: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """M actions per state for V_i(s), paper Eq. (value): states' outputs [B, *] -> [M, B, n_cont] and
    [M, B] indices, on mean's device; drawn on the CPU from `generator` (a CPU generator).

    mode "uniform": uniform over the whole (normalised) action space, the paper's "actions sampled
    from the entire action space"; mode "policy": a ~ pi_i(.|s), torque clipped to [-1, 1].
    """
    require(mode in ("uniform", "policy"), "sharing.value_action_sampling", mode, "'uniform' or 'policy'")
    b, dev = mean.shape[0], mean.device
    if mode == "uniform":
        a_cont = torch.rand((num_samples, b, spec.n_cont), generator=generator) * 2.0 - 1.0
        a_disc = (torch.randint(0, spec.n_disc, (num_samples, b), generator=generator)
                  if spec.n_disc else torch.zeros((num_samples, b), dtype=torch.long))
        return a_cont.to(dev), a_disc.to(dev)
    eps = torch.randn((num_samples, b, spec.n_cont), generator=generator).to(dev)
    a_cont = (mean + std * eps).clamp(-1.0, 1.0)
    if spec.n_disc:
        probs = torch.softmax(logits.float(), -1).cpu()
        a_disc = torch.multinomial(probs, num_samples, replacement=True, generator=generator).T.to(dev)
    else:
        a_disc = torch.zeros((num_samples, b), dtype=torch.long, device=dev)
    return a_cont, a_disc


@dataclass
class AgentTargets:
    """What depends only on the (fixed) agents, computed once per contribution. Shapes [B, *] for one
    agent, [N, B_max, *] once the coordinator has stacked them (`stack_targets`)."""

    mean: torch.Tensor
    std: torch.Tensor
    logits: torch.Tensor
    q_greedy: torch.Tensor  # Q_i(s, a_g)
    v: torch.Tensor  # V_i(s), paper Eq. (value)


def agent_targets(policy: nn.Module, critic: nn.Module, states: torch.Tensor, spec: ActionSpec, mode: str,
                  num_samples: int, generator: torch.Generator, chunk_rows: int = 4096,
                  hidden_dtype: torch.dtype | None = None, fused_elu: bool = False) -> AgentTargets:
    """pi_i(.|s), Q_i(s, a_g) and V_i(s) of one agent at its states [B, d] (on the networks' device).

    The policy and Q_i(s, a_g) in slices of chunk_rows states; V_i's M sampled actions per state by
    CriticNet.score_samples in slices of at most chunk_rows states (each slice encoded once for all its
    samples, about chunk_rows (sample, state) rows per call); the critic's hidden layers in hidden_dtype
    for Q_i(s, a_g) and V_i alike (so Q - V has no dtype bias), and fused_elu (CriticNet.forward)."""
    with torch.no_grad():
        b, step = states.shape[0], chunk_rows
        outs = [policy(states[r:r + step]) for r in range(0, b, step)]
        mean, std, logits = (torch.cat(parts, 0) for parts in zip(*outs))
        g_cont, g_disc = greedy_actions(mean, logits)
        q_greedy = torch.cat([critic(states[r:r + step], g_cont[r:r + step], one_hot(g_disc[r:r + step], spec.n_disc),
                                     hidden_dtype, fused_elu) for r in range(0, b, step)])
        a_cont, a_disc = sample_value_actions(spec, mode, num_samples, mean, std, logits, generator)
        per = min(b, chunk_rows)  # states per slice
        q = torch.cat([critic.score_samples(states[r:r + per], a_cont[:, r:r + per], a_disc[:, r:r + per], chunk_rows,
                                            hidden_dtype, fused_elu) for r in range(0, b, per)], 1)  # [M, B]
        v = state_value(q.T)
    return AgentTargets(mean, std, logits, q_greedy, v)


def agent_values(policy: nn.Module, critic: nn.Module, states: np.ndarray, spec: ActionSpec, mode: str,
                 num_samples: int, seed: int, chunk_rows: int = 4096, hidden_dtype: torch.dtype | None = None,
                 fused_elu: bool = False) -> AgentValues:
    """The vehicle's side of sharing.contribution=values: `agent_targets` with its own networks at its
    states, the M value actions seeded by `seed`, as float32 CPU arrays to send."""
    dev = next(policy.parameters()).device
    t = agent_targets(policy, critic, torch.as_tensor(np.asarray(states, dtype=np.float32), device=dev), spec, mode,
                      num_samples, value_generator(seed), chunk_rows, hidden_dtype, fused_elu)
    return AgentValues(*(getattr(t, k).detach().float().cpu().numpy() for k in AgentValues.FIELDS))


def targets_from_values(values: AgentValues, b: int, spec: ActionSpec, device: torch.device, what: str
                        ) -> AgentTargets:
    """A values contribution as AgentTargets on device, its shapes and finiteness checked by name."""
    shapes = {"mean": (b, spec.n_cont), "std": (b, spec.n_cont), "logits": (b, spec.n_disc), "q_greedy": (b,), "v": (b,)}
    out = {}
    for k, shape in shapes.items():
        a = np.asarray(getattr(values, k), dtype=np.float32)
        require(a.shape == shape, f"{what}.{k}.shape", a.shape, f"{shape} (B states of the contribution)")
        require(bool(np.isfinite(a).all()), f"{what}.{k}", "non-finite values", "finite values")
        out[k] = torch.tensor(a, device=device)  # a copy: arrays from Ray are read-only
    require(bool((out["std"] > 0).all()), f"{what}.std", "values <= 0", "positive standard deviations")
    return AgentTargets(**out)


def stack_targets(per_agent: list[AgentTargets], b_max: int) -> AgentTargets:
    """[N, B_max, *]: each agent's [B_i, *] targets, a short one padded with its first row (masked out
    by the regression, as the padded states)."""
    def pad(t: torch.Tensor) -> torch.Tensor:
        return torch.cat([t, t[:1].expand(b_max - t.shape[0], *t.shape[1:])]) if t.shape[0] < b_max else t
    return AgentTargets(*(torch.stack([pad(getattr(t, k)) for t in per_agent]) for k in AgentValues.FIELDS))


def max_abs_diff(a: AgentTargets, b: AgentTargets) -> float:
    """The largest |a - b| over every field and entry (the values check, sharing.contribution=both)."""
    return max((float((getattr(a, k).double() - getattr(b, k).double()).abs().max()) if getattr(a, k).numel() else 0.0)
               for k in AgentValues.FIELDS)
