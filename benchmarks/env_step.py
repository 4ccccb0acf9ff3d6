"""Environment steps per second, single process: a fixed action, and the OEM controller in the loop.

The env is used unwrapped (no gymnasium checker), as the fleet's vehicles use it. Episodes are
reset (randomised: mass, driver, speed noise) whenever one ends; reset time is included.
Prints one JSON object. Target (issue 2): >= 20,000 steps/s with the fixed action.

    python benchmarks/env_step.py [--steps 200000] [--cycle truck_regional_delivery_18t]
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from fleet_ray.env import OEMController, make_env
from fleet_ray.routes import load_cycle


def steps_per_second(env, policy, n_steps: int) -> float:
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    return n_steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--cycle", default="truck_regional_delivery_18t")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many timings")
    args = ap.parse_args()
    env = make_env(load_cycle(args.cycle))
    fixed = (np.array([2000.0], dtype=np.float32), 1)  # 2 kN*m at the wheels, keep the gear
    oem = OEMController()
    fixed_sps = max(steps_per_second(env, lambda _obs: fixed, args.steps) for _ in range(args.repeats))
    oem_sps = max(steps_per_second(env, oem, args.steps) for _ in range(args.repeats))
    t0 = time.perf_counter()
    for seed in range(20):
        env.reset(seed=seed)
    reset_ms = (time.perf_counter() - t0) / 20 * 1000.0
    print(json.dumps({
        "benchmark": "env_step", "cycle": args.cycle, "steps": args.steps, "repeats": args.repeats,
        "steps_per_s_fixed_action": round(fixed_sps), "steps_per_s_with_oem_controller": round(oem_sps),
        "reset_ms": round(reset_ms, 3), "target_steps_per_s": 20000, "meets_target": fixed_sps >= 20000,
        "python": platform.python_version(), "machine": platform.processor() or platform.machine(),
    }))


if __name__ == "__main__":
    main()
