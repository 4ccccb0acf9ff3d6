"""Learned policies as a share of shipped -> tuned and of shipped -> the gear bound (JSON).

Reads benchmarks/learning.py results and the gear bound (benchmarks/gear_bound.py's JSON) of the
same route, and prints per (scheme, seed) the last-5-routes fleet mean reward/step and its share of
each gap: (learned - shipped) / (ceiling - shipped), for the tuned table, the bound on the tuned
table's speed trace (gears only) and the bound on the driver's desired trace (gears and tracking).

    python benchmarks/bound_shares.py --bound benchmarks/results/gear_bound/bound.json \\
        benchmarks/results/gear_anchor/learning_s2_shared_s*_ad10.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

CEILINGS = ("tuned", "bound_tuned_trace", "bound_desired_trace")


def bound_for(bound: dict, route: str) -> dict:
    """The bound.json entry (eval or holdout of some scenario) computed on `route`."""
    for scen in bound["scenarios"].values():
        for entry in scen.values():
            if entry.get("route") == route:
                return entry
    raise SystemExit(f"bound_shares: route {route!r}: not in the bound file (run benchmarks/gear_bound.py on it)")


def shares(learning: dict, bound: dict, last: int = 5) -> dict:
    entry = bound_for(bound, learning["eval_route"])
    shipped = entry["shipped"]["reward_per_step"]
    out = {"route": learning["eval_route"], "shipped": shipped,
           **{c: entry[c]["reward_per_step"] for c in CEILINGS}, "runs": {}}
    for key, run in learning["runs"].items():
        learned = float(np.mean([r["reward_per_step"]["mean"] for r in run["routes"][1:][-last:]]))
        out["runs"][key] = {"routes": len(run["routes"]) - 1, f"last{last}_reward_per_step": learned,
                            **{f"share_of_shipped_to_{c}": (learned - shipped) / (entry[c]["reward_per_step"] - shipped)
                               for c in CEILINGS}}
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="benchmarks/learning.py JSON files")
    ap.add_argument("--bound", required=True, help="benchmarks/gear_bound.py JSON")
    ap.add_argument("--last", type=int, default=5, help="routes averaged at the end of each run")
    args = ap.parse_args(argv)
    bound = json.loads(Path(args.bound).read_text())
    result = {"command": " ".join(["python", "benchmarks/bound_shares.py"] + sys.argv[1:]), "files": {}}
    for f in args.files:
        result["files"][f] = shares(json.loads(Path(f).read_text()), bound, args.last)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
