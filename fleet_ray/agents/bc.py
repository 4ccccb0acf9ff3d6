"""Behaviour cloning of a teacher controller into the PolicyNet (paper Section 4.2: every policy,
the group policy included, starts from the same sub-optimal policy, a clone of the OEM controller).

States come from rolling the teacher out with a little exploration noise (so the clone also sees
states slightly off the teacher's path); labels are always the teacher's action in that state.
The Gaussian mean and the gear logits are fitted by maximum likelihood; the std is fitted to a
fixed `cfg.bc_std` and the gear labels are smoothed by `cfg.bc_label_smoothing`, so the clone
keeps some exploration for MPO to work with (a perfect clone of a deterministic teacher would not).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch.nn import functional as F

from fleet_ray.agents.config import MPOConfig
from fleet_ray.agents.networks import ActionSpec, PolicyNet, obs_normalisation, set_obs_normalisation
from fleet_ray.validation import require

BC_VERSION = 2  # bump when the cloning procedure changes (invalidates caches); 2: data-fitted obs normalisation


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
        loss = loss + F.cross_entropy(logits, a_disc, weight=class_weights, label_smoothing=smoothing)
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
                 holdout: float = 0.1) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """Fit a PolicyNet to the teacher; returns (policy weights on CPU, agreement report on held-out states)."""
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


def bc_cache_key(env_cfg: Any, cfg: MPOConfig, seed: int, num_steps: int, epochs: int) -> str:
    """Hash of everything the clone depends on."""
    payload = {"v": BC_VERSION, "hidden": list(cfg.hidden_sizes), "seed": seed, "env": dataclasses.asdict(env_cfg),
               "num_steps": num_steps, "epochs": epochs,
               **{k: v for k, v in dataclasses.asdict(cfg).items() if k.startswith("bc_")}}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def clone_oem_policy(env_cfg: Any, cfg: MPOConfig, seed: int, cache_dir: str | Path | None,
                     num_steps: int = 40_000, epochs: int = 20, eval_route: str = "truck_regional_delivery_18t"
                     ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Clone fleet_ray.env.OEMController on the shipped truck cycles (randomised episodes), cached on disk.

    The report holds the teacher agreement and `evaluate()` metrics of the OEM controller and of the
    greedy clone on `eval_route` (keys `oem_*`, `clone_*`).
    """
    from fleet_ray.env import OEMController, evaluate, make_env
    from fleet_ray.routes import list_cycles, load_cycle

    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"oem_clone_{bc_cache_key(env_cfg, cfg, seed, num_steps, epochs)}.pt"
        if path.exists():
            saved = torch.load(path, weights_only=True)
            return saved["weights"], dict(saved["report"], cached=1.0)
    cycles = [c for c in list_cycles() if c.startswith("truck_")]
    routes = [load_cycle(c) for c in cycles]
    oem = OEMController(env_cfg)
    probe = make_env(routes[0], env_cfg)

    def env_for(i: int) -> gym.Env:
        return make_env(routes[i % len(routes)], env_cfg, randomize=True, seed=i)

    weights, report = clone_policy(probe.observation_space, probe.action_space, cfg, oem.act, env_for, seed,
                                   num_steps, epochs)
    net = PolicyNet(probe.observation_space, ActionSpec.from_space(probe.action_space), cfg.hidden_sizes)
    net.load_state_dict(weights)
    spec = net.spec

    def clone_greedy(obs: np.ndarray) -> Any:
        with torch.inference_mode():
            mean, _, logits = net(torch.as_tensor(obs, dtype=torch.float32)[None])
        return spec.to_env(mean[0].numpy(), int(logits[0].argmax()))

    route = load_cycle(eval_route)
    report.update({f"oem_{k}": float(v) for k, v in evaluate(oem.act, route, env_cfg).items()})
    report.update({f"clone_{k}": float(v) for k, v in evaluate(clone_greedy, route, env_cfg).items()})
    report.update(eval_route=eval_route, cached=0.0)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save({"weights": weights, "report": report}, tmp)
        tmp.replace(path)
    return weights, report
