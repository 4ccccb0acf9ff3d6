"""How much of the gear ceiling the transmission rules take: the bound on the tuned table's trace with the
env's rules, without the upshift floor (600 rpm = idle), without the lug-limit downshift, and without
both and the reversal inhibit (JSON).  python benchmarks/results/gear_bound/relaxed_rules.py"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/: the routes of gear_bound.py
from gear_bound import scenario_route  # noqa: E402

from fleet_ray.env import OEMController, evaluate  # noqa: E402
from fleet_ray.env import gear_bound as gb  # noqa: E402
from fleet_ray.env.config import EnvConfig  # noqa: E402
from fleet_ray.env.oem import TUNED  # noqa: E402

BASE = EnvConfig()
VARIANTS = {
    "env_rules": BASE,
    "no_upshift_floor": dataclasses.replace(BASE, upshift_floor_rpm=600.0),
    "no_lug_limit": dataclasses.replace(BASE, lug_limit_downshift=False),
    "no_floor_no_lug_no_inhibit": dataclasses.replace(BASE, upshift_floor_rpm=600.0, lug_limit_downshift=False,
                                                      shift_reversal_inhibit_s=0.0),
}
KEYS = ("reward_per_step", "mpg", "shifts_per_km", "reward_fuel_rate", "reward_power_reserve", "reward_shift")

out = {}
for scenario, kind in (("s1_diverse", "eval"), ("s2_suburban", "eval"), ("s3_adaptation", "eval"), ("s2_suburban", "holdout")):
    route = scenario_route(scenario, kind)
    trace: dict[str, list] = {}
    tuned = evaluate(OEMController(BASE, TUNED), route, BASE, trace=trace)
    speed = np.concatenate([[gb.vehicle(route, BASE).start_speed], trace["speed_mps"]])
    row = {"tuned": {k: round(tuned[k], 6) for k in KEYS[:3]}}
    for name, cfg in VARIANTS.items():
        fig = gb.gear_bound(route, speed, cfg).figures
        row[name] = {k: round(fig[k], 6) for k in KEYS}
    out[route.name] = row
    print(route.name, {k: v["reward_per_step"] for k, v in row.items()}, file=sys.stderr)
print(json.dumps({"benchmark": "gear_bound_relaxed_rules", "routes": out}, indent=1))
