"""All N agents' policies and critics evaluated from their stacked weights.

The fleet coordinator receives N state dicts of the same architecture, stacked along a new leading
axis; `functional_call` runs the template network with agent i's slice of them, one agent per call.
(A `torch.func.vmap` over the agent axis, one batched product per layer, was the first design: in
bf16 on a CPU its batched products ran 1.7-2.4x slower than one ordinary product per agent, and at
N <= 20 the loop over agents costs nothing next to the 92,160 critic rows each agent's V needs;
docs/sharing.md.) The obs normalisation buffers are in the state dicts, so agents with different
buffers are handled like any other parameter.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import torch
from torch import nn
from torch.func import functional_call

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


def agent_weights(stacked: Mapping[str, torch.Tensor], i: int) -> dict[str, torch.Tensor]:
    """Agent i's slice of the stacked weights (views, no copy)."""
    return {k: v[i] for k, v in stacked.items()}


def agent_policies(template: nn.Module, stacked: Mapping[str, torch.Tensor], states: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mean, std, logits) of every agent at its own states: states [N, B, d] -> [N, B, *]."""
    outs = [functional_call(template, agent_weights(stacked, i), (states[i],)) for i in range(states.shape[0])]
    return tuple(torch.stack(parts) for parts in zip(*outs))


def agent_q(template: nn.Module, stacked: Mapping[str, torch.Tensor], states: torch.Tensor,
            a_cont: torch.Tensor, a_disc_onehot: torch.Tensor, hidden_dtype: torch.dtype | None = None,
            fused_elu: bool = False) -> torch.Tensor:
    """Q_i(s, a) of every agent i at its own (state, action) rows: [N, R, *] -> [N, R]. The states may
    broadcast against the actions ([N, 1, R, d] against [N, M, R, *] gives [N, M, R]); hidden_dtype is
    the critic's, and fused_elu (CriticNet.forward)."""
    return torch.stack([functional_call(template, agent_weights(stacked, i), (states[i], a_cont[i], a_disc_onehot[i]),
                                        {"hidden_dtype": hidden_dtype, "fused_elu": fused_elu})
                        for i in range(a_cont.shape[0])])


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


class _Method(nn.Module):
    """One method of `net` as forward, so that functional_call runs it with an agent's weights."""

    def __init__(self, net: nn.Module, name: str):
        super().__init__()
        self.net, self.name = net, name

    def forward(self, *args, **kwargs):
        return getattr(self.net, self.name)(*args, **kwargs)


def q_at_samples(template: nn.Module, stacked: Mapping[str, torch.Tensor], states: torch.Tensor,
                 a_cont: torch.Tensor, a_disc: torch.Tensor, chunk_rows: int,
                 hidden_dtype: torch.dtype | None = None, fused_elu: bool = False) -> torch.Tensor:
    """Q_i(s, a_j) for the M sampled actions: states [N, B, d], actions [M, N, B, *] -> [N, B, M].

    template is a CriticNet. Each agent's states are scored in slices of at most `chunk_rows` states by
    CriticNet.score_samples, with the agent's weights: each slice is encoded once for all its samples, and
    its samples are scored about `chunk_rows` (sample, state) rows at a time.
    """
    m, n, b = a_disc.shape
    step = min(b, chunk_rows)  # states per slice
    score = _Method(template, "score_samples")
    q = []
    for i in range(n):
        weights = {f"net.{k}": v for k, v in agent_weights(stacked, i).items()}
        q.append(torch.cat([functional_call(score, weights, (states[i, r:r + step], a_cont[:, i, r:r + step],
                                                             a_disc[:, i, r:r + step], chunk_rows),
                                            {"hidden_dtype": hidden_dtype, "fused_elu": fused_elu})
                            for r in range(0, b, step)], 1))  # [M, B]
    return torch.stack(q).transpose(1, 2)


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
                    num_samples: int, generator: torch.Generator, chunk_rows: int = 4096,
                    hidden_dtype: torch.dtype | None = None, fused_elu: bool = False) -> AgentTargets:
    """pi_i(.|s), Q_i(s, a_g) and V_i(s) for every agent at its own states, in chunked passes; the
    M-sample pass of V_i with the critics' hidden layers in hidden_dtype, and fused_elu (CriticNet.forward)."""
    with torch.no_grad():
        step = chunk_rows
        outs = [agent_policies(policy_template, policies, states[:, r:r + step]) for r in range(0, states.shape[1], step)]
        mean, std, logits = (torch.cat(parts, 1) for parts in zip(*outs))
        g_cont, g_disc = greedy_actions(mean, logits)
        q_greedy = torch.cat([agent_q(critic_template, critics, states[:, r:r + step], g_cont[:, r:r + step],
                                      one_hot(g_disc[:, r:r + step], spec.n_disc), hidden_dtype, fused_elu)
                              for r in range(0, states.shape[1], step)], 1)  # same dtype as V: Q - V has no dtype bias
        a_cont, a_disc = sample_value_actions(spec, mode, num_samples, mean, std, logits, generator)
        v = state_value(q_at_samples(critic_template, critics, states, a_cont, a_disc, chunk_rows, hidden_dtype,
                                     fused_elu))
    return AgentTargets(mean, std, logits, q_greedy, v)
