"""How much of the pooled states do the group regression's advantage weights keep? (JSON)

A shared fleet of the quick preset on s2_suburban runs serially for --routes routes, once per
`sharing.value_action_sampling` mode (the M actions of V_i(s) in paper Eq. (value): "uniform" over the
action space, the paper's reading, or "policy", a ~ pi_i). After every group update it records the
advantage weights' effective sample size as a fraction of the pooled states (Kish: (sum zeta)^2 /
(n sum zeta^2)), the advantage's mean and spread, the fit (mean KL(group || agent)), the group
policy's greedy reward/step on the hold-out route, and the vehicles' KL to the group policy in
their last segment (what the group term of Eq. (agent) pulls on). docs/sharing.md, "Advantage weights".

    python benchmarks/group_weights.py --seed 1 --routes 2 --out benchmarks/results/group_value/group_weights_s1.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from fleet_ray.atomic import write_text_atomic
from fleet_ray.env import PowertrainEnv
from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.fleet.run import initial_policy
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.routes.cycles import load_cycle
from fleet_ray.routes.scenarios import SUBURBAN
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.train import CONF_DIR, to_run_config
from learning import HOLDOUT_SEED, group_evaluator  # the hold-out route and the group's greedy evaluation

DIAG = ("zeta_ess_fraction", "advantage_mean", "advantage_std", "kl_group_agent_mean", "kl_group_agent_max")


def run(mode: str, seed: int, vehicles: int, routes: int, log) -> list[dict]:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=[
            "preset=quick", "scenario=s2_suburban", "ray=serial", "algo=shared", f"seed={seed}",
            f"fleet.size={vehicles}", f"fleet.num_routes={routes}", f"sharing.value_action_sampling={mode}"]))
    torch.set_num_threads(cfg.agent.torch_threads)
    eval_route = synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
    start = initial_policy(cfg)
    fleet = [Vehicle(i, cfg, start, None) for i in range(cfg.fleet.size)]
    env = PowertrainEnv(eval_route, cfg.env, randomize=False)
    coordinator = Coordinator(cfg, start, env.observation_space, env.action_space)
    group_eval = group_evaluator(coordinator, env, cfg, eval_route)
    rows = []
    for r in range(routes):
        for v in fleet:
            v.start_route(coordinator.latest())
        running = list(fleet)
        while running:
            outs = [v.run_segment(coordinator.latest()) for v in running]
            for out in outs:
                coordinator.submit(out)
            diag = coordinator.update()
            if diag:
                e = group_eval()
                row = {"route": r, "version": int(diag["version"]), **{k: float(diag[k]) for k in DIAG},
                       "group_greedy_reward_per_step": float(e["reward_per_step"]),
                       "vehicle_kl_group_c": [float(o.learner.get("kl_group_c", np.nan)) for o in outs],
                       "vehicle_kl_group_d": [float(o.learner.get("kl_group_d", np.nan)) for o in outs]}
                rows.append(row)
                log(f"  {mode} route {r} v{row['version']}: ESS {row['zeta_ess_fraction']:.4f}  "
                    f"adv {row['advantage_mean']:+.3f}±{row['advantage_std']:.3f}  "
                    f"KL(g||a) {row['kl_group_agent_mean']:.4f}  group {row['group_greedy_reward_per_step']:.4f}  "
                    f"vehicles' torque KL to it {np.nanmax(row['vehicle_kl_group_c']):.4f}")
            running = [v for v, o in zip(running, outs) if not o.route_done]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--vehicles", type=int, default=5)
    ap.add_argument("--routes", type=int, default=2)
    ap.add_argument("--modes", nargs="+", default=["uniform", "policy"], choices=["uniform", "policy"])
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    result = {"benchmark": "group_weights", "preset": "quick", "scenario": "s2_suburban", "seed": args.seed,
              "vehicles": args.vehicles, "routes": args.routes, "eval_route": "hold-out (synthesis seed 90001)",
              "command": " ".join(["python", "benchmarks/group_weights.py"] + sys.argv[1:]), "modes": {}}
    for mode in args.modes:
        t0 = time.perf_counter()
        rows = run(mode, args.seed, args.vehicles, args.routes, log)
        ess = [r["zeta_ess_fraction"] for r in rows]
        result["modes"][mode] = {
            "wall_s": round(time.perf_counter() - t0, 1), "updates": rows,
            "summary": {"zeta_ess_fraction_median": float(np.median(ess)), "zeta_ess_fraction_min": float(np.min(ess)),
                        "kl_group_agent_mean_max": float(max(r["kl_group_agent_mean"] for r in rows)),
                        "group_greedy_reward_per_step_worst": float(min(r["group_greedy_reward_per_step"] for r in rows)),
                        "vehicle_kl_group_c_max": float(np.nanmax([max(r["vehicle_kl_group_c"]) for r in rows]))}}
    if args.out:
        write_text_atomic(Path(args.out), json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "modes"}
                     | {"summary": {m: r["summary"] for m, r in result["modes"].items()}}))


if __name__ == "__main__":
    main()
