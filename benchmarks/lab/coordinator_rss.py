"""The coordinator's memory over many group updates, in one process and without Ray (JSON).

The soak (benchmarks/soak.py) found the coordinator actor's RSS growing about 2.4 MB per route. This
drives a `Coordinator` alone, as the fleet does: every update takes one new values contribution from
each of N vehicles (3,072 states each, 3 x 128 networks, as in preset=quick) and regresses. It samples
the process's RSS every --every updates and, with --trace, the Python allocations that grew between the
first sample after --warmup and the end (tracemalloc). A flat RSS here puts a growth seen on Ray outside
the coordinator's own code (its Ray side: object references, transfers, the worker's buffers).

    python benchmarks/lab/coordinator_rss.py --updates 400 --vehicles 10 > coordinator_rss.json
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import sys
import time
import tracemalloc

import gymnasium as gym
import numpy as np
import ray  # noqa: F401  (puts Ray's vendored psutil on the path)
import torch

import psutil  # noqa: E402  (Ray's copy)
from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
from fleet_ray.config import RunConfig
from fleet_ray.core import AgentContribution, SegmentOutput
from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.sharing import GroupPolicyLearner
from fleet_ray.sharing.batched import agent_values

# The environment's spaces (six observation values; wheel torque and a gear action), as the tests use them.
OBS = gym.spaces.Box(np.array([0, -3, -3, 1, -3, 1], np.float32), np.array([30, 3, 3, 10, 3, 10], np.float32))
ACT = gym.spaces.Tuple((gym.spaces.Box(-18e3, 18e3, (1,), np.float32), gym.spaces.Discrete(3)))
HIDDEN = [128, 128, 128]


def contributions(n: int, states: int, cfg, seed: int = 0) -> list[AgentContribution]:
    """N vehicles' values contributions from random networks at random states."""
    rng, spec = np.random.default_rng(seed), ActionSpec.from_space(ACT)
    out = []
    for i in range(n):
        torch.manual_seed(100 + i)
        p, q = PolicyNet(OBS, spec, HIDDEN), CriticNet(OBS, spec, HIDDEN)
        s = rng.uniform(OBS.low, OBS.high, (states, 6)).astype(np.float32)
        v = agent_values(p, q, s, spec, cfg.value_action_sampling, cfg.num_action_samples, i, cfg.eval_chunk_rows)
        out.append(AgentContribution(i, None, None, s, values=v, sample_seed=i))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=400)
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--states", type=int, default=3072)
    ap.add_argument("--iterations", type=int, default=5, help="regression steps per update (memory does not depend on it)")
    ap.add_argument("--every", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=40)
    ap.add_argument("--trace", action="store_true", help="also the largest Python allocation growths (slower)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    base = RunConfig()
    cfg = dataclasses.replace(base, agent=dataclasses.replace(base.agent, hidden_sizes=HIDDEN),
                              sharing=dataclasses.replace(base.sharing, states_per_agent=args.states,
                                                          regression_iterations=args.iterations))
    init = GroupPolicyLearner(OBS, ACT, HIDDEN, cfg.sharing, seed=7).published().weights
    coordinator = Coordinator(cfg, init, OBS, ACT)
    made = contributions(args.vehicles, args.states, cfg.sharing)
    proc, series, snap0 = psutil.Process(), [], None
    if args.trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    for u in range(args.updates + 1):
        for c in made:  # a new message each time, as one arriving from a vehicle
            coordinator.submit(SegmentOutput(c.vehicle_id, 1, False, contribution=dataclasses.replace(
                c, states=c.states.copy(), networks_version=u)))
        coordinator.update()
        if u % args.every == 0:
            gc.collect()
            series.append([u, round(proc.memory_info().rss / 2**20, 1)])
            print(f"update {u}: RSS {series[-1][1]} MB", file=sys.stderr, flush=True)
        if args.trace and u == args.warmup:
            snap0 = tracemalloc.take_snapshot()
    late = [(u, r) for u, r in series if u >= args.warmup]
    slope = float(np.polyfit(*zip(*late), 1)[0]) if len(late) >= 2 else float("nan")
    out = {"benchmark": "coordinator_rss", "command": " ".join(["python", "benchmarks/lab/coordinator_rss.py"] + sys.argv[1:]),
           "vehicles": args.vehicles, "states_per_agent": args.states, "hidden": HIDDEN, "updates": args.updates,
           "rss_mb": series, "slope_mb_per_update_after_warmup": slope,
           "range_mb_after_warmup": [min(r for _, r in late), max(r for _, r in late)] if late else None,
           "wall_s": round(time.perf_counter() - t0, 1)}
    if args.trace and snap0 is not None:
        out["python_growth_top"] = [str(s) for s in tracemalloc.take_snapshot().compare_to(snap0, "lineno")[:8]]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
