"""`write_report`: run folders -> the paper's figures (PNG) and a Markdown summary."""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

import pandas as pd

from fleet_ray.report import figures
from fleet_ray.report.claims import LAST, claims_table, run_figures
from fleet_ray.report.load import RunTables, load_runs
from fleet_ray.report.markdown import markdown_table
from fleet_ray.report.stats import (COMPONENTS, final_evaluations, over_seeds, reward_vs_fleet_size,
                                    scheme_order, sharing_activity, update_times)


RUN_METRICS = ["reward_per_step", "mpg", "accel_rmse", "shifts_per_km", "collisions"]
REFERENCE_ROWS = (("shipped", "shipped controller"), ("tuned", "tuned table"))


def _runs_table(t: RunTables) -> pd.DataFrame:
    """Per run the fleet mean of every vehicle's last evaluation (`collisions`: the share of vehicles
    whose last evaluation collided), scenario by scenario, each scenario's runs followed by the
    shipped controller's and the tuned table's rows on the same evaluation route (where the runs'
    summary.json have them)."""
    final = final_evaluations(t.metrics)
    if "collisions" not in final.columns:
        final = final.assign(collisions=float("nan"))
    keys = ["run", "scenario", "scheme", "fleet_size", "seed"]
    routes = t.metrics.groupby(keys)["route_idx"].max().add(1).rename("routes")
    means = final.groupby(keys)[RUN_METRICS].mean()
    runs = means.join(routes).reset_index()[keys + ["routes", *RUN_METRICS]].astype(object)
    rows = []
    for scen in sorted(runs["scenario"].unique()):
        rows += runs[runs["scenario"] == scen].sort_values("run").to_dict("records")
        for name, label in REFERENCE_ROWS:
            ref = getattr(t, name)
            if ref.empty or scen not in set(ref["scenario"]):
                continue
            figures = ref.set_index("scenario").loc[scen]
            rows.append({"run": label, "scenario": scen, "scheme": "(reference)", "fleet_size": "", "seed": "",
                         "routes": "", **{k: float(figures[k]) if k in figures.index else float("nan")
                                          for k in RUN_METRICS}})
    return pd.DataFrame(rows, columns=runs.columns)


def write_report(paths: Iterable[str | Path], out_dir: str | Path, fleet_sizes: Sequence[int] = ()) -> list[Path]:
    """Write every figure the runs below `paths` support, and summary.md, into out_dir; return the files.

    fleet_sizes restricts the per-fleet-size figures (learning curves, distributions); () = all."""
    t = load_runs(paths)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    notes: list[str] = []
    rvf = reward_vs_fleet_size(t.metrics)
    spread = spread_vs_fleet_size(t.metrics)
    times = update_times(t.timings)
    refs, tuned = ({r["scenario"]: r.drop("scenario").to_dict() for _, r in df.iterrows()} if not df.empty else {}
                   for df in (t.shipped, t.tuned))
    for scen in sorted(t.metrics["scenario"].unique()):
        if scen not in refs:
            notes.append(f"no shipped-controller reference line for {scen}: its runs' summary.json has no "
                         "\"shipped\" figures (made before they were recorded, or unfinished)")
        m = t.metrics[t.metrics["scenario"] == scen]
        for n in sorted(m["fleet_size"].unique()):
            if fleet_sizes and n not in fleet_sizes:
                continue
            mn = m[m["fleet_size"] == n]
            written.append(figures.plot_learning_curves(
                mn, f"{scen}: learning progression, {n} vehicles (mean, min-max band)",
                out / f"learning_curves_{scen}_n{n}.png", refs.get(scen), tuned.get(scen)))
            written.append(figures.plot_distributions(
                mn, f"{scen}: evaluations of {n}-vehicle fleets", out / f"distributions_{scen}_n{n}.png"))
        written.append(figures.plot_reward_vs_fleet_size(
            rvf[rvf["scenario"] == scen], f"{scen}: reward per step vs fleet size",
            out / f"reward_vs_fleet_size_{scen}.png", spread[spread["scenario"] == scen]))
        ts = times[times["scenario"] == scen]
        if ts.empty:
            notes.append(f"`update_cost_{scen}.png` not drawn: no group or central updates in the {scen} runs "
                         "(only the individual scheme?)")
        else:
            written.append(figures.plot_update_cost(ts, f"{scen}: group / central policy update cost",
                                                    out / f"update_cost_{scen}.png"))
    summary = out / "summary.md"
    claims = claims_table(t.metrics)
    claims.to_csv(out / "claims.csv", index=False)
    summary.write_text(_summary_markdown(t, rvf, times, written, notes, claims))
    return written + [out / "claims.csv", summary]


def spread_vs_fleet_size(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per scenario, scheme and fleet size: the spread across vehicles (max - min reward/step over the
    last evaluations, claims.run_figures), mean and 95 % bootstrap interval over seeds."""
    return over_seeds(run_figures(metrics), "spread")


def _summary_markdown(t: RunTables, rvf: pd.DataFrame, times: pd.DataFrame, figs: list[Path],
                      notes: list[str], claims: pd.DataFrame) -> str:
    schemes = ", ".join(scheme_order(t.metrics["scheme"]))
    lines = ["# fleet_ray report", "",
             f"{len(t.run_dirs)} run folder(s), {len(t.metrics)} evaluation rows; schemes: {schemes}.", "",
             "## Runs (last evaluation of every vehicle, fleet mean)", "",
             "Each scenario's runs, then the shipped controller (the start of every clone) and the tuned table "
             "(the rule-based headroom anchor) on the same evaluation route; `collisions` is the share of the "
             "fleet's vehicles whose last evaluation ended in a collision.", "", markdown_table(_runs_table(t)), "",
             "## Reward per step against fleet size",
             "", "Per run: the fleet-mean reward per step of each evaluation, averaged over the training "
             "routes; then, over the seeds of each scheme and fleet size (one run per seed), the mean, the std and "
             "the 95 % BCa bootstrap interval of the mean (`ci_lo`, `ci_hi`; with 3 seeds it is wide "
             "and covers less than 95 %).", "",
             markdown_table(rvf), ""]
    lines += ["## Claims (paper Section 5)", "",
              f"Each claim judged over seeds (one run per seed) on the last {LAST} evaluations of every run, "
              "with the 95 % bootstrap interval of the mean over seeds beside each figure; verdicts: holds "
              "(one-sided permutation test p <= 0.05 in the claimed direction), does not hold (p <= 0.05 the "
              "other way), inconclusive, not run (the runs it needs are missing), not tested (the runs' "
              "scale cannot test it). With 3 seeds per side the smallest one-sided p is 0.05. Also in "
              "`claims.csv`.", "", markdown_table(claims, ".2g"), ""]
    activity = sharing_activity(t.timings)
    if not activity.empty:
        lines += ["## Is the group term acting? (learner updates of the vehicles with a group policy)", "",
                  "`share_active`: learner updates whose group loss of Eq. (agent) is non-zero (the group KL "
                  "left its free band ε_g); the group loss next to the MPO policy loss; the median group KL "
                  "per part; `zeta_ess_median`: the median share of the pooled states the group updates' "
                  "advantage weights kept (Kish's effective sample size; docs/sharing.md).", "", markdown_table(activity, ".3g"), ""]
    lines += ["## Group / central update cost", ""]
    if times.empty:
        lines += ["No group-policy or central-learner updates in these runs.", ""]
    else:
        cols = ["scenario", "scheme", "kind", "fleet_size", "n", "t_total_mean", "t_total_std", *COMPONENTS,
                "bytes_received"]
        lines += ["Seconds per update (mean over updates); bytes the coordinator received per update.", "",
                  markdown_table(times[cols]), ""]
    lines += ["## Figures", ""]
    lines += [f"![{f.stem}]({f.name})" for f in figs]
    if notes:
        lines += ["", "## Not drawn", "", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"
