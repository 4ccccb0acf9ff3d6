"""Share of fleet wall time that is neither simulation nor learning, on local Ray.

A short shared-learning run of N vehicles (default 10). Every vehicle actor measures the CPU
time it spends simulating (env + acting), learning and evaluating; the coordinator measures
its distillation CPU time. Over the training loop (actors already up):

    overhead = 1 - busy_cpu_s / (loop_wall_s * cpus)

so Ray scheduling, serialisation, object transfers and idle waiting all count as overhead.
Start-up (runtime + actor construction, a one-off per run) is reported separately.
Prints one JSON object.

    python benchmarks/fleet_overhead.py [--size 10] [--routes 2] [--route-length 600]
    python benchmarks/fleet_overhead.py --like quick [--size 10] [--routes 2]   # the quick preset's compute per byte
    python benchmarks/fleet_overhead.py [--like quick] --ray-metrics   # with Ray's own metrics (ray.local_metrics)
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


def default_config(args: argparse.Namespace, per_actor: float) -> RunConfig:
    """The benchmark's own small fleet (2 x hidden networks, 4 batches per update, 50 regression steps)."""
    return RunConfig(
        algo="shared", seed=0,
        scenario=ScenarioConfig(name="s2_suburban", n_synth_routes=10, route_length_s=args.route_length),
        agent=MPOConfig(hidden_sizes=[args.hidden] * 2, batch_size=args.batch, num_batches=4, num_action_samples=10,
                        min_replay_size=args.batch),
        sharing=SharingConfig(regression_iterations=50, states_per_agent=args.batch, num_action_samples=10),
        fleet=FleetConfig(size=args.size, num_routes=args.routes, update_interval_s=args.update_interval),
        ray=RayConfig(mode="local", num_cpus_per_vehicle=per_actor, num_cpus_coordinator=per_actor,
                      local_metrics=args.ray_metrics),
        bc_steps=2000, bc_epochs=5,
        bc_cache_dir=str(Path(tempfile.gettempdir()) / "fleet_ray_bench_bc"),
    )


def quick_like(size: int, routes: int, per_actor: float, ray_metrics: bool) -> RunConfig:
    """preset=quick on local Ray with `size` vehicles and `routes` routes each: its networks, batches,
    group update, route length and update interval, so its compute per byte moved (its starting point
    is cached where the quick runs cache theirs)."""
    from hydra import compose, initialize_config_dir

    from fleet_ray.train import CONF_DIR, to_run_config
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return to_run_config(compose("config", overrides=[
            "preset=quick", "ray=local", "algo=shared", "seed=0", f"fleet.size={size}", f"fleet.num_routes={routes}",
            f"ray.num_cpus_per_vehicle={per_actor}", f"ray.num_cpus_coordinator={per_actor}",
            f"ray.local_metrics={str(ray_metrics).lower()}"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=10)
    ap.add_argument("--routes", type=int, default=2)
    ap.add_argument("--route-length", type=float, default=600.0, help="simulated seconds per training route")
    ap.add_argument("--update-interval", type=float, default=300.0)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--like", choices=["default", "quick"], default="default",
                    help="quick: preset=quick's settings (quick_like) with --size vehicles and --routes routes; "
                         "--route-length, --update-interval, --hidden and --batch do not apply")
    ap.add_argument("--ray-metrics", action="store_true",
                    help="ray.local_metrics=true: Ray's own metrics and 5 s process sampling, as before they were "
                         "turned off for embedded runtimes")
    args = ap.parse_args()
    cpus = os.cpu_count() or 1
    per_actor = math.floor(1000 * cpus / (args.size + 1)) / 1000  # every actor must fit
    if args.like == "quick":
        cfg = quick_like(args.size, args.routes, per_actor, args.ray_metrics)
        args.route_length, args.update_interval = cfg.scenario.route_length_s, cfg.fleet.update_interval_s
    else:
        cfg = default_config(args, per_actor)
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
        "benchmark": "fleet_overhead", "like": args.like, "ray_local_metrics": args.ray_metrics,
        "fleet_size": args.size, "routes_per_vehicle": args.routes,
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
