"""The issue's targets checked on benchmarks/learning.py results; a markdown table and JSON verdicts.

    python benchmarks/learning_report.py benchmarks/results/learning_s2_*.json [--markdown]

Per (scheme, seed): the start (route -1: the clone, before learning), the mean over the last 5
routes of the fleet mean with the min-max over vehicles and routes, and the checks:
- no collapse: every vehicle at every evaluation has reward/step >= its start - 0.02 and
  shifts/km <= 3x the shipped controller's;
- improvement (shared): last-5 fleet mean reward/step better than the shipped controller's and at
  least half-way to the tuned anchor, MPG >= shipped, accel RMSE <= shipped + 0.02;
- lasting (`--blocks` prints it): the headroom closed per block of 10 routes, and whether the last
  block keeps at least 60 % with no block after the best more than 10 points below it;
- sharing (with `--blocks`, over the seeds run in both schemes): shared's spread across vehicles over
  routes 30+ (`--spread-from`) against individual's (at most half) and its fleet mean there (at least
  individual's).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def verdicts(run: dict, ref: dict, spread_from: int = 30) -> dict:
    routes = run["routes"]
    start, learned = routes[0], routes[1:]
    shipped, tuned = ref["shipped"], ref["tuned"]
    worst_drop = min(v["reward_per_step"] - s["reward_per_step"]
                     for r in learned for v, s in zip(r["vehicles"], start["vehicles"]))
    max_shifts = max(v["shifts_per_km"] for r in learned for v in r["vehicles"])
    last = learned[-5:]
    last5 = {m: float(np.mean([r[m]["mean"] for r in last])) for m in ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km")}
    # Spread across vehicles: each vehicle's last-5 mean reward/step, max - min over the fleet.
    per_vehicle = np.mean([[v["reward_per_step"] for v in r["vehicles"]] for r in last], axis=0)
    band = {m: (float(min(v[m] for r in last for v in r["vehicles"])), float(max(v[m] for r in last for v in r["vehicles"])))
            for m in last5}
    half = shipped["reward_per_step"] + 0.5 * (tuned["reward_per_step"] - shipped["reward_per_step"])
    closed = (last5["reward_per_step"] - shipped["reward_per_step"]) / (tuned["reward_per_step"] - shipped["reward_per_step"])
    return {
        "scheme": run["scheme"], "seed": run["seed"], "routes": len(learned),
        "start_reward_mean": start["reward_per_step"]["mean"], "last5": last5, "last5_vehicle_range": band,
        "last5_vehicle_spread": float(per_vehicle.max() - per_vehicle.min()),
        "worst_vehicle_drop_from_start": worst_drop, "max_vehicle_shifts_per_km": max_shifts,
        "no_collapse": bool(worst_drop >= -0.02 and max_shifts <= 3.0 * shipped["shifts_per_km"]),
        "fraction_of_headroom_closed": closed,
        "lasting": lasting(run, ref, spread_from=spread_from),
        "improvement": bool(last5["reward_per_step"] > shipped["reward_per_step"] and last5["reward_per_step"] >= half
                            and last5["mpg"] >= shipped["mpg"] and last5["accel_rmse"] <= shipped["accel_rmse"] + 0.02),
    }


def lasting(run: dict, ref: dict, block: int = 10, spread_from: int = 30) -> dict:
    """Whether a run keeps its gains (the issue "Learning that lasts"): the fleet mean's share of the
    shipped -> tuned headroom per block of `block` learned routes, the best block, the largest fall of a
    later block below it, and the spread across vehicles (max - min reward/step) averaged over the
    learned routes from `spread_from` on. `keeps` = the last full block at least 60 % and no later block
    more than 10 points below the best."""
    learned, shipped, tuned = run["routes"][1:], ref["shipped"]["reward_per_step"], ref["tuned"]["reward_per_step"]
    share = [100.0 * (r["reward_per_step"]["mean"] - shipped) / (tuned - shipped) for r in learned]
    blocks = [float(np.mean(share[i:i + block])) for i in range(0, len(share) - block + 1, block)]
    if not blocks:
        return {"blocks": [], "keeps": False}
    best = int(np.argmax(blocks))
    fall = min([b - blocks[best] for b in blocks[best + 1:]], default=0.0)
    late = learned[spread_from:]
    spread = float(np.mean([max(v["reward_per_step"] for v in r["vehicles"]) - min(v["reward_per_step"] for v in r["vehicles"])
                            for r in late])) if late else float("nan")
    # How often and how hard the group term acted there (route means of the learner's diagnostics; NaN
    # where a run did not record them: individual runs, and runs before group_active was recorded).
    acted = {k: float(np.mean([r["learner"][k] for r in late if k in r.get("learner", {})]))
             if any(k in r.get("learner", {}) for r in late) else float("nan") for k in ("group_active", "loss_group")}
    return {"blocks": blocks, "best_block": best, "last_block": blocks[-1], "fall_after_best": fall,
            "spread_from_route": spread_from, "spread": spread,
            "fleet_mean_late": float(np.mean([r["reward_per_step"]["mean"] for r in late])) if late else float("nan"),
            "group_active_late": acted["group_active"], "loss_group_late": acted["loss_group"],
            "keeps": bool(blocks[-1] >= 60.0 and fall >= -10.0)}


def shared_against_individual(out: list[dict]) -> dict:
    """The issue's sharing check over the seeds that have both a shared and an individual run: per seed
    the ratio of shared's spread across vehicles to individual's and the difference of their fleet means
    (both over the learned routes from `spread_from_route` on); mean [min, max] over those seeds.
    `holds` = the spread ratio at most 0.5 and the fleet-mean difference at least 0 in every seed."""
    by: dict[tuple[str, int], dict] = {}
    for v in out:
        la = v["lasting"]
        if la.get("blocks") and np.isfinite(la["spread"]):
            if (v["scheme"], v["seed"]) in by:
                return {"seeds": [], "error": f"{v['scheme']} seed {v['seed']} twice: pass one run of each to compare"}
            by[v["scheme"], v["seed"]] = la
    seeds = sorted(s for (scheme, s) in by if scheme == "shared" and ("individual", s) in by)
    if not seeds:
        return {"seeds": []}
    ratio = [by["shared", s]["spread"] / by["individual", s]["spread"] for s in seeds]
    gain = [by["shared", s]["fleet_mean_late"] - by["individual", s]["fleet_mean_late"] for s in seeds]
    band = lambda xs: {"mean": float(np.mean(xs)), "min": float(np.min(xs)), "max": float(np.max(xs))}  # noqa: E731
    return {"seeds": seeds, "spread_ratio": band(ratio), "fleet_mean_gain": band(gain),
            "per_seed": [{"seed": s, "spread_ratio": r, "fleet_mean_gain": g} for s, r, g in zip(seeds, ratio, gain)],
            "holds": bool(max(ratio) <= 0.5 and min(gain) >= 0.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--routes", type=int, default=0,
                    help="judge only the first N learned routes of each run (0: all); a longer run of the same "
                         "seed and settings is deterministic, so its first N routes are the N-route run")
    ap.add_argument("--spread-from", type=int, default=30,
                    help="the spread across vehicles, the late fleet mean and the group term's activity are means "
                         "over the learned routes from this one on (default 30: routes 30-59 of a 60-route run)")
    ap.add_argument("--by-scheme", action="store_true",
                    help="also a table per scheme over its seeds: mean [min, max over seeds] of the last-5 figures")
    ap.add_argument("--blocks", action="store_true",
                    help="also the headroom closed per block of 10 routes, the fall after the best block and the "
                         "spread across vehicles from route 30 (whether the run keeps its gains)")
    args = ap.parse_args()
    out, ref = [], None
    for f in args.files:
        d = json.loads(Path(f).read_text())
        ref = d["reference"]
        for _, r in sorted(d["runs"].items()):
            if args.routes:
                r = dict(r, routes=r["routes"][:args.routes + 1])
            out.append(dict(verdicts(r, ref, args.spread_from), file=Path(f).stem))
    if not args.markdown:
        print(json.dumps({"reference": ref, "runs": out, "shared_against_individual": shared_against_individual(out)}))
        return
    s, t = ref["shipped"], ref["tuned"]
    print(f"Shipped controller: {s['reward_per_step']:.4f} reward/step, {s['mpg']:.2f} MPG, RMSE {s['accel_rmse']:.3f}, "
          f"{s['shifts_per_km']:.2f} shifts/km; tuned anchor: {t['reward_per_step']:.4f}, {t['mpg']:.2f} MPG, "
          f"RMSE {t['accel_rmse']:.3f}, {t['shifts_per_km']:.2f} shifts/km.\n")
    print("| scheme | seed | routes | start | last 5: reward/step [vehicle min, max] | MPG | accel RMSE | shifts/km | headroom closed | worst drop | max shifts/km | no collapse | improvement |")
    print("|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|---|")
    for v in out:
        l5, b = v["last5"], v["last5_vehicle_range"]
        print(f"| {v['scheme']} | {v['seed']} | {v['routes']} | {v['start_reward_mean']:.4f} | {l5['reward_per_step']:.4f} "
              f"[{b['reward_per_step'][0]:.4f}, {b['reward_per_step'][1]:.4f}] | {l5['mpg']:.2f} | {l5['accel_rmse']:.3f} | "
              f"{l5['shifts_per_km']:.2f} | {100 * v['fraction_of_headroom_closed']:.0f} % | {v['worst_vehicle_drop_from_start']:+.4f} | "
              f"{v['max_vehicle_shifts_per_km']:.2f} | {'yes' if v['no_collapse'] else 'NO'} | {'yes' if v['improvement'] else 'no'} |")
    if args.blocks:
        print("\n| file | scheme | seed | headroom closed per block of 10 routes | best block | fall after it | last block | "
              f"spread across vehicles, routes {args.spread_from}+ | group term active, routes {args.spread_from}+ | its loss | keeps its gains |")
        print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|---|")
        show = lambda x, f: "–" if not np.isfinite(x) else f"{x:{f}}"  # noqa: E731
        for v in out:
            la = v["lasting"]
            if not la["blocks"]:
                continue
            print(f"| {v['file']} | {v['scheme']} | {v['seed']} | {' / '.join(f'{b:.0f}' for b in la['blocks'])} % | "
                  f"{10 * la['best_block']}–{10 * la['best_block'] + 9} | {la['fall_after_best']:+.0f} | {la['last_block']:.0f} % | "
                  f"{la['spread']:.4f} | {show(100 * la['group_active_late'], '.0f')}{'' if np.isnan(la['group_active_late']) else ' %'} | "
                  f"{show(la['loss_group_late'], '.5f')} | {'yes' if la['keeps'] else 'no'} |")
        vs = shared_against_individual(out)
        if "error" in vs:
            print(f"\nShared against individual: not compared ({vs['error']}).")
        if vs["seeds"]:
            print(f"\n| seed | shared's spread / individual's, routes {args.spread_from}+ | shared − individual fleet mean, "
                  f"routes {args.spread_from}+ |")
            print("|---:|---:|---:|")
            for row in vs["per_seed"]:
                print(f"| {row['seed']} | {row['spread_ratio']:.2f} | {row['fleet_mean_gain']:+.4f} |")
            r, g = vs["spread_ratio"], vs["fleet_mean_gain"]
            print(f"| mean [min, max] | {r['mean']:.2f} [{r['min']:.2f}, {r['max']:.2f}] | {g['mean']:+.4f} "
                  f"[{g['min']:+.4f}, {g['max']:+.4f}] |\n\nSharing holds (spread at most half, mean at least "
                  f"individual's, every seed): {'yes' if vs['holds'] else 'no'}")
    if args.by_scheme:
        print("\n| scheme | seeds | last 5: reward/step | spread across vehicles | MPG | accel RMSE | shifts/km | headroom closed |")
        print("|---|---|---|---|---|---|---|---|")
        fmt = lambda xs, f: f"{np.mean(xs):{f}} [{np.min(xs):{f}}, {np.max(xs):{f}}]"  # noqa: E731
        for scheme in dict.fromkeys(v["scheme"] for v in out):
            runs = [v for v in out if v["scheme"] == scheme]
            col = lambda m: [v["last5"][m] for v in runs]  # noqa: E731
            print(f"| {scheme} | {', '.join(str(v['seed']) for v in runs)} | {fmt(col('reward_per_step'), '.4f')} | "
                  f"{fmt([v['last5_vehicle_spread'] for v in runs], '.4f')} | {fmt(col('mpg'), '.2f')} | "
                  f"{fmt(col('accel_rmse'), '.3f')} | {fmt(col('shifts_per_km'), '.2f')} | "
                  f"{fmt([100 * v['fraction_of_headroom_closed'] for v in runs], '.0f')} % |")


if __name__ == "__main__":
    main()
