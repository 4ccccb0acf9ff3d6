"""The warm regression measured: over one serial shared fleet run, at every group update, the final
loss of Eq. (regression) of the run's own fit (sharing.warm_start and sharing.regression_iterations
as configured: by default from the previous group policy and its Adam state) against a cold fit of
--cold-iterations Adam steps on the same contributions (the version-0 policy, a fresh Adam state, the
learner's seed; `GroupPolicyLearner.cold_fit`). Prints one JSON object: every update's pair and
the distribution of warm / cold - 1, with the run's final evaluation figures.

    python benchmarks/warm_regression.py preset=smoke                       # seconds: shows it works
    python benchmarks/warm_regression.py preset=quick fleet.num_routes=20 sharing.regression_iterations=50
    python benchmarks/warm_regression.py preset=quick fleet.num_routes=20 sharing.warm_start=false  # the baseline

Arguments are Hydra overrides of the training command (fleet-ray); ray=serial and algo=shared are
set here. The cold fit runs after the run's own update returns: it changes nothing in the run (the
contributions are read, not modified), and its time is not in the coordinator's timings.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def quantiles(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs, dtype=np.float64)
    return {"min": float(a.min()), "p10": float(np.quantile(a, 0.1)), "median": float(np.median(a)),
            "p90": float(np.quantile(a, 0.9)), "max": float(a.max()), "mean": float(a.mean())}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. preset=smoke fleet.num_routes=20")
    p.add_argument("--cold-iterations", type=int, default=300, help="Adam steps of the cold reference fit")
    p.add_argument("--tolerance", type=float, default=0.01, help="the share warm / cold - 1 is compared with")
    p.add_argument("--run-dir", default="", help="the run folder (default: a temporary one, removed after)")
    a = p.parse_args(argv)

    from hydra import compose, initialize_config_dir

    from fleet_ray.fleet.run import run
    from fleet_ray.sharing import GroupPolicyLearner
    from fleet_ray.train import CONF_DIR, to_run_config

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=[*a.overrides, "ray=serial", "algo=shared"]))

    records: list[dict] = []
    own_update = GroupPolicyLearner.update
    inside = []  # the cold fit's own learner updates through the plain method

    def measured(self, contributions, experience=()):
        if inside:
            return own_update(self, contributions, experience)
        group, diag = own_update(self, contributions, experience)
        t0 = time.perf_counter()
        inside.append(True)
        try:
            cold = self.cold_fit(contributions, a.cold_iterations)
        finally:
            inside.clear()
        records.append({"version": int(diag["group_version"]), "n_agents": len(contributions),
                        "warm_final_loss": float(diag["final_loss"]), "cold_final_loss": float(cold["final_loss"]),
                        "rel_diff": float(diag["final_loss"] / cold["final_loss"] - 1.0),
                        "warm_fit_s": float(diag["t_total_s"]), "cold_fit_s": time.perf_counter() - t0})
        return group, diag

    GroupPolicyLearner.update = measured
    try:
        with tempfile.TemporaryDirectory() as tmp:
            summary = run(cfg, Path(a.run_dir or Path(tmp) / "run"), quiet=True)
    finally:
        GroupPolicyLearner.update = own_update
    rel = [r["rel_diff"] for r in records]
    out = {"benchmark": "warm_regression", "overrides": a.overrides, "scenario": cfg.scenario.name,
           "fleet_size": cfg.fleet.size, "num_routes": cfg.fleet.num_routes, "seed": cfg.seed,
           "warm_start": cfg.sharing.warm_start, "regression_iterations": cfg.sharing.regression_iterations,
           "contribution": cfg.sharing.contribution, "cold_iterations": a.cold_iterations, "updates": len(records),
           "tolerance": a.tolerance,
           "rel_diff": quantiles(rel) if rel else {},
           "share_within_tolerance": sum(r <= a.tolerance for r in rel) / len(rel) if rel else float("nan"),
           "every_update_within_tolerance": bool(rel) and max(rel) <= a.tolerance,
           "warm_fit_s_median": statistics.median(r["warm_fit_s"] for r in records) if records else float("nan"),
           "cold_fit_s_median": statistics.median(r["cold_fit_s"] for r in records) if records else float("nan"),
           "final": summary["final"], "wall_time_s": summary["wall_time_s"], "per_update": records}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
