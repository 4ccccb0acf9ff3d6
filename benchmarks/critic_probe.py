"""Critic probe: the critic's Q for each gear action against Monte-Carlo returns (JSON).

Probe states come from a greedy rollout of the starting policy on a hold-out synthesised suburban
route (never a training or evaluation route): cruise states (|A_des| < 0.15 m/s^2, gear >= 4,
1,350-1,750 rpm, upshift operable) where the shipped calibration holds the gear and the tuned one
upshifts, and acceleration states (A_des > 0.3 m/s^2, 1,300-1,700 rpm). For each, the critic's
Q(s, mean torque, k) against the mean discounted return of `--rollouts` copies that take k and then
follow the stochastic policy for `--horizon` steps (then bootstrap from the critic). Reported per
set: sign agreement of the gaps Q(k) - Q(greedy) and their mean absolute error. Refused gear
changes are masked out of the policy, so there is no refused-shift error to report any more.

    python benchmarks/critic_probe.py [--preset quick] [--mass 16000] [--probes 16] [--rollouts 6]
"""
from __future__ import annotations

import argparse
import copy
import json
import time

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from fleet_ray.agents import MPOLearner
from fleet_ray.agents.probe import Probe, probe_critic
from fleet_ray.env import PowertrainEnv
from fleet_ray.env.environment import with_mass
from fleet_ray.fleet.run import initial_policy
from fleet_ray.routes.cycles import load_cycle
from fleet_ray.routes.scenarios import SUBURBAN
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.train import CONF_DIR, to_run_config

HOLDOUT_SEED = 90_001


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mass", type=float, default=16000.0)
    ap.add_argument("--probes", type=int, default=16)
    ap.add_argument("--rollouts", type=int, default=6)
    ap.add_argument("--horizon", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=[f"preset={args.preset}", "ray=serial", f"seed={args.seed}"]))
    start = initial_policy(cfg)
    route = synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
    env = PowertrainEnv(route, with_mass(cfg.env, args.mass), randomize=False)
    learner = MPOLearner(env.observation_space, env.action_space, cfg.agent, seed=args.seed)
    learner.load_policy_weights(start.policy)
    learner.load_critic_weights(start.critic)
    obs, _ = env.reset(seed=0)
    sets: dict[str, list[Probe]] = {"cruise": [], "accel": []}
    done = False
    while not done:
        if obs[9] and obs[3] >= 4 and 1350 <= obs[6] <= 1750 and abs(obs[2]) < 0.15:
            sets["cruise"].append(Probe(copy.deepcopy(env), obs.copy()))
        if obs[9] and 1300 <= obs[6] <= 1700 and obs[2] > 0.3:
            sets["accel"].append(Probe(copy.deepcopy(env), obs.copy()))
        obs, _, terminated, truncated, _ = env.step(learner.act(obs, greedy=True)[0])
        done = terminated or truncated
    rng = np.random.default_rng(args.seed)
    out = {"benchmark": "critic_probe", "preset": args.preset, "seed": args.seed, "mass_kg": args.mass,
           "route": route.name, "horizon": args.horizon, "rollouts": args.rollouts,
           "critic_warmup": {k: v for k, v in start.report.items() if k.startswith("critic_warmup")}}
    for name, probes in sets.items():
        pick = sorted(rng.choice(len(probes), min(args.probes, len(probes)), replace=False)) if probes else []
        res = probe_critic(learner, [probes[i] for i in pick], args.horizon, args.rollouts, args.seed)
        out[name] = {k: v for k, v in res.items() if k != "probes"} | {"candidates": len(probes)}
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
