"""The hybrid MPO learner with a Retrace critic (paper Section 3.1, Appendix A).

One update = n batches; each batch is a critic step then a policy step on the same sampled
sequences (paper pseudocode, Section 3.3). Read `_learn_batch` top to bottom: it is the whole
algorithm. Batch layout (docs/learner.md): B transitions = B/T sequences of T = 6 steps; the
T + 1 distinct states of a sequence [s_0, s'_0, ..., s'_{T-1}] are evaluated once with M target-
policy samples through the target critic, which gives both the Retrace values V(s'_t) and the
E-step Q-values of the policy step.
"""
from __future__ import annotations

import contextlib
import copy
import math
import time
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fleet_ray.agents import mpo
from fleet_ray.agents.config import MPOConfig
from fleet_ray.agents.networks import (ActionSpec, CriticNet, PolicyNet, one_hot, resolve_hidden_dtype,
                                       set_obs_normalisation)
from fleet_ray.agents.replay import ReplayBuffer, rng_state_in, rng_state_out
from fleet_ray.agents.retrace import retrace_targets
from fleet_ray.core import GroupPolicy
from fleet_ray.timing import lap
from fleet_ray.validation import ConfigError, require


def resolve_device(name: str) -> torch.device:
    """cfg.device as a torch device; a clear error when CUDA is asked for but absent."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"agent.device={name!r}: expected 'cpu' (CUDA is not available on this machine)")
    return torch.device(name)


def policy_log_prob(mean: torch.Tensor, std: torch.Tensor, logits: torch.Tensor, a_cont: torch.Tensor,
                    a_disc: torch.Tensor) -> torch.Tensor:
    """log pi(a|s) = log pi^c(a^c|s) + log pi^d(a^d|s) (paper Section 3.1 factorisation)."""
    logp = mpo.gaussian_log_prob(a_cont, mean, std).sum(-1)
    if logits.shape[-1]:
        logp = logp + F.log_softmax(logits, -1).gather(-1, a_disc.unsqueeze(-1)).squeeze(-1)
    return logp


def cpu_copy(state: Any) -> Any:
    """Detached CPU copies of every tensor in a nested state (dicts, lists, tuples)."""
    if isinstance(state, torch.Tensor):
        return state.detach().to("cpu", copy=True)
    if isinstance(state, Mapping):
        return {k: cpu_copy(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return [cpu_copy(v) for v in state]
    return state


@dataclass(frozen=True)
class _Batch:
    """N replay sequences of T steps (tensors [N, T, ...]; obs [N, T + 1, obs]) and their T + 1 distinct
    states s_0, s'_0, ..., s'_{T-1} flattened to [N (T + 1), obs]."""
    seq: dict[str, torch.Tensor]
    n: int
    t: int
    states: torch.Tensor


@dataclass(frozen=True)
class _Targets:
    """The target policy at the batch's states, its M samples, their target-critic Q-values and the
    Retrace targets [N, T]."""
    mean: torch.Tensor
    std: torch.Tensor
    logits: torch.Tensor
    cont: torch.Tensor  # [M, N (T + 1), n_cont]
    disc: torch.Tensor  # [M, N (T + 1)]
    q: torch.Tensor  # [M, N (T + 1)]
    retrace: torch.Tensor


@dataclass(frozen=True)
class _EStepInputs:
    """What the policy step sees: the first T states of each sequence (terminal successors masked out),
    the target policy there, its samples and their Q-values."""
    states: torch.Tensor
    mask: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor
    logits: torch.Tensor
    cont: torch.Tensor
    disc: torch.Tensor
    q: torch.Tensor

    @staticmethod
    def first_steps(b: _Batch, tg: _Targets) -> _EStepInputs:
        N, T = b.n, b.t

        def first_t(x: torch.Tensor, lead: tuple[int, ...]) -> torch.Tensor:
            """Positions 0..T-1 of the T + 1 states of every sequence: [*lead, N(T+1), ...] -> [*lead, NT, ...]."""
            n, rest = len(lead), x.shape[len(lead) + 1:]
            return x.reshape(*lead, N, T + 1, *rest).narrow(n + 1, 0, T).reshape(*lead, N * T, *rest)

        term = b.seq["terminated"]
        mask = torch.cat([torch.ones((N, 1), device=term.device), (~term[:, :T - 1]).float()], 1).reshape(-1)
        M = (tg.q.shape[0],)
        return _EStepInputs(first_t(b.states, ()), mask, first_t(tg.mean, ()), first_t(tg.std, ()),
                            first_t(tg.logits, ()), first_t(tg.cont, M), first_t(tg.disc, M), first_t(tg.q, M))


class Duals(nn.Module):
    """Free parameters of the positive dual variables: temperatures (eta_c, eta_d) and multipliers."""

    def __init__(self, n_cont: int, cfg: MPOConfig):
        super().__init__()
        inv = mpo.inverse_positive
        self.temperature = nn.Parameter(torch.full((2,), inv(cfg.init_temperature)))
        self.alpha_mean = nn.Parameter(torch.full((n_cont,), inv(cfg.init_alpha_mean)))
        self.alpha_std = nn.Parameter(torch.full((n_cont,), inv(cfg.init_alpha_stddev)))
        self.alpha_discrete = nn.Parameter(torch.tensor(inv(cfg.init_alpha_discrete)))
        self.alpha_anchor = nn.Parameter(torch.full((2,), inv(cfg.init_alpha_anchor)))  # (torque, gear)


class MPOLearner:
    """Hybrid MPO over Box, Discrete or Tuple(Box, Discrete) actions; implements core.VehicleLearner."""

    def __init__(self, obs_space: gym.spaces.Box, action_space: gym.Space, cfg: MPOConfig, seed: int = 0):
        require(isinstance(obs_space, gym.spaces.Box), "obs_space", obs_space, "a gymnasium Box")
        self.cfg, self.spec, self.device = cfg, ActionSpec.from_space(action_space), resolve_device(cfg.device)
        self.obs_dim = int(np.prod(obs_space.shape))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.policy = PolicyNet(obs_space, self.spec, cfg.hidden_sizes).to(self.device)
            self.critic = CriticNet(obs_space, self.spec, cfg.hidden_sizes).to(self.device)
        self.target_policy = copy.deepcopy(self.policy).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.group_net = copy.deepcopy(self.policy).requires_grad_(False)
        # The starting policy pi_0 the anchor trust region is measured from (set_anchor); None = no anchor.
        self.anchor_net: PolicyNet | None = None
        self.duals = Duals(self.spec.n_cont, cfg).to(self.device)
        # fused Adam: one kernel over all parameters (the same update; about half the step time of the
        # per-parameter loop for a 3 x 256 network on a CPU, docs/performance.md)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.policy_opt = torch.optim.Adam(self.policy.parameters(), lr=cfg.actor_lr, fused=True)
        self.dual_opt = torch.optim.Adam(self.duals.parameters(), lr=cfg.dual_lr, fused=True)
        self.buffer = ReplayBuffer(self.obs_dim, self.spec.n_cont, cfg.replay_capacity, seed)
        self.gen = torch.Generator(self.device).manual_seed(seed)
        self.act_rng = np.random.default_rng(seed + 1)
        # Acting stays on the CPU (one observation per call); a copy is synced after each update.
        self.actor = self.policy if self.device.type == "cpu" else copy.deepcopy(self.policy).cpu()
        self.counters = {"updates": 0, "critic_steps": 0, "policy_steps": 0, "skipped_steps": 0}
        self.profile: dict[str, float] | None = None  # set to {} to accumulate phase times (benchmarks)
        # The dtype of the target critic's hidden layers in the M-sample pass (None: float32).
        self.sample_dtype = resolve_hidden_dtype(cfg.sample_eval_dtype, self.device)

    # ----------------------------------------------------------------------------------- acting
    def act(self, obs: np.ndarray, greedy: bool = False) -> tuple[Any, float]:
        """An environment action and its behaviour log-probability (density at the applied action)."""
        with torch.inference_mode():
            mean, std, logits = self.actor(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        mean, std, logits = mean[0].numpy(), std[0].numpy(), logits[0].numpy().astype(np.float64)
        if greedy:
            a_cont = np.clip(mean, -1.0, 1.0)
        else:
            a_cont = np.clip(mean + std * self.act_rng.standard_normal(mean.shape), -1.0, 1.0)
        logp = float(np.sum(-0.5 * ((a_cont - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi)))
        a_disc = 0
        if logits.size:
            log_probs = logits - logits.max()
            log_probs -= np.log(np.exp(log_probs).sum())
            if greedy:
                a_disc = int(np.argmax(log_probs))
            else:
                a_disc = int(min(np.searchsorted(np.cumsum(np.exp(log_probs)), self.act_rng.random()),
                                 logits.size - 1))
            logp += float(log_probs[a_disc])
        return self.spec.to_env(a_cont.astype(np.float32), a_disc), logp

    @contextlib.contextmanager
    def acting_with(self, rng: np.random.Generator) -> Iterator[None]:
        """act() draws its noise from `rng` inside the block, and the training stream is back after it
        (an evaluation or a probe that leaves training's random numbers untouched)."""
        saved, self.act_rng = self.act_rng, rng
        try:
            yield
        finally:
            self.act_rng = saved

    @property
    def start_policy(self) -> PolicyNet:
        """The starting policy pi_0 (the anchor's centre) where there is one, else the current policy."""
        return self.anchor_net if self.anchor_net is not None else self.policy

    # ------------------------------------------------------------------------------ experience
    def observe(self, obs: np.ndarray, action: Any, reward: float, next_obs: np.ndarray, terminated: bool,
                truncated: bool, behaviour_logp: float) -> None:
        """Store one transition (action in the environment's format)."""
        a_cont, a_disc = self.spec.from_env(action)
        self.buffer.add(obs, a_cont, a_disc, reward, next_obs, terminated, truncated, behaviour_logp)

    def observe_batch(self, batch: Mapping[str, np.ndarray]) -> None:
        """Store a contiguous trajectory: keys obs, a_cont (normalised), a_disc, reward, next_obs,
        terminated, truncated, logp; leading axis = time."""
        self.buffer.add_batch(batch)

    def export_transitions(self, since: int = 0) -> tuple[dict[str, np.ndarray], int]:
        """Transitions added since cursor `since` (still held), as an observe_batch dict, and the new cursor."""
        return self.buffer.export(since)

    @property
    def num_transitions(self) -> int:
        return len(self.buffer)

    @property
    def transitions_added(self) -> int:
        """Transitions ever added (export_transitions' cursor), including those overwritten since."""
        return self.buffer.total

    @property
    def networks_version(self) -> int:
        """Updates made so far: the version of the networks a contribution is computed with."""
        return int(self.counters["updates"])

    def sample_states(self, n: int) -> np.ndarray:
        return self.buffer.sample_states(n)

    # -------------------------------------------------------------------------------- learning
    def update(self, group_policy: GroupPolicy | None = None, num_batches: int | None = None,
               policy_step: bool = True) -> dict[str, float]:
        """n batches, each a critic step then a policy step; diagnostics averaged over batches.

        policy_step=False is policy evaluation: critic steps only, towards the Retrace value of the
        (unchanged) target policy; used to warm the critic up on the starting policy's own experience
        before the policy follows it (docs/learner.md, "Critic warm-up")."""
        if len(self.buffer) < self.cfg.min_replay_size:
            return {"skipped_update": 1.0, "num_transitions": float(len(self.buffer))}
        start, skipped0 = time.perf_counter(), self.counters["skipped_steps"]
        group = None
        if group_policy is not None:
            self.group_net.load_state_dict(group_policy.weights)
            group = self.group_net
        diags: list[dict[str, torch.Tensor]] = []
        for _ in range(self.cfg.num_batches if num_batches is None else num_batches):
            diags.append(self._learn_batch(group, policy_step))
        self.counters["updates"] += 1
        if self.actor is not self.policy:
            self.actor.load_state_dict(self.policy.state_dict())
        out = {k: float(torch.stack([d[k] for d in diags if k in d]).float().mean()) for k in diags[0]}
        out.update(skipped_update=0.0, skipped_steps=float(self.counters["skipped_steps"] - skipped0),
                   skipped_steps_total=float(self.counters["skipped_steps"]),
                   num_transitions=float(len(self.buffer)), update_time_s=time.perf_counter() - start)
        return out

    def _tick(self, phase: str, t0: float) -> float:
        return t0 if self.profile is None else lap(self.profile, phase, t0, self.device)

    def _learn_batch(self, group: PolicyNet | None, policy_step: bool = True) -> dict[str, torch.Tensor]:
        """One batch: sample sequences, their targets, a critic step, then (policy_step) the E-step's
        weights and the M-step with its trust regions, the group term and the anchor."""
        t0 = time.perf_counter()
        b = self._sample_batch()
        t0 = self._tick("sample", t0)
        tg = self._targets(b)
        t0 = self._tick("targets", t0)
        diag = self._critic_step(b, tg)
        t0 = self._tick("critic_step", t0)
        if not policy_step:
            return diag
        e = _EStepInputs.first_steps(b, tg)
        w_c, w_d, d_e, loss = self._estep(e, diag)
        t0 = self._tick("estep", t0)
        loss = self._policy_loss(loss, e, w_c, w_d, d_e, group, diag)
        diag["policy_loss"] = loss.detach()
        if self._apply(loss, [self.policy_opt, self.dual_opt], self.policy.parameters()):
            self.counters["policy_steps"] += 1
            _polyak(self.target_policy, self.policy, 1.0 - self.cfg.tau_actor)  # tau_a = retention
        self._tick("mstep", t0)
        return diag

    def _sample_batch(self) -> _Batch:
        """B transitions as B / T replay sequences of T = retrace_steps steps, on the learner's device."""
        T = self.cfg.retrace_steps
        N = self.cfg.batch_size // T
        seq = {k: torch.as_tensor(v, device=self.device) for k, v in self.buffer.sample_sequences(N, T).items()}
        # The T + 1 states of each sequence: s_0, s'_0, ..., s'_{T-1}  -> [N * (T + 1), obs]
        states = torch.cat([seq["obs"][:, :1], seq["next_obs"]], 1).reshape(N * (T + 1), -1)
        return _Batch(seq, N, T, states)

    @torch.no_grad()
    def _targets(self, b: _Batch) -> _Targets:
        """M target-policy samples per state through the target critic, one pass: the values V(s'_t) of
        the Retrace targets (Munos et al. 2016, paper Appendix A) and the E-step's Q-values."""
        cfg, dev, K, M = self.cfg, self.device, self.spec.n_disc, self.cfg.num_action_samples
        N, T, seq = b.n, b.t, b.seq
        t_mean, t_std, t_logits = self.target_policy(b.states)
        # Samples are clipped to the action bounds: the critic scores and the M-step fits the
        # action the environment would apply (docs/learner.md).
        s_cont = (t_mean + t_std * torch.randn((M,) + t_mean.shape, device=dev, generator=self.gen)).clamp_(-1, 1)
        if K:
            u = torch.rand((M,) + t_logits.shape, device=dev, generator=self.gen).clamp_(1e-12, 1.0)
            s_disc = (t_logits - torch.log(-torch.log(u))).argmax(-1)  # Gumbel-max sampling, [M, N(T+1)]
        else:
            s_disc = torch.zeros((M, b.states.shape[0]), dtype=torch.long, device=dev)
        # In chunks of samples of at most sample_eval_chunk_rows (state, action) pairs: at paper scale
        # (107,520 pairs) the activations of one pass would be ~110 MB per layer (benchmarks/memory.py).
        # The states are encoded once for all the samples (the critic's state part is computed once per
        # state); the hidden layers run in sample_eval_dtype (docs/performance.md).
        q_samples = self.target_critic.score_samples(b.states, s_cont, s_disc, cfg.sample_eval_chunk_rows,
                                                     self.sample_dtype, cfg.fused_elu)  # [M, N(T+1)]
        v = q_samples.mean(0).reshape(N, T + 1)
        obs, a_cont, a_disc = seq["obs"], seq["a_cont"], seq["a_disc"]
        # Retrace inputs at (s_{t+1}, a_{t+1}); where continues[t] = 0 they are unused.
        q_next = self.target_critic(obs[:, 1:], a_cont[:, 1:], one_hot(a_disc[:, 1:], K))
        lp_next = policy_log_prob(*(x.reshape(N, T + 1, -1)[:, 1:T] for x in (t_mean, t_std, t_logits)),
                                  a_cont[:, 1:], a_disc[:, 1:])
        pad = torch.zeros((N, 1), device=dev)
        retrace = retrace_targets(seq["reward"], cfg.gamma * (~seq["terminated"]).float(), v[:, 1:],
                                  torch.cat([q_next, pad], 1), torch.cat([lp_next - seq["logp"][:, 1:], pad], 1),
                                  seq["continues"].float(), cfg.retrace_lambda)
        return _Targets(t_mean, t_std, t_logits, s_cont, s_disc, q_samples, retrace)

    def _critic_step(self, b: _Batch, tg: _Targets) -> dict[str, torch.Tensor]:
        """Squared Retrace error over all N * T transitions; the target critic follows (Polyak)."""
        K, NT = self.spec.n_disc, b.n * b.t
        obs, a_cont, a_disc = b.seq["obs"], b.seq["a_cont"], b.seq["a_disc"]
        q = self.critic(obs.reshape(NT, -1), a_cont.reshape(NT, -1), one_hot(a_disc.reshape(-1), K))
        critic_loss = 0.5 * (q - tg.retrace.reshape(-1)).pow(2).mean()
        if self._apply(critic_loss, [self.critic_opt], self.critic.parameters()):
            self.counters["critic_steps"] += 1
            _polyak(self.target_critic, self.critic, self.cfg.tau_critic)
        return {"critic_loss": critic_loss.detach(), "q_mean": q.detach().mean(), "target_mean": tg.retrace.mean()}

    def _estep(self, e: _EStepInputs, diag: dict[str, torch.Tensor]
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The E-step's sample weights of the torque and the gear with the temperatures' dual loss
        (MPO Eq. (7)-(9)); the gear's actions (the sampled ones, or every gear for the exact E-step).
        Its diagnostics go into `diag`."""
        cfg, K = self.cfg, self.spec.n_disc
        temp = mpo.positive(self.duals.temperature)
        scale = self._bound_scale()
        diag["bound_scale"] = torch.tensor(scale)
        loss = torch.zeros((), device=self.device)
        w_c = w_d = e.q
        d_e = e.disc
        if self.spec.n_cont:
            w_c, loss_t, d = mpo.estep_weights(e.q, temp[0], scale * cfg.xi_continuous, e.mask)
            loss = loss + loss_t
            diag.update(temperature_c=d["temperature"], kl_estep_c=d["kl_estep"])
        if K and cfg.discrete_estep == "exact":
            # Every gear action scored at the target policy's mean torque: no torque noise in the gear's
            # E-step, and actions the sampler rarely draws are still weighed (docs/learner.md).
            with torch.no_grad():
                d_e = torch.arange(K, device=self.device)[:, None].expand(K, e.states.shape[0])
                q_k = self.target_critic.score_samples(e.states, e.mean.clamp(-1, 1).expand(K, -1, -1), d_e,
                                                       cfg.sample_eval_chunk_rows, self.sample_dtype,
                                                       cfg.fused_elu)  # [K, NT]
            w_d, loss_t, d = mpo.categorical_estep_exact(q_k, e.logits, temp[1], scale * cfg.xi_discrete, e.mask)
            loss = loss + loss_t
            diag.update(temperature_d=d["temperature"], kl_estep_d=d["kl_estep"])
        elif K:
            w_d, loss_t, d = mpo.estep_weights(e.q, temp[1], scale * cfg.xi_discrete, e.mask)
            loss = loss + loss_t
            diag.update(temperature_d=d["temperature"], kl_estep_d=d["kl_estep"])
        return w_c, w_d, d_e, loss

    def _policy_loss(self, loss: torch.Tensor, e: _EStepInputs, w_c: torch.Tensor, w_d: torch.Tensor,
                     d_e: torch.Tensor, group: PolicyNet | None, diag: dict[str, torch.Tensor]) -> torch.Tensor:
        """`loss` (the E-step's) plus the M-step's weighted fit with its trust regions (paper Appendix A),
        the group KL term (paper Eq. (agent)) and the anchor (to the starting policy, or to the group policy
        with agent.anchor_centre=group), from the one online
        forward on the first T states of each sequence (summed in that order). Its diagnostics go into
        `diag`."""
        cfg, scale = self.cfg, self._bound_scale()
        mean, std, logits = self.policy(e.states)  # the one online forward: M-step, KLs and group KL
        loss_c, d_c = mpo.gaussian_mstep_loss(mean, std, e.mean, e.std, e.cont, w_c,
                                              mpo.positive(self.duals.alpha_mean), mpo.positive(self.duals.alpha_std),
                                              scale * cfg.epsilon_mean, scale * cfg.epsilon_stddev, e.mask)
        loss_d, d_d = mpo.categorical_mstep_loss(logits, e.logits, d_e, w_d,
                                                 mpo.positive(self.duals.alpha_discrete), scale * cfg.epsilon_discrete,
                                                 e.mask)
        loss = loss + loss_c + loss_d
        diag.update(d_c, **d_d)
        if self.spec.n_cont:  # the torque exploration the vehicle drives with (its drift shows in the anchor KL)
            diag["policy_std"] = mpo.masked_mean(std.detach().mean(-1), e.mask)
        if group is not None:
            with torch.no_grad():
                g_mean, g_std, g_logits = group(e.states)
            loss_g, d_g = mpo.group_kl_loss(mean, std, logits, g_mean, g_std, g_logits, cfg.group_kl_continuous,
                                            cfg.group_kl_discrete, cfg.group_kl_tolerance_continuous,
                                            cfg.group_kl_tolerance_discrete, e.mask, cfg.group_kl_form)
            diag.update(d_g, group_pull=group_pull(loss_g, loss_c + loss_d, (mean, std, logits)))
            loss = loss + loss_g
        if self.anchor_net is not None and (cfg.anchor_kl_continuous > 0 or cfg.anchor_kl_discrete > 0):
            if group is not None and cfg.anchor_centre == "group":  # the trust region moves with the fleet
                a_mean, a_std, a_logits = g_mean, g_std, g_logits
            else:
                with torch.no_grad():
                    a_mean, a_std, a_logits = self.anchor_net(e.states)
            alpha_a = mpo.positive(self.duals.alpha_anchor)
            loss_a, d_a = mpo.anchor_kl_loss(mean, std, logits, a_mean, a_std, a_logits, alpha_a[0], alpha_a[1],
                                             cfg.anchor_kl_continuous, cfg.anchor_kl_discrete, e.mask)
            loss = loss + loss_a
            diag.update(d_a)
        return loss

    def _bound_scale(self) -> float:
        """The factor on the policy's KL bounds now (`mpo.step_bound_scale` of the policy steps taken)."""
        return mpo.step_bound_scale(self.counters["policy_steps"], self.cfg.policy_step_halflife)

    def _apply(self, loss: torch.Tensor, optimisers: list[torch.optim.Optimizer], params) -> bool:
        """Backward, clip `params`' gradient norm, step; a non-finite loss or gradient skips the step
        (weights, optimiser state and duals untouched) and is counted."""
        for opt in optimisers:
            opt.zero_grad(set_to_none=True)
        ok = bool(torch.isfinite(loss))
        if ok:
            loss.backward()
            norm = nn.utils.clip_grad_norm_(list(params), self.cfg.grad_clip_norm)
            grads = [p.grad for opt in optimisers for g in opt.param_groups for p in g["params"] if p.grad is not None]
            ok = bool(torch.isfinite(norm)) and all(bool(torch.isfinite(g).all()) for g in grads)
        if not ok:
            for opt in optimisers:
                opt.zero_grad(set_to_none=True)
            self.counters["skipped_steps"] += 1
            return False
        for opt in optimisers:
            opt.step()
        return True

    # ------------------------------------------------------------------------------- weights/state
    def policy_weights(self) -> dict[str, torch.Tensor]:
        return cpu_copy(self.policy.state_dict())

    def critic_weights(self) -> dict[str, torch.Tensor]:
        return cpu_copy(self.critic.state_dict())

    def load_policy_weights(self, weights: Mapping[str, torch.Tensor]) -> None:
        """Set the policy, the target policy (= the M-step reference) and the acting copy to `weights`;
        the critics take over the policy's observation normalisation (docs/learner.md)."""
        for net in {id(n): n for n in (self.policy, self.target_policy, self.actor)}.values():
            net.load_state_dict(weights)
        if "obs_centre" in weights and "obs_half" in weights:
            for net in (self.critic, self.target_critic):
                set_obs_normalisation(net, weights["obs_centre"], weights["obs_half"])

    def set_anchor(self, weights: Mapping[str, torch.Tensor] | None) -> None:
        """The starting policy pi_0 of the anchor trust region (cfg.anchor_kl_*); None removes it."""
        if weights is None:
            self.anchor_net = None
            return
        if self.anchor_net is None:
            self.anchor_net = copy.deepcopy(self.policy).requires_grad_(False)
        self.anchor_net.load_state_dict(weights)

    def load_critic_weights(self, w: Mapping[str, torch.Tensor]) -> None:
        """Set the critic and the target critic to `w` (a warmed-up critic of the starting policy)."""
        for net in (self.critic, self.target_critic):
            net.load_state_dict(w)

    def state_dict(self) -> dict[str, Any]:
        """Networks, targets, optimisers, duals, counters and RNGs (not the buffer: see buffer.state_dict)."""
        return cpu_copy({
            "policy": self.policy.state_dict(), "target_policy": self.target_policy.state_dict(),
            "critic": self.critic.state_dict(), "target_critic": self.target_critic.state_dict(),
            "duals": self.duals.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "policy_opt": self.policy_opt.state_dict(), "dual_opt": self.dual_opt.state_dict(),
            "anchor": None if self.anchor_net is None else self.anchor_net.state_dict(),
            "counters": dict(self.counters), "gen": self.gen.get_state(),
            "act_rng": rng_state_out(self.act_rng)})

    # Where the learning has got to: the networks, their targets, the duals and the optimisers (not the
    # counters, generators, anchor or buffer), for a rollback that undoes learning (fleet.rollback_restores).
    LEARNING_STATE = ("policy", "target_policy", "critic", "target_critic", "duals", "critic_opt", "policy_opt",
                      "dual_opt")

    def learning_state(self) -> dict[str, Any]:
        """A copy of the LEARNING_STATE parts."""
        return cpu_copy({name: getattr(self, name).state_dict() for name in self.LEARNING_STATE})

    def load_learning_state(self, state: Mapping[str, Any]) -> None:
        """Put the LEARNING_STATE parts back (the acting copy follows the policy); the counters, generators,
        anchor and buffer go on."""
        for name in self.LEARNING_STATE:  # copies: an optimiser keeps the tensors it loads and steps them in place
            getattr(self, name).load_state_dict(copy.deepcopy(state[name]))
        if self.actor is not self.policy:
            self.actor.load_state_dict(self.policy.state_dict())

    def buffer_state(self) -> dict[str, Any]:
        """The replay buffer's contents and generator (kept apart from state_dict: a checkpoint may omit it)."""
        return self.buffer.state_dict()

    def load_buffer_state(self, state: Mapping[str, Any]) -> None:
        self.buffer.load_state_dict(state)

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.load_learning_state(state)
        self.set_anchor(state.get("anchor"))
        self.counters = {k: int(v) for k, v in state["counters"].items()}
        self.gen.set_state(state["gen"])
        self.act_rng.bit_generator.state = rng_state_in(state["act_rng"])


def _polyak(target: nn.Module, online: nn.Module, rate: float) -> None:
    """target <- (1 - rate) * target + rate * online (buffers copied)."""
    with torch.no_grad():
        t_params, o_params = list(target.parameters()), list(online.parameters())
        torch._foreach_lerp_(t_params, o_params, rate)
        for tb, ob in zip(target.buffers(), online.buffers()):
            tb.copy_(ob)


def group_pull(loss_group: torch.Tensor, loss_mstep: torch.Tensor, outputs: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """How strongly the group term pulls against the M-step: the norm of its gradient with respect to
    the policy's outputs (mean, std, logits at the batch's states) over the M-step loss's. 0 where the
    group term is inactive; about 1 where the two pull equally hard."""
    live = [o for o in outputs if o.requires_grad and o.numel()]
    if not live or not loss_group.requires_grad or float(loss_group.detach()) == 0.0:
        return loss_group.detach() * 0.0
    g_group = torch.autograd.grad(loss_group, live, retain_graph=True, allow_unused=True)
    g_mstep = torch.autograd.grad(loss_mstep, live, retain_graph=True, allow_unused=True)

    def norm(gs: tuple[torch.Tensor | None, ...]) -> torch.Tensor:
        return torch.sqrt(sum(((g.float() ** 2).sum() for g in gs if g is not None), torch.zeros(())))
    return (norm(g_group) / norm(g_mstep).clamp_min(1e-12)).detach()
