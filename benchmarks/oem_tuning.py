"""Reward weights and the rule-based anchor, tuned on Scenario II *training* routes (docs/simulator.md).

1. Reward weights: for each candidate (W_fr, W_pr) (W_A, W_g, W_Tt kept), rank a family of shift
   schedules at each torque gain by reward and by MPG; keep the candidates whose rank correlation
   is >= 0.95 at every gain ("at equal tracking, more MPG scores higher"), and of those take the
   largest W_pr (the most drivability the ranking allows), then the W_fr closest to the paper's.
2. The anchor: the calibration of the grid with the best mean reward under the chosen weights.
3. The headroom: shipped calibration vs that anchor (reward, MPG) on the same training routes.

Prints one JSON object.  python benchmarks/oem_tuning.py [--routes 3]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from fleet_ray.env.config import EnvConfig, RewardWeights
from fleet_ray.env.oem import REFERENCE, SHIPPED, TUNED
from fleet_ray.env.tuning import calibration_grid, term_means, tune_calibration, weighted_reward
from fleet_ray.routes.config import ScenarioConfig
from fleet_ray.routes.scenarios import build_scenario

MASSES = (11000.0, 21000.0)
W_FR = (0.5, 0.75, 1.0)
W_PR = (0.1, 0.05, 0.03, 0.02, 0.01, 0.0)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--routes", type=int, default=3, help="training routes of Scenario II used")
    args = ap.parse_args()
    t0 = time.perf_counter()
    routes = build_scenario(ScenarioConfig(name="s2_suburban", n_synth_routes=20), 1).route_set(0)[:args.routes]
    gains = (0.1, 0.25, 0.5)
    grid = calibration_grid([1050, 1150, 1250, 1350, 1450, 1550, 1650, 1750], [300], [800, 900, 1000, 1100], gains)
    terms = [term_means(c, routes, MASSES) for c in grid]
    candidates = []
    for w_fr in W_FR:
        for w_pr in W_PR:
            w = dataclasses.replace(RewardWeights(), fuel_rate=w_fr, power_reserve=w_pr)
            rho = []
            for g in gains:
                idx = [i for i, c in enumerate(grid) if c.feedback_gain == g]
                rho.append(spearman(np.array([weighted_reward(terms[i], w) for i in idx]),
                                    np.array([terms[i]["mpg"] for i in idx])))
            candidates.append({"fuel_rate": w_fr, "power_reserve": w_pr, "spearman_by_gain": rho,
                               "ok": min(rho) >= 0.95})
    ok = [c for c in candidates if c["ok"]]
    chosen = max(ok, key=lambda c: (c["power_reserve"], -abs(c["fuel_rate"] - 0.5))) if ok else None
    cfg = EnvConfig()
    best, rows = tune_calibration(grid, routes, MASSES, cfg)
    figures = {}
    for name, cal in (("shipped", SHIPPED), ("reference", REFERENCE), ("tuned", best)):
        t = term_means(cal, routes, MASSES, cfg)
        figures[name] = {"reward_per_step": weighted_reward(t, cfg.reward), "mpg": t["mpg"], "accel_rmse": t["accel_rmse"],
                         "upshift_rpm": list(cal.upshift_rpm), "downshift_rpm": list(cal.downshift_rpm),
                         "feedback_gain": cal.feedback_gain}
    print(json.dumps({
        "benchmark": "oem_tuning", "wall_s": round(time.perf_counter() - t0, 1),
        "training_routes": [r.name for r in routes], "masses_kg": MASSES, "grid_size": len(grid),
        "weight_candidates": candidates, "chosen_weights": chosen,
        "shipped_weights": dataclasses.asdict(cfg.reward), "figures": figures,
        "tuned_matches_fleet_ray_TUNED": best == TUNED,
        "headroom_reward_per_step": figures["tuned"]["reward_per_step"] - figures["shipped"]["reward_per_step"],
    }))


if __name__ == "__main__":
    main()
