"""Finding run folders and reading their Parquet tables (schema: docs/outputs.md)."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import pandas as pd

from fleet_ray.validation import ConfigError, require

METRICS_FILE = "metrics.parquet"
TIMINGS_FILE = "timings.parquet"
REQUIRED_METRIC_COLUMNS = ("scheme", "scenario", "fleet_size", "seed", "vehicle", "route_idx",
                           "reward_per_step", "mpg", "accel_rmse", "shifts_per_km")
REQUIRED_TIMING_COLUMNS = ("kind", "t_total_s", "t_batch_sampling_s", "t_advantage_weights_s", "t_loss_s",
                           "t_backward_s", "t_optimizer_step_s", "bytes_received", "bytes_sent")
# Group-update components timings.parquet gained later: NaN in runs that predate them.
LATER_TIMING_COLUMNS = ("t_agent_targets_s", "t_diagnostics_s")


@dataclass
class RunTables:
    """Every run found, concatenated; `run` names a run by its folder (run_ids may repeat across sweeps)."""

    metrics: pd.DataFrame
    timings: pd.DataFrame  # may be empty
    run_dirs: list[Path]
    # The shipped controller on each scenario's evaluation route (summary.json "shipped"; runs made
    # before it was recorded have none): one row per scenario, the metrics as columns. `tuned`: the
    # tuned table on the same route (summary.json "tuned"), alike.
    shipped: pd.DataFrame = field(default_factory=pd.DataFrame)
    tuned: pd.DataFrame = field(default_factory=pd.DataFrame)


def find_run_dirs(paths: Iterable[str | Path]) -> list[Path]:
    """Every folder holding a metrics.parquet at or below the given paths, sorted, without repeats."""
    paths = [Path(p) for p in paths]
    found: set[Path] = set()
    for p in paths:
        require(p.exists(), "RUN_DIR", str(p), "an existing run folder (or a folder containing run folders)")
        if p.is_file():
            require(p.name == METRICS_FILE, "RUN_DIR", str(p), f"a folder, or a {METRICS_FILE} file")
            found.add(p.resolve().parent)
            continue
        found.update(m.resolve().parent for m in p.rglob(METRICS_FILE))
    require(bool(found), "RUN_DIR", [str(p) for p in paths], f"folders with a {METRICS_FILE} at or below them")
    return sorted(found)


def _read(path: Path, required: tuple[str, ...]) -> pd.DataFrame:
    df = pd.read_parquet(path)
    missing = [c for c in required if c not in df.columns]
    require(not missing, str(path), f"columns {list(df.columns)}", f"the columns {list(required)} (missing {missing})")
    return df


def load_runs(paths: Iterable[str | Path]) -> RunTables:
    """Read metrics.parquet (and timings.parquet where present) of every run below `paths`."""
    run_dirs = find_run_dirs(paths)
    root = run_dirs[0].parent if len(run_dirs) == 1 else Path(os.path.commonpath(run_dirs))
    metrics, timings = [], []
    references: dict[str, dict[str, dict[str, float]]] = {"shipped": {}, "tuned": {}}
    for d in run_dirs:
        name = str(d.relative_to(root)) if d != root else d.name
        m = _read(d / METRICS_FILE, REQUIRED_METRIC_COLUMNS)
        if m.empty:
            continue
        if "variant" in m.columns:  # an ablation is its own scheme in every table and figure
            variant = m["variant"].fillna("").astype(str)
            m = m.assign(scheme=m["scheme"].where(variant == "", m["scheme"] + "/" + variant))
        metrics.append(m.assign(run=name))
        for name, found in references.items():
            ref = _reference(d / "summary.json", name)
            if ref:
                found.setdefault(str(m.iloc[0]["scenario"]), ref)
        if (d / TIMINGS_FILE).exists():
            t = _read(d / TIMINGS_FILE, REQUIRED_TIMING_COLUMNS)
            t = t.assign(**{c: float("nan") for c in LATER_TIMING_COLUMNS if c not in t.columns})
            first = m.iloc[0]
            timings.append(t.assign(run=name, scheme=first["scheme"], scenario=first["scenario"],
                                    fleet_size=int(first["fleet_size"]), seed=int(first["seed"])))
    if not metrics:
        raise ConfigError(f"RUN_DIR={[str(d) for d in run_dirs]!r}: expected at least one evaluation row; "
                          f"every {METRICS_FILE} found is empty")
    timing_df = pd.concat(timings, ignore_index=True) if timings else pd.DataFrame(
        columns=list(REQUIRED_TIMING_COLUMNS) + list(LATER_TIMING_COLUMNS) + ["run", "scheme", "scenario", "fleet_size",
                                                                               "seed"])
    shipped_df, tuned_df = (pd.DataFrame([{"scenario": k, **v} for k, v in sorted(references[name].items())])
                            for name in ("shipped", "tuned"))
    return RunTables(pd.concat(metrics, ignore_index=True), timing_df, run_dirs, shipped_df, tuned_df)


def _reference(summary: Path, name: str = "shipped") -> dict[str, float]:
    """summary.json's figures of reference controller `name` ("shipped" or "tuned"), or {} (no summary
    yet, or one from before they were recorded)."""
    try:
        ref = json.loads(summary.read_text()).get(name, {})
    except (OSError, ValueError, AttributeError):
        return {}
    return {k: float(v) for k, v in ref.items() if isinstance(v, (int, float))} if isinstance(ref, dict) else {}

