"""The paper's figures as PNG files (matplotlib, Agg backend): one function per figure."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from fleet_ray.report.stats import (COMPONENTS, CURVE_METRICS, DISTRIBUTION_METRICS, component_shares,  # noqa: E402
                                    learning_curve, scheme_order)

LABELS = {"reward_per_step": "reward per step", "mpg": "MPG", "accel_rmse": "accel. RMSE [m/s²]",
          "shifts_per_km": "shifts per km", "individual": "individual (baseline)", "shared": "shared learning",
          "impala": "IMPALA", "modified_impala": "modified IMPALA", "t_batch_sampling_s": "batch sampling",
          "t_advantage_weights_s": "advantage weights", "t_loss_s": "loss", "t_backward_s": "backpropagation",
          "t_optimizer_step_s": "optimizer step", "t_agent_targets_s": "agents' targets (Q, V)",
          "t_diagnostics_s": "diagnostics", "other": "other (not timed apart)"}


def _label(key: str) -> str:
    return LABELS.get(key, key)


def _size_ticks(ax, sizes) -> None:
    ax.set_xticks(sorted({int(n) for n in sizes}))


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_learning_curves(metrics: pd.DataFrame, title: str, path: Path,
                         reference: dict[str, float] | None = None, tuned: dict[str, float] | None = None) -> Path:
    """fig:scenario1results / scenario3results: per scheme (column) and metric (row), the fleet mean
    after each training route with the min-max band of the vehicles; `reference` (the shipped
    controller's figures on the same evaluation route) as a dashed line on every panel, `tuned`
    (the tuned table's) as a dotted one."""
    schemes = scheme_order(metrics["scheme"])
    fig, axes = plt.subplots(len(CURVE_METRICS), len(schemes), figsize=(max(6.0, 3.6 * len(schemes)), 9),
                             squeeze=False, sharex=True, sharey="row")
    for row, metric in enumerate(CURVE_METRICS):
        curve = learning_curve(metrics, metric)
        for col, scheme in enumerate(schemes):
            c = curve[curve["scheme"] == scheme]
            ax = axes[row][col]
            x = c["route_idx"] + 1
            ax.plot(x, c["mean"], marker="o", ms=3, label="fleet mean")
            ax.fill_between(x, c["min"], c["max"], alpha=0.3, label="vehicle min-max")
            if reference and metric in reference:
                ax.axhline(reference[metric], color="k", ls="--", lw=1, label="shipped controller")
            if tuned and metric in tuned:
                ax.axhline(tuned[metric], color="k", ls=":", lw=1, label="tuned table")
            ax.grid(alpha=0.3)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            if row == 0:
                ax.set_title(_label(scheme))
            if col == 0:
                ax.set_ylabel(_label(metric))
            if row == len(CURVE_METRICS) - 1:
                ax.set_xlabel("training route")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def plot_reward_vs_fleet_size(summary: pd.DataFrame, title: str, path: Path,
                              spread: pd.DataFrame | None = None) -> Path:
    """fig:scenario2results: the fleet's mean reward per step against fleet size, mean over seeds
    with the 95 % bootstrap interval; with `spread` (same columns) a second panel, the spread
    across vehicles against fleet size."""
    panels = [(summary, "mean reward per step")] + ([(spread, "spread across vehicles (max - min)")]
                                                    if spread is not None and not spread.empty else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), squeeze=False)
    for ax, (df, ylabel) in zip(axes[0], panels):
        for scheme in scheme_order(df["scheme"]):
            s = df[df["scheme"] == scheme].sort_values("fleet_size")
            yerr = [(s["mean"] - s["ci_lo"]).clip(lower=0), (s["ci_hi"] - s["mean"]).clip(lower=0)]
            ax.errorbar(s["fleet_size"], s["mean"], yerr=yerr, marker="o", capsize=3, label=_label(scheme))
        _size_ticks(ax, df["fleet_size"])
        ax.set_xlabel("fleet size (vehicles)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{title} (mean over seeds, 95 % bootstrap interval)")
    return _save(fig, path)


def plot_update_cost(times: pd.DataFrame, title: str, path: Path) -> Path:
    """fig:scenario2computation: (a) group/central update time vs fleet size, (b) each timed part's
    share of the group update's whole time (the agents' targets pass included; `other` is what no
    part timed), (c) bytes the coordinator receives per update."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for (scheme, kind), s in times.groupby(["scheme", "kind"]):
        s = s.sort_values("fleet_size")
        lab = f"{_label(scheme)} ({kind.replace('_', ' ')})"
        axes[0].errorbar(s["fleet_size"], s["t_total_mean"], yerr=s["t_total_std"], marker="o", capsize=3, label=lab)
        axes[2].plot(s["fleet_size"], s["bytes_received"] / 1e6, marker="o", label=lab)
    for ax in (axes[0], axes[2]):
        _size_ticks(ax, times["fleet_size"])
    axes[0].set(xlabel="fleet size (vehicles)", ylabel="update time [s]", title="(a) update time")
    axes[2].set(xlabel="fleet size (vehicles)", ylabel="MB received per update", title="(c) data to coordinator")
    group = times[times["kind"] == "group_update"]
    if group.empty:
        group = times
    group = group.groupby("fleet_size")[["t_total_mean", *COMPONENTS]].mean().reset_index()
    shares = component_shares(group)
    bottom = pd.Series(0.0, index=shares.index)
    x = group["fleet_size"].astype(str)
    for comp in (*COMPONENTS, "other"):
        axes[1].bar(x, shares[comp], bottom=bottom, label=_label(comp))
        bottom = bottom + shares[comp]
    axes[1].set(xlabel="fleet size (vehicles)", ylabel="share of update time [%]",
                title="(b) group-update components", ylim=(0, 100))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def plot_distributions(metrics: pd.DataFrame, title: str, path: Path) -> Path:
    """fig:scenario2performance: box plots per scheme of MPG, acceleration RMSE and shifts per km over
    every evaluation of every vehicle."""
    schemes = scheme_order(metrics["scheme"])
    fig, axes = plt.subplots(1, len(DISTRIBUTION_METRICS), figsize=(4.5 * len(DISTRIBUTION_METRICS), 4))
    for ax, metric in zip(axes, DISTRIBUTION_METRICS):
        data = [metrics.loc[metrics["scheme"] == s, metric].dropna().to_numpy() for s in schemes]
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(range(1, len(schemes) + 1), [_label(s) for s in schemes], rotation=20, fontsize=8)
        ax.set_ylabel(_label(metric))
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)
