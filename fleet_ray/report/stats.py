"""The numbers behind the paper's figures, as pure DataFrame -> DataFrame functions."""
from __future__ import annotations

import pandas as pd

from fleet_ray.config import SCHEMES

CURVE_METRICS = ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km")  # fig:scenario1results/3results
DISTRIBUTION_METRICS = ("mpg", "accel_rmse", "shifts_per_km")  # fig:scenario2performance
COMPONENTS = ("t_batch_sampling_s", "t_advantage_weights_s", "t_loss_s", "t_backward_s", "t_optimizer_step_s")
UPDATE_KINDS = ("group_update", "central_update")  # fig:scenario2computation


def scheme_order(schemes) -> list[str]:
    """Schemes in the paper's order (individual, shared, impala, modified_impala), unknown ones last."""
    present = list(dict.fromkeys(schemes))
    return [s for s in SCHEMES if s in present] + sorted(s for s in present if s not in SCHEMES)


def learning_curve(metrics: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per scheme and training route: the fleet mean and the min-max over vehicles (and runs)."""
    g = metrics.groupby(["scheme", "route_idx"])[metric]
    out = g.agg(mean="mean", min="min", max="max", n="count").reset_index()
    return out.sort_values(["scheme", "route_idx"], ignore_index=True)


def run_mean_reward(metrics: pd.DataFrame) -> pd.DataFrame:
    """One value per run: the fleet-mean reward per step of each evaluation, averaged over the routes
    (paper Scenario II: "mean rewards per step across the group ... then the average over 100 cycles")."""
    keys = ["run", "scenario", "scheme", "fleet_size", "seed"]
    per_route = metrics.groupby(keys + ["route_idx"])["reward_per_step"].mean().reset_index()
    return per_route.groupby(keys)["reward_per_step"].mean().reset_index()


def reward_vs_fleet_size(metrics: pd.DataFrame) -> pd.DataFrame:
    """Mean and std over runs (seeds) of run_mean_reward, per scenario, scheme and fleet size."""
    runs = run_mean_reward(metrics)
    g = runs.groupby(["scenario", "scheme", "fleet_size"])["reward_per_step"]
    out = g.agg(mean="mean", std="std", n_runs="count").reset_index()
    out["std"] = out["std"].fillna(0.0)  # a single run has no spread
    return out.sort_values(["scenario", "scheme", "fleet_size"], ignore_index=True)


def update_times(timings: pd.DataFrame) -> pd.DataFrame:
    """Group-policy (shared) and central-learner (IMPALA) update cost per scenario, scheme, fleet size:
    mean/std of the total, mean of each component and of the bytes received per update."""
    t = timings[timings["kind"].isin(UPDATE_KINDS)]
    cols = ["scenario", "scheme", "kind", "fleet_size"]
    if t.empty:
        return pd.DataFrame(columns=cols + ["t_total_mean", "t_total_std", "n", *COMPONENTS, "bytes_received"])
    g = t.groupby(cols)
    out = g["t_total_s"].agg(t_total_mean="mean", t_total_std="std", n="count")
    out = out.join(g[list(COMPONENTS) + ["bytes_received"]].mean()).reset_index()
    out["t_total_std"] = out["t_total_std"].fillna(0.0)
    return out.sort_values(cols, ignore_index=True)


def component_shares(times: pd.DataFrame) -> pd.DataFrame:
    """Each component's share (%) of the summed components, per row of update_times (NaN parts count 0)."""
    parts = times[list(COMPONENTS)].fillna(0.0)
    total = parts.sum(axis=1).where(lambda s: s > 0)
    return parts.div(total, axis=0).mul(100.0).fillna(0.0)


def final_evaluations(metrics: pd.DataFrame) -> pd.DataFrame:
    """The last evaluation of every vehicle of every run."""
    idx = metrics.groupby(["run", "vehicle"])["route_idx"].idxmax()
    return metrics.loc[idx].reset_index(drop=True)
