"""Route synthesis: scenario build times and synthesised-vs-source statistics (docs/routes.md).

For each representative cycle (urban, suburban, highway) and seed: the mean over n synthesised
cycles of each statistic of fleet_ray.routes.cycle_stats, next to the source's value; plus the
wall time of build_scenario for every scenario. Prints one JSON object.

    python benchmarks/route_synthesis.py [--n 50] [--seeds 0 1 2 3 4] [--fleet 15]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from fleet_ray.routes import PAPER_SCENARIOS, ROUTE_TYPES, ScenarioConfig, build_scenario, cycle_stats, load_cycle
from fleet_ray.routes import synthesize_cycles

KEYS = ("mean_speed_mps", "idle_share", "stops_per_km", "accel_std_mps2", "accel_p05_mps2", "accel_p95_mps2",
        "rpa_mps2")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--fleet", type=int, default=15)
    args = ap.parse_args()
    load_cycle(ROUTE_TYPES[0])  # parse the CSVs once, outside the timings
    build_s = {}
    for name in PAPER_SCENARIOS:
        t0 = time.perf_counter()
        build_scenario(ScenarioConfig(name=name, n_synth_routes=args.n), args.fleet)
        build_s[name] = round(time.perf_counter() - t0, 3)
    stats = {}
    for name in ROUTE_TYPES:
        source = cycle_stats(load_cycle(name))
        per_seed = []
        for seed in args.seeds:
            syn = [cycle_stats(r) for r in synthesize_cycles(load_cycle(name), args.n, seed)]
            per_seed.append({k: round(float(np.mean([s[k] for s in syn])), 4) for k in KEYS})
        stats[name] = {"source": {k: round(source[k], 4) for k in KEYS}, "synth_mean_per_seed": per_seed}
    print(json.dumps({"benchmark": "route_synthesis", "n": args.n, "fleet": args.fleet,
                      "build_scenario_s": build_s, "stats": stats}))


if __name__ == "__main__":
    main()
