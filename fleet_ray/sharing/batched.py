"""All N agents' policies and critics evaluated in one batched pass (torch.func.vmap).

The fleet coordinator receives N state dicts of the same architecture; stacking them along a new
leading axis and vmapping `functional_call` over it turns N forward passes into one batched
matrix product per layer, with no Python loop over agents. The obs normalisation buffers are in
the state dicts, so agents with different buffers are handled like any other parameter.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import torch
from torch import nn
from torch.func import functional_call, vmap

from fleet_ray.agents.networks import ActionSpec, one_hot
from fleet_ray.sharing.distill import state_value
from fleet_ray.validation import require


def stack_state_dicts(dicts: Sequence[Mapping[str, torch.Tensor]], template: nn.Module, what: str,
                      device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Stack N state dicts of `template`'s architecture along a new axis 0 (on device): floating tensors as
    float32, integer buffers (the gear-action mask index) keep their dtype."""
    reference = template.state_dict()
    stacked: dict[str, torch.Tensor] = {}
    for i, d in enumerate(dicts):
        require(set(d.keys()) == set(reference.keys()), f"{what}[{i}].keys", sorted(d.keys()),
                f"the keys of a {type(template).__name__}: {sorted(reference.keys())}")
        for k, ref in reference.items():
            require(tuple(d[k].shape) == tuple(ref.shape), f"{what}[{i}][{k!r}].shape", tuple(d[k].shape),
                    f"{tuple(ref.shape)}")
    for k in reference:
        dtype = torch.float32 if reference[k].is_floating_point() else reference[k].dtype
        stacked[k] = torch.stack([torch.as_tensor(d[k]).to(dtype) for d in dicts]).to(device)
    return stacked


def agent_policies(template: nn.Module, stacked: Mapping[str, torch.Tensor], states: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mean, std, logits) of every agent at its own states: states [N, B, d] -> [N, B, *]."""
    return vmap(lambda p, s: functional_call(template, p, (s,)))(dict(stacked), states)


def agent_q(template: nn.Module, stacked: Mapping[str, torch.Tensor], states: torch.Tensor,
            a_cont: torch.Tensor, a_disc_onehot: torch.Tensor) -> torch.Tensor:
    """Q_i(s, a) of every agent i at its own (state, action) rows: [N, R, *] -> [N, R]."""
    return vmap(lambda p, s, ac, ad: functional_call(template, p, (s, ac, ad)))(dict(stacked), states, a_cont,
                                                                                 a_disc_onehot)


def greedy_actions(mean: torch.Tensor, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The greedy (maximum-probability) action a_g: the Gaussian mean and the argmax category."""
    return mean, logits.argmax(-1) if logits.shape[-1] else logits.new_zeros(logits.shape[:-1], dtype=torch.long)


def sample_value_actions(spec: ActionSpec, mode: str, num_samples: int, mean: torch.Tensor, std: torch.Tensor,
                         logits: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """M actions per state for V_i(s), paper Eq. (value): [M, N, B, n_cont] and [M, N, B] indices.

    mode "uniform": uniform over the whole (normalised) action space, the paper's "actions sampled
    from the entire action space"; mode "policy": a ~ pi_i(.|s), torque clipped to [-1, 1].
    """
    require(mode in ("uniform", "policy"), "sharing.value_action_sampling", mode, "'uniform' or 'policy'")
    n, b = mean.shape[:2]
    dev = mean.device
    if mode == "uniform":
        a_cont = torch.rand((num_samples, n, b, spec.n_cont), generator=generator, device=dev) * 2.0 - 1.0
        a_disc = (torch.randint(0, spec.n_disc, (num_samples, n, b), generator=generator, device=dev)
                  if spec.n_disc else torch.zeros((num_samples, n, b), dtype=torch.long, device=dev))
        return a_cont, a_disc
    eps = torch.randn((num_samples, n, b, spec.n_cont), generator=generator, device=dev)
    a_cont = (mean + std * eps).clamp(-1.0, 1.0)
    if spec.n_disc:
        probs = torch.softmax(logits, -1).reshape(n * b, spec.n_disc)
        a_disc = torch.multinomial(probs, num_samples, replacement=True, generator=generator)
        a_disc = a_disc.T.reshape(num_samples, n, b)
    else:
        a_disc = torch.zeros((num_samples, n, b), dtype=torch.long, device=dev)
    return a_cont, a_disc


def q_at_samples(template: nn.Module, stacked: Mapping[str, torch.Tensor], states: torch.Tensor,
                 a_cont: torch.Tensor, a_disc: torch.Tensor, n_disc: int, chunk_rows: int) -> torch.Tensor:
    """Q_i(s, a_j) for the M sampled actions: states [N, B, d], actions [M, N, B, *] -> [N, B, M].

    The M*B (sample, state) rows of each agent are cut into chunks of about `chunk_rows` rows per
    call (all N agents in every call): cache-sized activations run about twice as fast on a CPU
    as one call over everything, and memory stays bounded.
    """
    m, n, b = a_disc.shape
    s = states.unsqueeze(0).expand(m, n, b, states.shape[-1]).transpose(0, 1).reshape(n, m * b, -1)
    ac = a_cont.transpose(0, 1).reshape(n, m * b, -1)
    ad = a_disc.transpose(0, 1).reshape(n, m * b)
    step = max(1, chunk_rows // n)
    q = torch.cat([agent_q(template, stacked, s[:, r:r + step], ac[:, r:r + step], one_hot(ad[:, r:r + step], n_disc))
                   for r in range(0, m * b, step)], 1)
    return q.reshape(n, m, b).transpose(1, 2)


@dataclass
class AgentTargets:
    """What depends only on the (fixed) agents, computed once per group update. Shapes [N, B, *]."""

    mean: torch.Tensor
    std: torch.Tensor
    logits: torch.Tensor
    q_greedy: torch.Tensor  # Q_i(s, a_g)
    v: torch.Tensor  # V_i(s), paper Eq. (value)


def evaluate_agents(policy_template: nn.Module, critic_template: nn.Module, policies: Mapping[str, torch.Tensor],
                    critics: Mapping[str, torch.Tensor], states: torch.Tensor, spec: ActionSpec, mode: str,
                    num_samples: int, generator: torch.Generator, chunk_rows: int = 16384) -> AgentTargets:
    """pi_i(.|s), Q_i(s, a_g) and V_i(s) for every agent at its own states, in batched passes."""
    with torch.no_grad():
        step = max(1, chunk_rows // states.shape[0])
        outs = [agent_policies(policy_template, policies, states[:, r:r + step]) for r in range(0, states.shape[1], step)]
        mean, std, logits = (torch.cat(parts, 1) for parts in zip(*outs))
        g_cont, g_disc = greedy_actions(mean, logits)
        q_greedy = torch.cat([agent_q(critic_template, critics, states[:, r:r + step], g_cont[:, r:r + step],
                                      one_hot(g_disc[:, r:r + step], spec.n_disc))
                              for r in range(0, states.shape[1], step)], 1)
        a_cont, a_disc = sample_value_actions(spec, mode, num_samples, mean, std, logits, generator)
        v = state_value(q_at_samples(critic_template, critics, states, a_cont, a_disc, spec.n_disc, chunk_rows))
    return AgentTargets(mean, std, logits, q_greedy, v)
