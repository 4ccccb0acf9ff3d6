"""Run outputs: Parquet tables (rewritten atomically) and TensorBoard scalars.

Schemas are documented in docs/outputs.md. Writers live in the driver process only.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import pyarrow as pa
import pyarrow.parquet as pq

from fleet_ray.atomic import write_atomic

METRIC_COLUMNS: dict[str, pa.DataType] = {
    "run_id": pa.string(), "scheme": pa.string(), "scenario": pa.string(), "fleet_size": pa.int64(),
    "seed": pa.int64(), "vehicle": pa.int64(), "route_idx": pa.int64(), "route_name": pa.string(),
    "sim_time_s": pa.float64(), "reward_per_step": pa.float64(), "mpg": pa.float64(),
    "accel_rmse": pa.float64(), "shifts_per_km": pa.float64(), "collisions": pa.int64(),
    "fuel_g": pa.float64(), "distance_km": pa.float64(), "group_version": pa.int64(),
    "policy_lag": pa.int64(), "wall_time_s": pa.float64(),
    # the same evaluation with the stochastic (acting) policy
    "stoch_reward_per_step": pa.float64(), "stoch_mpg": pa.float64(), "stoch_accel_rmse": pa.float64(),
    "stoch_shifts_per_km": pa.float64(),
    # the critic probe (NaN on routes without one; fleet.critic_probe_every)
    "probe_sign_agreement": pa.float64(), "probe_gap_mae": pa.float64(), "probe_critic_bias": pa.float64(),
    "probe_mc_self_agreement": pa.float64(),
    # the validated rollback (NaN / 0 on routes without a validation; fleet.validation_every)
    "validation_reward_per_step": pa.float64(), "rolled_back": pa.int64(),
    "variant": pa.string(),  # RunConfig.variant ("" = the plain scheme)
}
TIMING_COLUMNS: dict[str, pa.DataType] = {
    "run_id": pa.string(), "kind": pa.string(), "vehicle": pa.int64(), "index": pa.int64(),
    "n_agents": pa.int64(), "t_total_s": pa.float64(), "t_batch_sampling_s": pa.float64(),
    "t_advantage_weights_s": pa.float64(), "t_loss_s": pa.float64(), "t_backward_s": pa.float64(),
    "t_optimizer_step_s": pa.float64(), "bytes_received": pa.int64(), "bytes_sent": pa.int64(),
    # group updates: the pass over the agents' policies and critics that gives the regression its
    # targets (Q, V, the agents' action distributions) and the diagnostics after it; with the five
    # above they make up t_total_s. NaN for other kinds
    "t_agent_targets_s": pa.float64(), "t_diagnostics_s": pa.float64(),
    "wall_clock_s": pa.float64(),
    # learner updates: the MPO policy loss and the group term of Eq. (agent) (mean over the update's
    # batches; NaN for other kinds, and loss_group NaN without a group policy)
    "policy_loss": pa.float64(), "loss_group": pa.float64(), "kl_group_c": pa.float64(), "kl_group_d": pa.float64(),
    # ... the share of the update's policy steps where the group term was non-zero, and its pull: the norm
    # of its gradient at the policy's outputs over the M-step's (fleet_ray.agents.learner.group_pull)
    "group_active": pa.float64(), "group_pull": pa.float64(),
    # learner updates of a vehicle that sends values (sharing.contribution=values / both): the wall time of
    # its pass that computes them at its sampled states (docs/sharing.md); NaN otherwise
    "t_contribution_values_s": pa.float64(),
    # group updates: the advantage weights' effective sample size as a fraction of the pooled states
    # (docs/sharing.md, "Advantage weights: measured"); NaN for other kinds
    "zeta_ess_fraction": pa.float64(),
}
FLEET_METRICS = ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km")


class ParquetTable:
    """Rows kept in memory and rewritten to `path` atomically after each append."""

    def __init__(self, path: Path, columns: Mapping[str, pa.DataType], rows: Iterable[dict] = ()):
        self.path = Path(path)
        self.schema = pa.schema(list(columns.items()))
        self.rows: list[dict[str, Any]] = [self._coerce(r) for r in rows]

    def _coerce(self, row: Mapping[str, Any]) -> dict[str, Any]:
        missing = [c for c in self.schema.names if c not in row]
        if missing:
            raise KeyError(f"row for {self.path.name} lacks columns {missing}")
        out = {}
        for field in self.schema:
            v = row[field.name]
            if pa.types.is_floating(field.type):
                out[field.name] = float("nan") if v is None else float(v)
            elif pa.types.is_integer(field.type):
                out[field.name] = int(v)
            else:
                out[field.name] = str(v)
        return out

    def append(self, rows: Iterable[Mapping[str, Any]], flush: bool = True) -> None:
        self.rows.extend(self._coerce(r) for r in rows)
        if flush:
            self.flush()

    def flush(self) -> None:
        table = pa.Table.from_pylist(self.rows, schema=self.schema)
        write_atomic(self.path, lambda f: pq.write_table(table, f))

    @staticmethod
    def read_rows(path: Path, columns: Mapping[str, pa.DataType] | None = None) -> list[dict[str, Any]]:
        """The rows of `path` ([] when there is none). With `columns`, a float or string column the
        file predates (a run resumed by a newer fleet_ray) reads as NaN / "" in every row."""
        if not Path(path).exists():
            return []
        table = pq.read_table(path)
        for name, dtype in (columns or {}).items():
            if name not in table.column_names and (pa.types.is_floating(dtype) or pa.types.is_string(dtype)):
                fill = float("nan") if pa.types.is_floating(dtype) else ""
                table = table.append_column(name, pa.array([fill] * table.num_rows, type=dtype))
        return table.to_pylist()


class TensorBoardLogger:
    """Per-vehicle scalars and fleet mean/min/max once every vehicle has reported a route; with
    `reference` ({"shipped": metrics, "tuned": metrics}) those controllers' figures on the same
    evaluation route as `reference/<name>/<metric>` at every route the fleet's are written (a flat
    line beside them), and a Custom Scalars chart per metric with the fleet and the references."""

    def __init__(self, log_dir: Path, fleet_size: int, reference: Mapping[str, Mapping[str, float]] | None = None):
        from torch.utils.tensorboard import SummaryWriter  # heavy import, driver only

        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.fleet_size = fleet_size
        self.reference = {name: dict(figures) for name, figures in (reference or {}).items()}
        self._by_route: dict[int, dict[int, Mapping[str, float]]] = {}
        if self.reference:
            self.writer.add_custom_scalars({"fleet vs reference": {
                k: ["Multiline", [f"fleet/{k}_mean", f"fleet/{k}_min", f"fleet/{k}_max",
                                  *(f"reference/{name}/{k}" for name in self.reference)]]
                for k in FLEET_METRICS}})

    def vehicle_route(self, row: Mapping[str, Any]) -> None:
        v, r = int(row["vehicle"]), int(row["route_idx"])
        for k in FLEET_METRICS + ("collisions", "policy_lag", "group_version"):
            self.scalar(f"vehicle_{v}/{k}", row[k], r)
        for k in FLEET_METRICS:
            if f"stoch_{k}" in row:
                self.scalar(f"vehicle_{v}/stochastic/{k}", row[f"stoch_{k}"], r)
        for k in row:
            if k.startswith("probe_"):  # NaN (no probe this route) is skipped by scalar()
                self.scalar(f"vehicle_{v}/critic_probe/{k[6:]}", row[k], r)
        for k in ("validation_reward_per_step", "rolled_back"):  # fleet.validation_every (NaN: none this route)
            if k in row:
                self.scalar(f"vehicle_{v}/validation/{k}", row[k], r)
        done = self._by_route.setdefault(r, {})
        done[v] = row
        if len(done) == self.fleet_size:
            for k in FLEET_METRICS:
                vals = [float(x[k]) for x in done.values()]
                self.scalar(f"fleet/{k}_mean", sum(vals) / len(vals), r)
                self.scalar(f"fleet/{k}_min", min(vals), r)
                self.scalar(f"fleet/{k}_max", max(vals), r)
                for name, figures in self.reference.items():
                    self.scalar(f"reference/{name}/{k}", figures.get(k), r)
            del self._by_route[r]

    def scalars(self, prefix: str, values: Mapping[str, Any], step: int) -> None:
        for k, v in values.items():
            self.scalar(f"{prefix}/{k}", v, step)

    def scalar(self, tag: str, value: Any, step: int) -> None:
        try:
            x = float(value)
        except (TypeError, ValueError):
            return
        if math.isfinite(x):
            self.writer.add_scalar(tag, x, step)

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """The run as one session of TensorBoard's HParams plugin: its hyperparameters and final metrics,
        in the run's own log folder, so `tensorboard --logdir <multirun folder>` compares a sweep's jobs.
        Each metric is also a scalar under the same tag (the plugin reads its value from there)."""
        from torch.utils.tensorboard.summary import hparams as hparams_summaries

        finite = {k: float(v) for k, v in metrics.items() if math.isfinite(float(v))}
        for summary in hparams_summaries(dict(hparams), finite):
            self.writer.file_writer.add_summary(summary)
        for k, v in finite.items():
            self.scalar(k, v, 0)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


# The run's identity: always in HParams, whatever the command line set.
IDENTITY_HPARAMS = ("algo", "variant", "seed", "scenario.name", "fleet.size", "fleet.num_routes")
HPARAM_SKIP = ("ray", "resume", "bc_cache_dir")  # where the run ran, not what it learned with


def hydra_overrides(run_dir: Path) -> list[str]:
    """The run's command-line overrides as Hydra recorded them (.hydra/overrides.yaml; one job's own
    values under multirun); [] without one (a run started from Python)."""
    import yaml

    path = Path(run_dir) / ".hydra" / "overrides.yaml"
    try:
        lines = yaml.safe_load(path.read_text()) if path.is_file() else []
    except (OSError, yaml.YAMLError):
        return []
    return [str(x) for x in lines] if isinstance(lines, list) else []


def sweep_hparams(cfg: Any, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """The HParams a sweep compares: the run's identity (IDENTITY_HPARAMS) and every key its
    command line set (`overrides`, Hydra's syntax): a config key as its final value (a node given as
    a dict: the leaves below it), a config group choice (`preset=quick`, `fleet=default`) as the
    option's name; `hydra.*`, deletions and HPARAM_SKIP are left out. The other config leaves (the
    physics constants, ~100 keys no sweep varies) stay in .hydra/config.yaml."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    flat = flat_hparams(cfg)
    out = {k: flat[k] for k in IDENTITY_HPARAMS}
    try:
        parsed = OverridesParser.create().parse_overrides([str(o) for o in overrides])
    except Exception:  # not Hydra's syntax: the identity alone
        return out
    for o in parsed:
        key = o.key_or_group
        if o.is_delete() or key == "hydra" or key.startswith(("hydra.", "hydra/")) or o.package is not None:
            continue
        if key.split(".")[0].split("/")[0] in HPARAM_SKIP:
            continue
        below = [k for k in flat if k.startswith(key + ".")]
        if key in flat:
            out[key] = flat[key]
        elif below and isinstance(o.value(), dict):
            out.update({k: flat[k] for k in below})
        else:
            out[key] = str(o.get_value_element_as_str())
    return out


def flat_hparams(cfg: Any, skip: tuple[str, ...] = HPARAM_SKIP) -> dict[str, Any]:
    """The run config's leaves as HParams values: numbers, bools and strings as they are, lists as
    their text; `skip` drops where the run ran from what it learned with."""
    out: dict[str, Any] = {}

    def walk(prefix: str, node: Any) -> None:
        if dataclasses.is_dataclass(node):
            for f in dataclasses.fields(node):
                key = f"{prefix}{f.name}"
                if key not in skip:
                    walk(f"{key}.", getattr(node, f.name))
            return
        key = prefix[:-1]
        if isinstance(node, (bool, int, float, str)):
            out[key] = node
        elif node is None:
            out[key] = "null"
        else:
            out[key] = str(list(node) if isinstance(node, (list, tuple)) else node)

    walk("", cfg)
    return out
