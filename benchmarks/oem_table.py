"""The OEM controller on every shipped cycle at the two ends of the mass range (docs/simulator.md).

Deterministic evaluation (fleet_ray.env.evaluate: nominal driver, no noise) per cycle and mass.
Prints one JSON object; --markdown prints the docs table instead.

    python benchmarks/oem_table.py [--masses 8000 24000] [--kind truck] [--calibration shipped] [--markdown]
"""
from __future__ import annotations

import argparse
import json
import time

from fleet_ray.env import OEMController, evaluate
from fleet_ray.env.oem import REFERENCE, SHIPPED, TUNED
from fleet_ray.routes import list_cycles, load_cycle

COLUMNS = ("mpg", "accel_rmse", "shifts_per_km", "collisions")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses", type=float, nargs="+", default=[8000.0, 24000.0])
    ap.add_argument("--kind", choices=["truck", "bus", "car"], default=None, help="only one kind of cycle")
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--calibration", choices=["reference", "shipped", "tuned"], default="shipped")
    args = ap.parse_args()
    cal = {"reference": REFERENCE, "shipped": SHIPPED, "tuned": TUNED}[args.calibration]
    oem, rows, t0 = OEMController(calibration=cal), {}, time.perf_counter()
    for name in list_cycles(args.kind):
        route = load_cycle(name)
        rows[name] = {"km": round(route.distance_m / 1000.0, 1), **{
            f"{m / 1000:g}t": {k: round(v, 3) for k, v in evaluate(oem, route, mass_kg=m).items() if k in COLUMNS}
            for m in args.masses}}
    wall = time.perf_counter() - t0
    if not args.markdown:
        print(json.dumps({"benchmark": "oem_table", "calibration": args.calibration, "wall_s": round(wall, 2), "cycles": rows}))
        return
    masses = [f"{m / 1000:g}t" for m in args.masses]
    head = " | ".join(f"{m} MPG | {m} RMSE m/s² | {m} shifts/km" for m in masses)
    print(f"| cycle | km | {head} | collisions |")
    print("|---|---:|" + "---:|" * (3 * len(masses)) + "---:|")
    for name, row in rows.items():
        cells = " | ".join(f"{row[m]['mpg']:.1f} | {row[m]['accel_rmse']:.2f} | {row[m]['shifts_per_km']:.1f}"
                           for m in masses)
        print(f"| {name} | {row['km']} | {cells} | {sum(row[m]['collisions'] for m in masses)} |")


if __name__ == "__main__":
    main()
