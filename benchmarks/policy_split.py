"""Where does a learned policy gain and lose? Its gear head and its torque head, each paired with the
clone's (or the shipped controller's) other half, on the hold-out route (JSON).

Trains one vehicle of the quick preset for --routes routes (serial, individual scheme, deterministic
in the seed), then evaluates greedily, on the synthesised hold-out route of benchmarks/learning.py
(never the scenario's evaluation route), every pairing of {clone, learned, shipped} gear with
{clone, learned, shipped} torque. The gear action of the shipped controller is its shift table, its
torque the feedback law; both read the same observation.

    python benchmarks/policy_split.py --routes 14 --override agent.retrace_steps=16 --out ...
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

from fleet_ray.agents import MPOLearner
from fleet_ray.atomic import write_text_atomic
from fleet_ray.env import OEMController, PowertrainEnv, evaluate
from fleet_ray.env.oem import SHIPPED
from fleet_ray.fleet.run import initial_policy
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.routes.cycles import load_cycle
from fleet_ray.routes.scenarios import SUBURBAN
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.train import CONF_DIR, to_run_config

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning import HOLDOUT_SEED, METRICS  # noqa: E402


RPM_BANDS = (0.0, 800.0, 1000.0, 1200.0, 1500.0, 1800.0, 1e9)


def rpm_bands(trace: dict[str, list]) -> dict[str, dict[str, float]]:
    """Per engine-speed band: share of the steps, and share of the summed squared acceleration error."""
    rpm = np.asarray(trace["engine_speed_rpm"], dtype=float)
    err2 = (np.asarray(trace["accel_mps2"], dtype=float) - np.asarray(trace["accel_des_mps2"], dtype=float)) ** 2
    out = {}
    for lo, hi in zip(RPM_BANDS[:-1], RPM_BANDS[1:]):
        sel = (rpm >= lo) & (rpm < hi)
        out[f"rpm_{lo:.0f}_{hi:.0f}" if hi < 1e9 else f"rpm_{lo:.0f}_up"] = {
            "step_share": float(sel.mean()), "sq_error_share": float(err2[sel].sum() / max(err2.sum(), 1e-12))}
    return {"rpm_bands": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--routes", type=int, default=14)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--override", nargs="*", default=[])
    ap.add_argument("--out", default="")
    ap.add_argument("--save", default="", help="also write the learned policy's weights here (torch.save)")
    args = ap.parse_args()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=[
            "preset=quick", "scenario=s2_suburban", "ray=serial", "algo=individual", f"seed={args.seed}",
            "fleet.size=1", f"fleet.num_routes={args.routes}", *args.override]))
    torch.set_num_threads(cfg.agent.torch_threads)
    route = synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
    start = initial_policy(cfg)
    vehicle = Vehicle(0, cfg, start, None)
    t0 = time.perf_counter()
    for r in range(args.routes):
        vehicle.start_route(None)
        while not vehicle.run_segment(None).route_done:
            pass
        print(f"route {r} trained ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    probe = PowertrainEnv(route, cfg.env, randomize=False)
    clone = MPOLearner(probe.observation_space, probe.action_space, cfg.agent, seed=0)
    clone.load_policy_weights(start.policy)
    oem = OEMController(cfg.env, SHIPPED)
    heads = {"clone": lambda o: clone.act(o, greedy=True)[0], "learned": lambda o: vehicle.learner.act(o, greedy=True)[0],
             "shipped": oem}
    table = {}
    for gear_by, gear_pol in heads.items():
        for torque_by, torque_pol in heads.items():
            pol = lambda o, g=gear_pol, t=torque_pol: (t(o)[0], g(o)[1])  # noqa: E731
            trace: dict[str, list] = {}
            e = evaluate(pol, route, cfg.env, trace=trace)
            table[f"gear={gear_by} torque={torque_by}"] = {m: float(e[m]) for m in METRICS} | rpm_bands(trace)
            bands = "  ".join(f"{k[4:]}: {v['step_share']:.2f}/{v['sq_error_share']:.2f}"
                              for k, v in table[f"gear={gear_by} torque={torque_by}"]["rpm_bands"].items())
            print(f"gear {gear_by:8s} torque {torque_by:8s} " + "  ".join(f"{m} {e[m]:.4f}" for m in METRICS)
                  + f"\n    rpm band: steps/sq-error share  {bands}", file=sys.stderr, flush=True)
    # The stochastic learned policy as it drives in training (its own generator), beside the greedy one:
    # a soft gear head whose argmax never shifts may still shift soon enough when sampled.
    vehicle.learner.act_rng = np.random.default_rng(12345)
    trace = {}
    e = evaluate(lambda o: vehicle.learner.act(o)[0], route, cfg.env, trace=trace)
    table["stochastic learned"] = {m: float(e[m]) for m in METRICS} | rpm_bands(trace)
    print("stochastic learned    " + "  ".join(f"{m} {e[m]:.4f}" for m in METRICS), file=sys.stderr, flush=True)
    if args.save:
        torch.save(vehicle.learner.policy_weights(), args.save)
    result = {"benchmark": "policy_split", "routes": args.routes, "seed": args.seed, "overrides": args.override,
              "eval_route": route.name, "command": " ".join(["python", "benchmarks/policy_split.py"] + sys.argv[1:]),
              "results": table}
    if args.out:
        write_text_atomic(Path(args.out), json.dumps(result, indent=1))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
