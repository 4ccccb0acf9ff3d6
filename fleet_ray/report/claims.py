"""The claims of paper Section 5 as tests over seeds: claim | paper | ours (with interval) | test | p | verdict.

Every claim is judged on per-run figures, one sample per seed (`stats.one_run_per_seed`):
- `last_<metric>`: the fleet mean of the metric over the run's last `LAST` evaluations;
- `spread`: the spread across vehicles (max - min reward/step), averaged over the last `LAST` evaluations;
- `first_reward`: the fleet mean reward/step of the first evaluation (after one training route);
- `mean_reward`: the fleet mean reward/step averaged over every evaluation (the paper's Scenario II figure);
- `stable_route`: the first training route from which the fleet mean stays within `STABLE_TOL` of its
  last-`LAST` mean (1-based; the paper's "stabilises in fewer routes").
A claim "a > b" is tested with the one-sided permutation test of `stats.claim_verdict` over the seeds
(holds: p <= 0.05 in the claimed direction; does not hold: p <= 0.05 in the other; else
inconclusive). With 3 seeds against 3 the smallest one-sided p is 1/20 = 0.05, so a claim can only
hold when every split but the observed one is less extreme: 3 seeds decide only clear differences.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from fleet_ray.report.stats import bootstrap_ci, claim_verdict, one_run_per_seed

LAST = 5
STABLE_TOL = 0.002  # reward/step
RUN_KEYS = ["run", "scenario", "scheme", "fleet_size", "seed"]


def run_figures(metrics: pd.DataFrame, last: int = LAST, stable_tol: float = STABLE_TOL) -> pd.DataFrame:
    """One row per run (one run per seed) with the figures the claims are judged on (module doc)."""
    m = one_run_per_seed(metrics)
    fleet = m.groupby(RUN_KEYS + ["route_idx"]).agg(
        reward=("reward_per_step", "mean"), rmin=("reward_per_step", "min"), rmax=("reward_per_step", "max"),
        mpg=("mpg", "mean"), accel_rmse=("accel_rmse", "mean"), shifts_per_km=("shifts_per_km", "mean"),
        rmse_spread=("accel_rmse", lambda s: float(s.max() - s.min()))).reset_index()
    rows = []
    for key, g in fleet.groupby(RUN_KEYS):
        g = g.sort_values("route_idx")
        tail = g.tail(last)
        final = float(tail["reward"].mean())
        inside = (g["reward"] - final).abs().to_numpy() <= stable_tol
        # first index from which every later evaluation is inside the band
        outside = np.flatnonzero(~inside)
        first_stable = int(outside[-1] + 1) if outside.size else 0
        rows.append(dict(zip(RUN_KEYS, key)) | dict(
            routes=len(g), first_reward=float(g["reward"].iloc[0]), mean_reward=float(g["reward"].mean()),
            last_reward=final, last_mpg=float(tail["mpg"].mean()), last_accel_rmse=float(tail["accel_rmse"].mean()),
            last_shifts_per_km=float(tail["shifts_per_km"].mean()),
            spread=float((tail["rmax"] - tail["rmin"]).mean()), rmse_spread=float(tail["rmse_spread"].mean()),
            stable_route=int(g["route_idx"].iloc[min(first_stable, len(g) - 1)]) + 1))
    cols = RUN_KEYS + ["routes", "first_reward", "mean_reward", "last_reward", "last_mpg", "last_accel_rmse",
                       "last_shifts_per_km", "spread", "rmse_spread", "stable_route"]
    return pd.DataFrame(rows, columns=cols)


def fmt_interval(x, digits: int = 4) -> str:
    """'mean [lo, hi] (n)' with the 95 % bootstrap interval of the mean over seeds."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return "—"
    mean, lo, hi = bootstrap_ci(x)
    return f"{mean:.{digits}g} [{lo:.{digits}g}, {hi:.{digits}g}] (n={x.size})"


@dataclass(frozen=True)
class Claim:
    scenario: str  # "I", "II", "III"
    text: str
    paper: str
    judge: Callable[[pd.DataFrame], tuple[str, str, float, str]]  # runs -> (ours, test, p, verdict)


def _values(runs: pd.DataFrame, scenario: str, scheme: str, col: str, fleet_size: int | None = None) -> pd.DataFrame:
    r = runs[(runs["scenario"] == scenario) & (runs["scheme"] == scheme)]
    if fleet_size is None and not r.empty:
        fleet_size = int(r["fleet_size"].max())
    r = r[r["fleet_size"] == fleet_size]
    return r.set_index("seed")[col].sort_index()


NOT_RUN = ("—", "—", float("nan"), "not run")


def _compare(scenario: str, col: str, a: str, b: str, expect: str, label: str, size: int | None = None,
             digits: int = 4):
    """A claim 'col of scheme a is `expect` than of scheme b' on `scenario` (largest fleet size present)."""
    def judge(runs: pd.DataFrame):
        x, y = _values(runs, scenario, a, col, size), _values(runs, scenario, b, col, size)
        if len(x) < 2 or len(y) < 2:
            return NOT_RUN
        verdict, p = claim_verdict(x.to_numpy(), y.to_numpy(), expect)
        ours = f"{a} {fmt_interval(x, digits)} vs {b} {fmt_interval(y, digits)}"
        return ours, f"permutation test over seeds, one-sided ({label}: {a} {'>' if expect == 'greater' else '<'} {b})", p, verdict
    return judge


def _improves(scenario: str, scheme: str):
    """'scheme improves over time': its last-LAST fleet mean against its first evaluation, over seeds."""
    def judge(runs: pd.DataFrame):
        last, first = _values(runs, scenario, scheme, "last_reward"), _values(runs, scenario, scheme, "first_reward")
        if len(last) < 2:
            return NOT_RUN
        verdict, p = claim_verdict(last.to_numpy(), first.to_numpy(), "greater")
        return (f"last {LAST}: {fmt_interval(last)} vs first evaluation {fmt_interval(first)}",
                "permutation test over seeds, one-sided (last > first)", p, verdict)
    return judge


def _gap_grows(scenario: str):
    """'the gap shared - individual in mean reward/step grows with N': gap at the largest N against the smallest."""
    def judge(runs: pd.DataFrame):
        r = runs[runs["scenario"] == scenario]
        sizes = sorted(set(r.loc[r["scheme"] == "shared", "fleet_size"]) & set(r.loc[r["scheme"] == "individual",
                                                                                     "fleet_size"]))
        if len(sizes) < 2:
            return NOT_RUN
        gaps = {n: (_values(runs, scenario, "shared", "mean_reward", n)
                    - _values(runs, scenario, "individual", "mean_reward", n)).dropna() for n in sizes}
        lo, hi = gaps[sizes[0]], gaps[sizes[-1]]
        if len(lo) < 2 or len(hi) < 2:
            return NOT_RUN
        verdict, p = claim_verdict(hi.to_numpy(), lo.to_numpy(), "greater")
        ours = "; ".join(f"N={n}: {fmt_interval(gaps[n], 3)}" for n in sizes)
        return ours, f"permutation test over seeds, one-sided (gap at N={sizes[-1]} > gap at N={sizes[0]})", p, verdict
    return judge


def _between(scenario: str, col: str, low: str, mid: str, high: str):
    """'mid sits between low and high on col': both one-sided tests must hold."""
    def judge(runs: pd.DataFrame):
        a, b, c = (_values(runs, scenario, s, col) for s in (low, mid, high))
        if min(len(a), len(b), len(c)) < 2:
            return NOT_RUN
        v1, p1 = claim_verdict(b.to_numpy(), a.to_numpy(), "greater")
        v2, p2 = claim_verdict(b.to_numpy(), c.to_numpy(), "less")
        verdict = ("holds" if v1 == v2 == "holds" else "does not hold" if "does not hold" in (v1, v2)
                   else "inconclusive")
        ours = f"{low} {fmt_interval(a)}, {mid} {fmt_interval(b)}, {high} {fmt_interval(c)}"
        return ours, f"two one-sided permutation tests ({mid} > {low}: p={p1:.2f}; {mid} < {high}: p={p2:.2f})", max(p1, p2), verdict
    return judge


def _spread_levels_off(scenario: str):
    def judge(runs: pd.DataFrame):
        sizes = sorted(set(runs.loc[(runs["scenario"] == scenario) & (runs["scheme"] == "shared"), "fleet_size"]))
        if not {5, 7, 10} <= set(sizes):
            return "—", f"needs fleet sizes 5, 7 and 10 (these runs: {sizes})", float("nan"), "not tested"
        a = _values(runs, scenario, "shared", "spread", 7) - _values(runs, scenario, "shared", "spread", 10)
        b = _values(runs, scenario, "shared", "spread", 5) - _values(runs, scenario, "shared", "spread", 7)
        a, b = a.dropna(), b.dropna()
        if len(a) < 2 or len(b) < 2:
            return NOT_RUN
        verdict, p = claim_verdict(a.abs().to_numpy(), b.abs().to_numpy(), "less")
        return (f"|spread(7) - spread(10)| {fmt_interval(a.abs(), 3)} vs |spread(5) - spread(7)| {fmt_interval(b.abs(), 3)}",
                "permutation test over seeds, one-sided (change 7->10 < change 5->7)", p, verdict)
    return judge


S1, S1D, S2, S3 = "single_route", "s1_diverse", "s2_suburban", "s3_adaptation"


def _cross_scenario_spread(runs: pd.DataFrame):
    """Individual learning's spread across vehicles on the single route against the diverse routes."""
    x, y = _values(runs, S1, "individual", "spread"), _values(runs, S1D, "individual", "spread")
    if len(x) < 2 or len(y) < 2:
        return NOT_RUN
    verdict, p = claim_verdict(x.to_numpy(), y.to_numpy(), "less")
    return (f"{S1} {fmt_interval(x)} vs {S1D} {fmt_interval(y)}",
            "permutation test over seeds, one-sided (spread across vehicles, last 5: single < diverse)", p, verdict)


def _with_gain(runs: pd.DataFrame) -> pd.DataFrame:
    return runs.assign(gain=runs["last_reward"] - runs["first_reward"])


CLAIMS: tuple[Claim, ...] = (
    Claim("I", "single route: individual learning varies less across vehicles than on diverse routes",
          "all schemes converge with little spread (Fig. 4a)", _cross_scenario_spread),
    Claim("I", "diverse routes: shared learning cuts the spread across vehicles of individual learning",
          "individual varies widely, shared cuts it (Fig. 4b)", _compare(S1D, "spread", "shared", "individual", "less",
                                                                         "spread across vehicles, last 5")),
    Claim("I", "diverse routes: IMPALA improves less than shared learning",
          "IMPALA improves little, with no spread (Fig. 4b)",
          lambda runs: _compare(S1D, "gain", "impala", "shared", "less", "last 5 - first evaluation")(_with_gain(runs))),
    Claim("I", "diverse routes: modified IMPALA improves over time", "modified IMPALA improves over time (Fig. 4b)",
          _improves(S1D, "modified_impala")),
    Claim("I", "diverse routes: shared learning stabilises in fewer routes than individual learning",
          "shared stabilises sooner (Fig. 4b)",
          _compare(S1D, "stable_route", "shared", "individual", "less", f"first route within {STABLE_TOL} of the last-5 mean",
                   digits=3)),
    Claim("II", "the gap in mean reward/step between shared and individual learning grows with N",
          "gap grows with N (Fig. 5)", _gap_grows(S2)),
    Claim("II", "the spread of shared learning levels off around N = 7", "levels off around N = 7 (Fig. 5)",
          _spread_levels_off(S2)),
    Claim("II", "largest N: shared learning gives more MPG than individual learning", "+8.5 % MPG at N = 10 (Fig. 7)",
          _compare(S2, "last_mpg", "shared", "individual", "greater", "MPG, last 5", digits=3)),
    Claim("II", "largest N: shared learning has a lower accel RMSE (mean)", "lower RMSE mean (Fig. 7)",
          _compare(S2, "last_accel_rmse", "shared", "individual", "less", "accel RMSE, last 5", digits=3)),
    Claim("II", "largest N: shared learning has a lower accel RMSE spread across vehicles", "lower RMSE spread (Fig. 7)",
          _compare(S2, "rmse_spread", "shared", "individual", "less", "RMSE max - min, last 5", digits=3)),
    Claim("II", "largest N: shared learning shifts less than individual learning", "fewer shifts/km (Fig. 7)",
          _compare(S2, "last_shifts_per_km", "shared", "individual", "less", "shifts/km, last 5", digits=3)),
    Claim("II", "largest N: modified IMPALA sits between individual and shared learning on MPG",
          "between on MPG and RMSE (Fig. 7)", _between(S2, "last_mpg", "individual", "modified_impala", "shared")),
    Claim("II", "largest N: modified IMPALA shifts more than shared learning", "modified IMPALA shifts more (Fig. 7)",
          _compare(S2, "last_shifts_per_km", "modified_impala", "shared", "greater", "shifts/km, last 5", digits=3)),
    Claim("III", "individual learning is less consistent across vehicles than shared learning",
          "individual inconsistent on unseen route types (Fig. 8)",
          _compare(S3, "spread", "individual", "shared", "greater", "spread across vehicles, last 5")),
    Claim("III", "shared learning has less spread across vehicles than modified IMPALA",
          "shared the least spread (Fig. 8)", _compare(S3, "spread", "shared", "modified_impala", "less",
                                                      "spread across vehicles, last 5")),
    # Ours, not the paper's: the ablations of the sharing mechanism (fleet_ray.study.ABLATIONS, N = 5).
    Claim("II (ablation)", "N = 5: the group KL without a free band (ε_g = 0) cuts the spread across vehicles",
          "— (the paper has no ablation)", _compare(S2, "spread", "shared/eps_g0", "shared", "less",
                                                    "spread across vehicles, last 5", size=5)),
    Claim("II (ablation)", "N = 5: advantage-weighted distillation beats ζ ≡ 1 on reward/step",
          "— (the paper has no ablation)", _compare(S2, "last_reward", "shared", "shared/zeta1", "greater",
                                                    "reward/step, last 5", size=5)),
    # The paper-faithful learner (no anchor trust region, which is ours): does the group term alone keep
    # individual learners from degrading, as the paper gives it to do?
    Claim("II (ablation)", "N = 5, anchor off: shared learning cuts the spread across vehicles of individual learning",
          "individual varies widely, shared cuts it (the paper's learner has no anchor)",
          _compare(S2, "spread", "shared/anchor0", "individual/anchor0", "less", "spread across vehicles, last 5",
                   size=5)),
    Claim("II (ablation)", "N = 5, anchor off: shared learning ends above individual learning on reward/step",
          "shared learning improves the mean (the paper's learner has no anchor)",
          _compare(S2, "last_reward", "shared/anchor0", "individual/anchor0", "greater", "reward/step, last 5",
                   size=5)),
)


def claims_table(metrics: pd.DataFrame, claims: tuple[Claim, ...] = CLAIMS) -> pd.DataFrame:
    """claim | paper | ours (mean [95 % bootstrap interval] over seeds) | test | p | verdict, per claim.
    Claims whose runs are missing say "not run"; those the runs' scale cannot test say "not tested"."""
    runs = run_figures(metrics)
    rows = []
    for c in claims:
        ours, test, p, verdict = c.judge(runs)
        rows.append(dict(scenario=c.scenario, claim=c.text, paper=c.paper, ours=ours, test=test, p=p, verdict=verdict))
    return pd.DataFrame(rows, columns=["scenario", "claim", "paper", "ours", "test", "p", "verdict"])
