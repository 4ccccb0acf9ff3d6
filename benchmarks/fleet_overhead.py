"""Share of fleet wall time that is neither simulation nor learning, on local Ray.

A short shared-learning run of N vehicles (default 10). Every vehicle actor measures the CPU
time it spends simulating (env + acting), learning and evaluating; the coordinator measures
its distillation CPU time. Over the training loop (actors already up):

    overhead = 1 - busy_cpu_s / (loop_wall_s * cpus)

so Ray scheduling, serialisation, object transfers and idle waiting all count as overhead.
Start-up (runtime + actor construction, a one-off per run) is reported separately.
Prints one JSON object.

    python benchmarks/fleet_overhead.py [--size 10] [--routes 2] [--route-length 600]
"""
from __future__ import annotations

import argparse
import json
import math
import time
import os
import tempfile
from pathlib import Path

from fleet_ray.agents.config import MPOConfig
from fleet_ray.config import FleetConfig, RayConfig, RunConfig
from fleet_ray.fleet import run
from fleet_ray.routes.config import ScenarioConfig
from fleet_ray.sharing.config import SharingConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=10)
    ap.add_argument("--routes", type=int, default=2)
    ap.add_argument("--route-length", type=float, default=600.0, help="simulated seconds per training route")
    ap.add_argument("--update-interval", type=float, default=300.0)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args()
    cpus = os.cpu_count() or 1
    per_actor = math.floor(1000 * cpus / (args.size + 1)) / 1000  # every actor must fit
    cfg = RunConfig(
        algo="shared", seed=0,
        scenario=ScenarioConfig(name="s2_suburban", n_synth_routes=10, route_length_s=args.route_length),
        agent=MPOConfig(hidden_sizes=[args.hidden] * 2, batch_size=args.batch, num_batches=4, num_action_samples=10,
                        min_replay_size=args.batch),
        sharing=SharingConfig(regression_iterations=50, states_per_agent=args.batch, num_action_samples=10),
        fleet=FleetConfig(size=args.size, num_routes=args.routes, update_interval_s=args.update_interval),
        ray=RayConfig(mode="local", num_cpus_per_vehicle=per_actor, num_cpus_coordinator=per_actor),
        bc_steps=2000, bc_epochs=5,
        bc_cache_dir=str(Path(tempfile.gettempdir()) / "fleet_ray_bench_bc"),
    )
    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        s = run(cfg, Path(d) / "run", quiet=True)
        driver_cpu = time.process_time() - c0  # BC (cached), outputs, ray.wait: the driver's share
    loop, busy = s["loop_s"], s["busy_cpu_s"]
    spent = s.get("loop_cpu_s") or {}
    breakdown = {}
    if spent:  # where the loop's loop_wall x cpus CPU-seconds went (Linux /proc)
        actors = spent["vehicle_processes"] + spent["coordinator_process"]
        breakdown = {
            "compute_sim_learn_eval_distil": busy,
            "actor_processes_beyond_compute": actors - busy,  # Ray's worker core, (de)serialisation, waits
            "driver": spent["driver"],
            "other_processes_ray_daemons": spent["other_processes"],
            "idle": spent["idle"],
        }
        capacity = loop * cpus
        breakdown = {k: {"cpu_s": round(v, 3), "share": round(v / capacity, 4)} for k, v in breakdown.items()}
    print(json.dumps({
        "benchmark": "fleet_overhead", "fleet_size": args.size, "routes_per_vehicle": args.routes,
        "route_length_s": args.route_length, "cpus": cpus,
        "loop_wall_s": round(loop, 3), "startup_s": round(s["startup_s"], 3), "busy_cpu_s": round(busy, 3),
        "overhead_share": round(1.0 - busy / (loop * cpus), 4),
        "driver_cpu_s_whole_run": round(driver_cpu, 3),
        "bytes_moved_per_route": int(s["bytes_moved"] / max(1, args.size * args.routes)),
        "target_overhead_share": 0.05,
        "loop_cpu_breakdown": breakdown,
        "other_processes_busiest_cpu_s": s.get("loop_cpu_s_other_by_process", {}),
    }))


if __name__ == "__main__":
    main()
