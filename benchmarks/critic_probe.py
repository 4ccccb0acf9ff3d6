"""Critic probe: the critic's Q for each gear action against Monte-Carlo returns (JSON).

Probe states come from a greedy rollout of the starting policy on a hold-out synthesised suburban
route (never a training or evaluation route): cruise states (|A_des| < 0.15 m/s^2, gear >= 4,
1,350-1,750 rpm, upshift operable) where the shipped calibration holds the gear and the tuned one
upshifts, and acceleration states (A_des > 0.3 m/s^2, 1,300-1,700 rpm). For each, the critic's
Q(s, mean torque, k) against the mean discounted return of `--rollouts` copies that take k and then
follow the stochastic policy for `--horizon` steps (then bootstrap from the critic). Reported per
set: sign agreement of the gaps Q(k) - Q(greedy) and their mean absolute error. Refused gear
changes are masked out of the policy, so there is no refused-shift error to report any more.

With `--train-routes N` one vehicle of the preset first learns for N routes (serial, individual
scheme, as benchmarks/policy_split.py), and its own critic and policy are probed on its own greedy
rollout: the question is then whether the critic of a *learned* policy is right where that policy
loses. Two more sets: "lug" (below 900 rpm, a downshift operable, demand > 0.2 m/s^2: where the
learned gear head leaves the engine short of torque) and "low_upshift" (the greedy policy upshifts
to below 900 rpm). Each set also reports the critic's bias, Q(s, greedy) - MC(s, greedy), and how the
rollout's stints below 800 rpm began (an upshift into them, or slowing down in a gear).

    python benchmarks/critic_probe.py [--preset quick] [--mass 16000] [--probes 16] [--rollouts 6]
    python benchmarks/critic_probe.py --train-routes 14 --out benchmarks/results/critic_probe/learned_r14.json
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from fleet_ray.agents import MPOLearner
from fleet_ray.agents.probe import Probe, probe_critic, probe_torque
from fleet_ray.atomic import write_text_atomic
from fleet_ray.env import PowertrainEnv
from fleet_ray.env.environment import with_mass
from fleet_ray.fleet.run import initial_policy
from fleet_ray.fleet.vehicle import Vehicle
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
    ap.add_argument("--train-routes", type=int, default=0, help="probe a vehicle after this many routes (0: the warmed clone)")
    ap.add_argument("--probe-at", type=int, nargs="*", default=[],
                    help="also probe after these training routes (one training run, several probes)")
    ap.add_argument("--torque-cut", type=float, default=0.1, help="the torque probe's cut of the first step's torque")
    ap.add_argument("--override", nargs="*", default=[], help="Hydra overrides of the training run")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    at = sorted(set(args.probe_at) | ({args.train_routes} if args.train_routes else set()))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=[
            f"preset={args.preset}", "scenario=s2_suburban", "ray=serial", "algo=individual", f"seed={args.seed}",
            "fleet.size=1", f"fleet.num_routes={max(at, default=1)}", *args.override]))
    start = initial_policy(cfg)
    route = synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
    env = PowertrainEnv(route, with_mass(cfg.env, args.mass), randomize=False)
    out = {"benchmark": "critic_probe", "preset": args.preset, "seed": args.seed, "mass_kg": args.mass,
           "route": route.name, "horizon": args.horizon, "rollouts": args.rollouts,
           "critic_warmup": {k: v for k, v in start.report.items() if k.startswith("critic_warmup")}}
    if at:
        vehicle = Vehicle(0, cfg, start, None)
        out["by_route"] = {}
        for r in range(max(at)):
            vehicle.start_route(None)
            while not vehicle.run_segment(None).route_done:
                pass
            print(f"route {r} trained ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
            if r + 1 in at:
                out["by_route"][str(r + 1)] = probe_all(vehicle.learner, env, args)
                print(json.dumps({"route": r + 1, "torque": out["by_route"][str(r + 1)]["torque"]}),
                      file=sys.stderr, flush=True)
        out.update(out["by_route"][str(max(at))])
    else:
        learner = MPOLearner(env.observation_space, env.action_space, cfg.agent, seed=args.seed)
        learner.load_policy_weights(start.policy)
        learner.load_critic_weights(start.critic)
        out.update(probe_all(learner, env, args))
    out["train_routes"], out["overrides"] = args.train_routes, args.override
    out["command"] = " ".join(["python", "benchmarks/critic_probe.py"] + sys.argv[1:])
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.out:
        write_text_atomic(Path(args.out), json.dumps(out, indent=1))
    print(json.dumps(out))


def probe_all(learner: MPOLearner, env: PowertrainEnv, args: argparse.Namespace) -> dict:
    """Every probe set on `learner`'s own greedy rollout of `env`: the gear sets (Q per gear action
    against Monte-Carlo returns) and the torque set (the effect of a cut of the first step's torque)."""
    obs, _ = env.reset(seed=0)
    sets: dict[str, list[Probe]] = {"cruise": [], "accel": [], "lug": [], "low_upshift": []}
    moving: list[Probe] = []
    rpm_trace, up_trace = [], []
    done = False
    while not done:
        action = learner.act(obs, greedy=True)[0]
        if obs[9] and obs[3] >= 4 and 1350 <= obs[6] <= 1750 and abs(obs[2]) < 0.15:
            sets["cruise"].append(Probe(copy.deepcopy(env), obs.copy()))
        if obs[9] and 1300 <= obs[6] <= 1700 and obs[2] > 0.3:
            sets["accel"].append(Probe(copy.deepcopy(env), obs.copy()))
        if obs[10] and obs[6] < 900 and obs[2] > 0.2:
            sets["lug"].append(Probe(copy.deepcopy(env), obs.copy()))
        if obs[9] and action[1] == 2 and obs[7] < 900:
            sets["low_upshift"].append(Probe(copy.deepcopy(env), obs.copy()))
        if obs[0] > 1.0 and len(rpm_trace) % 10 == 0:
            moving.append(Probe(copy.deepcopy(env), obs.copy()))
        gear_before = obs[3]
        obs, _, terminated, truncated, _ = env.step(action)
        rpm_trace.append(float(obs[6]))
        up_trace.append(bool(obs[3] > gear_before))
        done = terminated or truncated
    rng = np.random.default_rng(args.seed)
    out: dict = {}
    for name, probes in sets.items():
        pick = sorted(rng.choice(len(probes), min(args.probes, len(probes)), replace=False)) if probes else []
        res = probe_critic(learner, [probes[i] for i in pick], args.horizon, args.rollouts, args.seed)
        out[name] = {k: v for k, v in res.items() if k != "probes"} | {"candidates": len(probes)}
    # the torque set: states of the moving vehicle, evenly spaced over the route
    pick = np.linspace(0, len(moving) - 1, min(args.probes, len(moving))).round().astype(int) if moving else []
    res = probe_torque(learner, [moving[i] for i in pick], args.torque_cut, args.horizon, args.rollouts, args.seed)
    out["torque"] = {k: v for k, v in res.items() if k != "probes"} | {"candidates": len(moving)}
    out["low_rpm_stints"] = low_rpm_stints(np.asarray(rpm_trace), np.asarray(up_trace))
    return out


def low_rpm_stints(rpm: np.ndarray, upshifted: np.ndarray, limit: float = 800.0) -> dict[str, float]:
    """Steps below `limit` rpm (engine turning), grouped in stints: how many began with an upshift."""
    low = (rpm < limit) & (rpm > 0)
    starts = np.flatnonzero(low & ~np.concatenate([[False], low[:-1]]))
    by_up = int(upshifted[starts].sum()) if len(starts) else 0
    steps_by_up = 0
    for s in starts:
        if upshifted[s]:
            e = s
            while e < len(low) and low[e]:
                e += 1
            steps_by_up += e - s
    return {"step_share": float(low.mean()), "stints": int(len(starts)), "stints_begun_by_upshift": by_up,
            "step_share_in_stints_begun_by_upshift": float(steps_by_up / max(int(low.sum()), 1))}


if __name__ == "__main__":
    main()
