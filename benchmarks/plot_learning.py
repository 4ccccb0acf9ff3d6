"""Curves of benchmarks/learning.py results: fleet mean and min-max band per scheme, per seed (PNG).

    python benchmarks/plot_learning.py benchmarks/results/learning_s2_*.json --out docs/img/learning_s2.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

METRICS = (("reward_per_step", "reward / step"), ("mpg", "MPG"), ("accel_rmse", "accel RMSE [m/s²]"),
           ("shifts_per_km", "shifts / km"))
COLOURS = {"individual": "tab:blue", "shared": "tab:orange", "impala": "tab:green", "modified_impala": "tab:red"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    runs, ref = {}, None
    for f in args.files:
        d = json.loads(Path(f).read_text())
        ref = ref or d["reference"]
        for key, r in d["runs"].items():
            runs[f"{key} ({len(r['routes'])} routes)"] = r
    seeds = sorted({r["seed"] for r in runs.values()})
    fig, axes = plt.subplots(len(METRICS), len(seeds), figsize=(4.2 * len(seeds), 2.6 * len(METRICS)),
                             squeeze=False, sharex="col")
    for j, seed in enumerate(seeds):
        for i, (m, label) in enumerate(METRICS):
            ax = axes[i][j]
            for name, r in runs.items():
                if r["seed"] != seed:
                    continue
                x = [row["route"] + 1 for row in r["routes"]]
                c = COLOURS.get(r["scheme"], "k")
                ax.plot(x, [row[m]["mean"] for row in r["routes"]], color=c, label=name.split("/")[0] + name[name.index(" "):])
                ax.fill_between(x, [row[m]["min"] for row in r["routes"]], [row[m]["max"] for row in r["routes"]],
                                color=c, alpha=0.2)
            ax.axhline(ref["shipped"][m], color="k", ls="--", lw=1, label="shipped controller")
            ax.axhline(ref["tuned"][m], color="g", ls=":", lw=1, label="tuned table (anchor)")
            if j == 0:
                ax.set_ylabel(label)
            if i == 0:
                ax.set_title(f"seed {seed}")
            if i == len(METRICS) - 1:
                ax.set_xlabel("training route")
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
