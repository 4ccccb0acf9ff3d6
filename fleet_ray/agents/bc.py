"""Behaviour cloning of a teacher controller into the PolicyNet (paper Section 4.2: every policy,
the group policy included, starts from the same sub-optimal policy, a clone of the OEM controller).

States come from rolling the teacher out with a little exploration noise (so the clone also sees
states slightly off the teacher's path); labels are always the teacher's action in that state.
The Gaussian mean and the gear logits are fitted by maximum likelihood; the std is fitted to a
fixed `cfg.bc_std` and the gear labels are smoothed by `cfg.bc_label_smoothing`, so the clone
keeps some exploration for MPO to work with (a perfect clone of a deterministic teacher would not).
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
from dataclasses import dataclass
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch.nn import functional as F

from fleet_ray.agents.config import MPOConfig
from fleet_ray.agents.networks import (MASKED_LOGIT, ActionSpec, PolicyNet, obs_normalisation, set_action_mask_index,
                                       set_afterstate_features, set_obs_normalisation)
from fleet_ray.validation import require

if TYPE_CHECKING:
    from fleet_ray.agents.learner import MPOLearner

# Bump when the cloning procedure changes (invalidates caches). 2: data-fitted obs normalisation;
# 3: engine-speed features, masked gear actions, label smoothing over operable actions, warmed-up critic.
BC_VERSION = 7  # 4: afterstate block; 5: faster warm-up target, experience kept; 6: Adam state; 7: reversal inhibit


@dataclass
class StartingPoint:
    """What every vehicle starts from: the cloned policy, its warmed-up critic, the clone's own
    experience (observe_batch format; it seeds each vehicle's replay buffer) and the cloning report."""

    policy: dict[str, torch.Tensor]
    critic: dict[str, torch.Tensor]
    experience: dict[str, np.ndarray]
    report: dict[str, Any]
    critic_opt: dict[str, Any] | None = None  # the warm-up's Adam state (a fresh Adam's first steps jolt the critic)

    def begin(self, learner: "MPOLearner") -> None:
        """Put `learner` at this start: the cloned policy (also its anchor), the warmed-up critic and
        its Adam state, and the clone's experience in its replay buffer (docs/learner.md, "Critic
        warm-up"). Every MPO learner of a run begins here: each vehicle's and IMPALA's central one."""
        learner.load_policy_weights(self.policy)
        learner.set_anchor(self.policy)
        learner.load_critic_weights(self.critic)
        if self.critic_opt is not None:  # a copy: Optimizer.load_state_dict keeps the tensors it is given, and
            # Adam steps them in place, so learners begun from one start would share their critic's moments
            learner.critic_opt.load_state_dict(copy.deepcopy(self.critic_opt))
        learner.observe_batch(self.experience)


def collect_teacher_states(teacher: Callable[[np.ndarray], Any], make_env: Callable[[int], gym.Env],
                           spec: ActionSpec, seed: int, num_steps: int, noise: float = 0.1
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll the teacher out (noisy execution) for num_steps; return states, normalised teacher a_cont, a_disc."""
    rng = np.random.default_rng(seed)
    states, conts, discs = [], [], []
    episode = 0
    while len(states) < num_steps:
        env = make_env(seed * 100_003 + episode)
        obs, _ = env.reset(seed=int(rng.integers(2 ** 31)))
        done = False
        while not done and len(states) < num_steps:
            a_cont, a_disc = spec.from_env(teacher(obs))
            a_cont = np.clip(a_cont, -1.0, 1.0)
            states.append(np.asarray(obs, np.float32).ravel())
            conts.append(a_cont)
            discs.append(a_disc)
            exec_cont = np.clip(a_cont + noise * rng.standard_normal(a_cont.shape), -1.0, 1.0)
            exec_disc = int(rng.integers(spec.n_disc)) if spec.n_disc and rng.random() < noise else a_disc
            obs, _, terminated, truncated, _ = env.step(spec.to_env(exec_cont.astype(np.float32), exec_disc))
            done = terminated or truncated
        episode += 1
    return np.stack(states), np.stack(conts).astype(np.float32), np.asarray(discs, np.int64)


def bc_loss(mean: torch.Tensor, std: torch.Tensor, logits: torch.Tensor, a_cont: torch.Tensor,
            a_disc: torch.Tensor, bc_std: float, smoothing: float,
            class_weights: torch.Tensor | None = None) -> torch.Tensor:
    """Gaussian NLL of the teacher torque at std bc_std + (log std - log bc_std)^2 + smoothed gear
    cross-entropy (class-weighted: shifts are rare but decide whether the clone drives at all)."""
    loss = mean.sum() * 0.0
    if mean.shape[-1]:
        loss = loss + (0.5 * ((a_cont - mean) / bc_std) ** 2).sum(-1).mean()
        loss = loss + ((torch.log(std) - np.log(bc_std)) ** 2).sum(-1).mean()
    if logits.shape[-1]:
        # Label smoothing spreads `smoothing` over the *operable* actions only (masked logits are
        # MASKED_LOGIT and carry no gradient); class weights w[label] as in F.cross_entropy.
        operable = (logits > 0.5 * MASKED_LOGIT).float()
        target = (1.0 - smoothing) * F.one_hot(a_disc, logits.shape[-1]).float() \
            + smoothing * operable / operable.sum(-1, keepdim=True)
        nll = -(target * F.log_softmax(logits, -1) * operable).sum(-1)
        w = class_weights[a_disc] if class_weights is not None else torch.ones_like(nll)
        loss = loss + (w * nll).sum() / w.sum()
    return loss


def agreement(net: PolicyNet, spec: ActionSpec, states: np.ndarray, a_cont: np.ndarray,
              a_disc: np.ndarray) -> dict[str, float]:
    """Greedy clone vs teacher on given states: gear-change accuracy (all states, and on the teacher's
    shifts), torque MAE in normalised units and in the environment's units."""
    with torch.no_grad():
        mean, _, logits = net(torch.as_tensor(states))
    out: dict[str, float] = {"num_states": float(len(states))}
    if spec.n_cont:
        err = np.abs(mean.numpy() - a_cont)
        half = 0.5 * (np.asarray(spec.high) - np.asarray(spec.low))
        out.update(torque_mae_normalised=float(err.mean()), torque_mae_env=float((err * half).mean()))
    if spec.n_disc:
        pred = logits.argmax(-1).numpy()
        shifts = a_disc != (spec.n_disc // 2)  # for the powertrain: index 1 = keep gear
        out["gear_change_accuracy"] = float((pred == a_disc).mean())
        out["shift_recall"] = float((pred[shifts] == a_disc[shifts]).mean()) if shifts.any() else float("nan")
    return out


def clone_policy(obs_space: gym.spaces.Box, action_space: gym.Space, cfg: MPOConfig,
                 teacher: Callable[[np.ndarray], Any], make_env: Callable[[int], gym.Env], seed: int,
                 num_steps: int, epochs: int, batch_size: int = 256, noise: float = 0.1,
                 holdout: float = 0.1, action_mask_index: tuple[int, ...] | None = None
                 ) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """Fit a PolicyNet to the teacher; returns (policy weights on CPU, agreement report on held-out states).

    action_mask_index: see networks.set_action_mask_index (the teacher must only pick operable actions)."""
    require(num_steps >= 10, "num_steps", num_steps, ">= 10")
    require(epochs >= 1, "epochs", epochs, ">= 1")
    spec = ActionSpec.from_space(action_space)
    states, a_cont, a_disc = collect_teacher_states(teacher, make_env, spec, seed, num_steps, noise)
    perm = np.random.default_rng(seed + 1).permutation(len(states))
    n_val = max(1, int(holdout * len(states)))
    val, train = perm[:n_val], perm[n_val:]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = PolicyNet(obs_space, spec, cfg.hidden_sizes)
        # Normalise inputs by the teacher's state statistics, not the observation bounds; the buffers
        # travel with the weights, and MPOLearner.load_policy_weights hands them to its critic.
        set_obs_normalisation(net, *obs_normalisation(states[train]))
        if action_mask_index is not None:
            set_action_mask_index(net, action_mask_index)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.bc_lr)
        s, c, d = (torch.as_tensor(x[train]) for x in (states, a_cont, a_disc))
        weights = None
        if spec.n_disc:  # class weights frequency^-p (p = 1: balanced), normalised to mean 1 over the data
            freq = torch.bincount(d, minlength=spec.n_disc).float().clamp_min(1.0) / len(d)
            weights = freq.pow(-cfg.bc_class_weight_power)
            weights = weights / (weights * freq).sum()
        loss = torch.zeros(())
        for _ in range(epochs):
            order = torch.randperm(len(train))
            for i in range(0, len(train), batch_size):
                idx = order[i:i + batch_size]
                mean, std, logits = net(s[idx])
                loss = bc_loss(mean, std, logits, c[idx], d[idx], cfg.bc_std, cfg.bc_label_smoothing, weights)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
    report = agreement(net, spec, states[val], a_cont[val], a_disc[val])
    report["final_train_loss"] = float(loss.detach())
    return {k: v.detach().clone() for k, v in net.state_dict().items()}, report


# The learner settings the starting point depends on besides the bc_* fields: the clone's networks,
# and the critic warm-up (Retrace targets, critic optimiser, sampled actions, buffer, numerics).
START_FIELDS = ("hidden_sizes", "gamma", "retrace_lambda", "retrace_steps", "critic_lr", "tau_critic",
                "batch_size", "num_action_samples", "grad_clip_norm", "replay_capacity", "sample_eval_dtype",
                "sample_eval_chunk_rows", "fused_elu", "device")
# ... and those it does not: the policy step, its duals and bounds, the group term, the anchor, and
# settings of the learner's updates after the start. Every MPOConfig field is in one of the two.
NOT_START_FIELDS = ("actor_lr", "dual_lr", "num_batches", "xi_continuous", "xi_discrete", "epsilon_mean",
                    "epsilon_stddev", "epsilon_discrete", "discrete_estep", "tau_actor", "group_kl_discrete",
                    "group_kl_continuous", "group_kl_tolerance_discrete", "group_kl_tolerance_continuous",
                    "group_kl_form", "policy_step_halflife",
                    "anchor_kl_continuous", "anchor_kl_discrete", "anchor_centre", "init_alpha_anchor", "init_temperature",
                    "init_alpha_mean", "init_alpha_stddev", "init_alpha_discrete", "min_replay_size",
                    "torch_threads")


def bc_cache_key(env_cfg: Any, cfg: MPOConfig, seed: int, num_steps: int, epochs: int) -> str:
    """Hash of everything the starting point (clone and warmed critic) depends on: the environment,
    the seed, the clone's length, every bc_* field and START_FIELDS."""
    fields = dataclasses.asdict(cfg)
    payload = {"v": BC_VERSION, "seed": seed, "env": dataclasses.asdict(env_cfg), "num_steps": num_steps,
               "epochs": epochs, **{k: v for k, v in fields.items() if k.startswith("bc_") or k in START_FIELDS}}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def warm_critic(weights: dict[str, torch.Tensor], cfg: MPOConfig, make_env: Callable[[int], gym.Env], seed: int,
                num_steps: int, critic_steps: int, afterstate: tuple[list[list[int]], list[list[float]]] | None = None,
                tau_critic: float = 0.05
                ) -> tuple[dict[str, torch.Tensor], dict[str, Any], dict[str, np.ndarray], dict[str, float]]:
    """Policy evaluation of a starting policy: roll it out as a vehicle would (stochastic, num_steps
    transitions), then `critic_steps` Retrace critic steps towards its own value, no policy step.
    With `cfg.bc_critic_ensemble` = K > 1, K critics
    (different initialisations and minibatches, the same rollouts) are warmed up and the first is
    then regressed onto their mean (`distil_critic_ensemble`). `afterstate` (index, offset)
    configures the critics' afterstate block first; critic_steps = 0 returns the untrained critic so
    configured. Policy evaluation has a fixed target, so its target critic tracks faster
    (`tau_critic`, 0.05 against the learner's 0.01). Returns (critic weights, the critic optimiser's
    state, the rollouts in observe_batch format, final losses and the ensemble's figures).

    Why (docs/learner.md, "Critic warm-up"): a fresh critic needs ~1/(tau_c (1 - gamma^T)) ~ 1,700
    steps before its values mean anything, and a policy that follows it earlier follows noise. Why
    the ensemble (the same section): one warmed-up critic's gear-action gaps are dominated by
    the noise of its initialisation and of its few episodes, and every vehicle of a fleet starts
    from that one critic."""
    from fleet_ray.agents.learner import MPOLearner, cpu_copy

    probe = make_env(0)
    warm_cfg = dataclasses.replace(cfg, tau_critic=tau_critic, min_replay_size=cfg.retrace_steps)

    def member(k: int) -> "MPOLearner":
        learner = MPOLearner(probe.observation_space, probe.action_space, warm_cfg,
                             seed=seed if k == 0 else seed * 1_000 + k)
        learner.load_policy_weights(weights)
        if afterstate is not None:
            for net in (learner.critic, learner.target_critic):
                set_afterstate_features(net, *afterstate)
        return learner

    learner = member(0)
    rng = np.random.default_rng(seed + 7)
    episode = 0
    while learner.num_transitions < num_steps:
        env = make_env(seed * 100_003 + 50_000 + episode)
        obs, _ = env.reset(seed=int(rng.integers(2 ** 31)))
        done = False
        while not done and learner.num_transitions < num_steps:
            action, logp = learner.act(obs)
            nxt, reward, terminated, truncated, _ = env.step(action)
            truncated = truncated or learner.num_transitions == num_steps - 1
            learner.observe(obs, action, reward, nxt, terminated, truncated, logp)
            obs, done = nxt, terminated or truncated
        episode += 1
    experience, _ = learner.export_transitions(0)
    members = [learner] + [member(k) for k in range(1, cfg.bc_critic_ensemble if critic_steps > 0 else 1)]
    diag: dict[str, float] = {}
    for k, m in enumerate(members):
        if k > 0:
            m.observe_batch(experience)
        for start in range(0, critic_steps, 100):
            d = m.update(num_batches=min(100, critic_steps - start), policy_step=False)
        if k == 0 and critic_steps > 0:
            diag = d
    out = {f"critic_warmup_{k}": float(v) for k, v in diag.items() if k in ("critic_loss", "q_mean", "target_mean")}
    if len(members) > 1:
        out.update(distil_critic_ensemble(learner, [m.critic for m in members], experience["obs"], seed))
    return learner.critic_weights(), cpu_copy(learner.critic_opt.state_dict()), experience, out


def distil_critic_ensemble(learner: Any, critics: list[torch.nn.Module], states: np.ndarray, seed: int,
                           steps: int = 2_000, rows: int = 4_096, lr: float = 3e-4, chunk_states: int = 4_096
                           ) -> dict[str, float]:
    """Regress learner.critic (and its target) onto the mean of `critics` at the starting policy's own
    actions: for every state, `cfg.num_action_samples` torques drawn from the policy, each with
    every operable gear action. Direct targets for all gear actions at one state fit their gaps
    directly, which TD learning from the rare shifts in the data does not. Returns the members'
    spread (sd across members of Q(s, a) minus its gear-mean at s, averaged over the rows: the
    gear-gap noise the mean removes) and the fit's final error."""
    dev = next(learner.critic.parameters()).device
    gen = torch.Generator().manual_seed(seed + 11)
    s = torch.as_tensor(states, dtype=torch.float32, device=dev)
    m = learner.cfg.num_action_samples
    noise_all = torch.randn((m, len(s), learner.spec.n_cont), generator=gen)  # drawn at once: chunking changes nothing
    parts: dict[str, list[torch.Tensor]] = {"a": [], "ok": [], "target": [], "spread": []}
    with torch.no_grad():
        for lo in range(0, len(s), chunk_states):  # bounded memory: M x chunk rows per critic call
            sc = s[lo:lo + chunk_states]
            mean, std, logits = learner.policy(sc)
            noise = noise_all[:, lo:lo + chunk_states].to(dev)
            a = (mean[None] + std[None] * noise).clamp(-1.0, 1.0)  # [M, S, 1]
            n_disc = logits.shape[-1]
            ok = logits > 0.5 * MASKED_LOGIT  # [S, K]
            obs = sc[None].expand(m, -1, -1)
            hot = [F.one_hot(torch.full(obs.shape[:2], k, device=dev), n_disc).float() for k in range(n_disc)]
            q = torch.stack([torch.stack([c(obs, a, h) for h in hot], -1) for c in critics])  # [E, M, S, K]
            centred = q - (q * ok).sum(-1, keepdim=True) / ok.sum(-1, keepdim=True)
            for key, value in (("a", a), ("ok", ok), ("target", q.mean(0)), ("spread", centred.std(0))):
                parts[key].append(value)
    a, ok = torch.cat(parts["a"], 1), torch.cat(parts["ok"], 0)
    target, spread = torch.cat(parts["target"], 1), torch.cat(parts["spread"], 1)
    okm = ok[None].expand(m, -1, -1)
    m_idx, s_idx, k_idx = torch.nonzero(okm, as_tuple=True)
    y = target[m_idx, s_idx, k_idx]
    net = learner.critic
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    err = float("nan")
    for _ in range(steps):
        pick = torch.randint(len(y), (rows,), generator=gen).to(dev)
        pred = net(s[s_idx[pick]], a[m_idx[pick], s_idx[pick]], F.one_hot(k_idx[pick], n_disc).float())
        loss = F.mse_loss(pred, y[pick])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        err = float(loss.detach())
    learner.target_critic.load_state_dict(net.state_dict())
    return {"critic_warmup_ensemble": float(len(critics)), "critic_warmup_gap_sd": float(spread[okm].mean()),
            "critic_warmup_distil_mse": err}


def clone_oem_policy(env_cfg: Any, cfg: MPOConfig, seed: int, cache_dir: str | Path | None, *,
                     num_steps: int, epochs: int, eval_route: str = "truck_regional_delivery_18t") -> StartingPoint:
    """Clone fleet_ray.env.OEMController (its shipped calibration) on the shipped truck cycles
    (randomised episodes) and warm a critic up on the clone's own rollouts; cached on disk.
    `num_steps` and `epochs` have no defaults here: the run's are RunConfig.bc_steps / bc_epochs.

    Returns a StartingPoint: the policy, the critic (warmed up over cfg.bc_critic_steps, with the
    environment's afterstate block configured; untrained when bc_critic_steps = 0), the clone's
    num_steps rollout transitions, and the report. The report
    holds the teacher agreement and `evaluate()` metrics of the OEM controller and of the greedy
    clone on `eval_route` (keys `oem_*`, `clone_*`) and the critic warm-up's final losses.
    """
    from fleet_ray.env import OEMController, make_env
    from fleet_ray.env.environment import AFTERSTATE_INDEX, AFTERSTATE_OFFSET, GEAR_ACTION_MASK_OBS
    from fleet_ray.routes import list_cycles, load_cycle

    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"oem_clone_{bc_cache_key(env_cfg, cfg, seed, num_steps, epochs)}.pt"
        if path.exists():
            saved = torch.load(path, weights_only=True)
            report = dict(saved["report"], cached=1.0)
            if report.get("eval_route") != eval_route:  # the key does not hold the route the report scores
                report.update(_start_figures(saved["weights"], env_cfg, eval_route, cfg))
            return StartingPoint(saved["weights"], saved["critic"], {k: v.numpy() for k, v in saved["experience"].items()},
                                 report, saved["critic_opt"])
    cycles = [c for c in list_cycles() if c.startswith("truck_")]
    routes = [load_cycle(c) for c in cycles]
    oem = OEMController(env_cfg)
    probe = make_env(routes[0], env_cfg)

    def env_for(i: int) -> gym.Env:
        return make_env(routes[i % len(routes)], env_cfg, randomize=True, seed=i)

    weights, report = clone_policy(probe.observation_space, probe.action_space, cfg, oem.act, env_for, seed,
                                   num_steps, epochs, action_mask_index=GEAR_ACTION_MASK_OBS)
    report.update(_start_figures(weights, env_cfg, eval_route, cfg))
    report.update(cached=0.0)
    critic, critic_opt, experience, warm = warm_critic(weights, cfg, env_for, seed, num_steps, cfg.bc_critic_steps,
                                           (AFTERSTATE_INDEX, AFTERSTATE_OFFSET))
    report.update(warm)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")  # two runs may clone the same key at once
        torch.save({"weights": weights, "report": report, "critic": critic, "critic_opt": critic_opt,
                    "experience": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in experience.items()}}, tmp)
        tmp.replace(path)
    return StartingPoint(weights, critic, experience, report, critic_opt)


def _start_figures(weights: dict[str, torch.Tensor], env_cfg: Any, eval_route: str, cfg: MPOConfig) -> dict[str, Any]:
    """The report's `evaluate()` figures of the shipped controller (`oem_*`) and of the greedy clone
    (`clone_*`) on eval_route."""
    from fleet_ray.env import OEMController, evaluate, make_env
    from fleet_ray.routes import load_cycle

    route = load_cycle(eval_route)
    probe = make_env(route, env_cfg)
    net = PolicyNet(probe.observation_space, ActionSpec.from_space(probe.action_space), cfg.hidden_sizes)
    net.load_state_dict(weights)
    spec = net.spec

    def clone_greedy(obs: np.ndarray) -> Any:
        with torch.inference_mode():
            mean, _, logits = net(torch.as_tensor(obs, dtype=torch.float32)[None])
        return spec.to_env(mean[0].numpy(), int(logits[0].argmax()))

    out: dict[str, Any] = {f"oem_{k}": float(v) for k, v in evaluate(OEMController(env_cfg).act, route, env_cfg).items()}
    out.update({f"clone_{k}": float(v) for k, v in evaluate(clone_greedy, route, env_cfg).items()})
    out["eval_route"] = eval_route
    return out
