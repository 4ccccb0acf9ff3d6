"""`fleet-ray-eval RUN_DIR [--route NAME | --route-file PATH] [--policy all|vehicles|group] [--out DIR]`.

What a trained policy does on a route, against the OEM controller the fleet started from: each
vehicle's policy (and the group or central policy, where the scheme has one; with algo=peer each
vehicle's own group policy, `group_of_vehicle_<i>`) from its newest checkpoint, greedy, on a deterministic run of the route (the evaluation mass, no noise), next
to the shipped OEM controller on the same run. Writes to OUT (default RUN_DIR/eval/<route>):

- `summary.csv` and `summary.md`: reward/step, MPG, accel RMSE, shifts/km, fuel, distance per
  controller (the table is printed too);
- `traces.parquet`: one row per step per controller (lead and ego speed, acceleration and its
  demand, gear, wheel and engine torque, engine speed, fuel rate, gap, reward);
- `trace_<policy>.png`: lead and ego speed, gear, wheel torque and fuel rate over time, the policy
  and the OEM controller overlaid.

The route defaults to the run's evaluation route; `--route` names a shipped cycle
(fleet_ray.routes.list_cycles), `--route-file` reads a CSV / Parquet telematics file
(docs/routes.md; `--speed-unit` as scenario.speed_unit for scenario=files). The arguments follow
fleet-ray-report's conventions (argparse: the folder first, then --flags; docs/usage.md).
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from fleet_ray.report.markdown import markdown_table
from fleet_ray.validation import ConfigError

KEYS = ("route", "route_file", "policy", "out", "speed_unit")  # the options, as evaluate_run's opts keys
POLICIES = ("all", "vehicles", "group")
TABLE_COLUMNS = ("controller", "reward_per_step", "mpg", "accel_rmse", "shifts_per_km", "fuel_g", "distance_km",
                 "collisions", "checkpoint")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet-ray-eval", description=(
        "A trained run's policies (each vehicle's, and the group or central policy where the scheme has one; "
        "greedy, newest checkpoint) against the shipped OEM controller on one route: a table (printed, "
        "summary.csv / summary.md), per-step traces (traces.parquet) and trace figures."))
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a fleet_ray run folder (with .hydra/config.yaml)")
    route = p.add_mutually_exclusive_group()
    route.add_argument("--route", metavar="NAME", help="a shipped drive cycle (default: the run's evaluation route)")
    route.add_argument("--route-file", metavar="PATH", help="a CSV / Parquet telematics file (docs/routes.md)")
    p.add_argument("--speed-unit", metavar="UNIT", help="the speed unit of --route-file when its header has none "
                   "(as scenario.speed_unit)")
    p.add_argument("--policy", choices=POLICIES, help="which trained policies to evaluate (default: all)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: RUN_DIR/eval/<route>)")
    return p


# The key=value form of earlier versions (`route=NAME`): refused, naming the flag that replaced it.
_OLD_FORM = re.compile(r"^(%s)=(.*)$" % "|".join(k.replace("_", "[_-]") for k in KEYS))


def parse_args(argv: Sequence[str]) -> tuple[Path, dict[str, str]]:
    """RUN_DIR and the options given (keys from KEYS). A bad argument exits as argparse does (usage,
    one line, status 2); a folder that is not a run folder is a ConfigError."""
    p = parser()
    for tok in argv:
        old = _OLD_FORM.match(tok)
        if old:
            p.error(f"argument {tok!r}: expected --{old.group(1).replace('_', '-')} {old.group(2) or '...'} (options "
                    "are flags, as for fleet-ray-report)")
    args = p.parse_args(list(argv))
    opts = {k: str(getattr(args, k)) for k in KEYS if getattr(args, k) is not None}
    if not (args.run_dir / ".hydra" / "config.yaml").is_file():
        raise ConfigError(f"run_dir={str(args.run_dir)!r}: expected a fleet_ray run folder (with .hydra/config.yaml)")
    return args.run_dir, opts


def load_run_config(run_dir: Path, keep_scenario: bool = True):
    """The RunConfig the run was trained with, from Hydra's record of it (.hydra/config.yaml).

    keep_scenario=False replaces the scenario by the default one (its route files, if any, need not
    be reachable when another route is evaluated)."""
    from omegaconf import OmegaConf

    from fleet_ray.config import RunConfig

    raw = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    if not keep_scenario:
        raw.scenario = {}
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(RunConfig), raw))
    except ConfigError:
        raise
    except Exception as exc:  # a config the schema no longer accepts (older fleet_ray)
        raise ConfigError(f"{run_dir / '.hydra' / 'config.yaml'}: not a config this fleet_ray reads ({exc})") from None


def trained_policies(run_dir: Path, cfg, which: str = "all") -> dict[str, tuple[dict, str]]:
    """name -> (policy weights, checkpoint path) from each owner's newest readable checkpoint."""
    from fleet_ray.fleet.checkpoint import CheckpointDir
    from fleet_ray.schemes import scheme

    out: dict[str, tuple[dict, str]] = {}
    root = run_dir / "checkpoints"
    published = scheme(cfg.algo)  # the run's scheme says where its checkpoints keep the group policies
    own_groups = which in ("all", "group") and published.own_group_policy is not None
    for i in range(cfg.fleet.size):
        ckpt = CheckpointDir(root / f"vehicle_{i}")
        found = ckpt.load_latest(buffer=False) if which in ("all", "vehicles") or own_groups else None
        if found is None:
            continue
        if which in ("all", "vehicles"):
            out[f"vehicle_{i}"] = (found[1]["learner"]["policy"], str(ckpt.paths()[-1]))
        own = published.own_group_policy(found[1]) if own_groups else None  # algo=peer: its own group policy
        if own is not None:
            out[f"group_of_vehicle_{i}"] = (own, str(ckpt.paths()[-1]))
    if which in ("all", "group") and published.has_coordinator:
        ckpt = CheckpointDir(root / "coordinator")
        found = ckpt.load_latest()
        if found is not None:
            weights, path = published.published_policies(found[1]["learner"]), str(ckpt.paths()[-1])
            out.update({name: (w, path) for name, w in zip(published.published_names(len(weights)), weights)})
    if not out:
        raise ConfigError(f"run_dir={str(run_dir)!r}: no readable checkpoint (--policy {which}) under {root} (has a "
                          "route finished?)")
    return out


def resolve_route(cfg, opts: dict[str, str]):
    from fleet_ray.routes import build_scenario, list_cycles, load_cycle, read_route_file

    if "route_file" in opts:
        return read_route_file(opts["route_file"], opts.get("speed_unit", ""), cfg.scenario.max_gap_s)
    if "route" in opts:
        names = list_cycles()
        if opts["route"] not in names:
            raise ConfigError(f"--route {opts['route']!r}: expected a shipped cycle, one of {names} (or --route-file)")
        return load_cycle(opts["route"])
    return build_scenario(cfg.scenario, cfg.fleet.size).eval_route


def describe_route(route, dt: float) -> str:
    """`route <name>: <seconds> s, <steps> steps of <dt> s`: the route's duration (its 1 Hz profile)
    and the simulator steps that cover it (Δt = env.dt), which are not the same number."""
    return f"route {route.name}: {route.duration_s:,.0f} s, {int(round(route.duration_s / dt)):,} steps of {dt:g} s"


def evaluate_run(run_dir: Path, opts: dict[str, str]) -> tuple[pd.DataFrame, pd.DataFrame, Path, str]:
    """(summary table, per-step traces, output folder, describe_route's line) for the run's trained
    policies and the OEM."""
    import torch

    from fleet_ray.agents.learner import MPOLearner
    from fleet_ray.env import OEMController, PowertrainEnv, evaluate

    cfg = load_run_config(run_dir, keep_scenario=not ({"route", "route_file"} & set(opts)))
    torch.set_num_threads(max(1, cfg.agent.torch_threads))
    route = resolve_route(cfg, opts)
    policies = trained_policies(run_dir, cfg, opts.get("policy", "all"))
    # One learner acts for every trained controller in turn (each one's weights loaded before its run).
    probe = PowertrainEnv(route, cfg.env, randomize=False)
    learner = MPOLearner(probe.observation_space, probe.action_space, cfg.agent)

    def greedy(obs: np.ndarray) -> Any:
        return learner.act(obs, greedy=True)[0]

    controllers: dict[str, tuple[Callable, dict | None, str]] = {"oem": (OEMController(cfg.env).act, None, "")}
    controllers.update({name: (greedy, w, path) for name, (w, path) in policies.items()})
    rows, traces = [], []
    for name, (act, weights, path) in controllers.items():
        if weights is not None:
            learner.load_policy_weights(weights)
        trace: dict[str, list] = {}
        metrics = evaluate(act, route, cfg.env, trace=trace)
        rows.append({"controller": name, **{k: metrics[k] for k in TABLE_COLUMNS[1:-1]}, "checkpoint": path})
        traces.append(pd.DataFrame(trace).assign(controller=name, step=lambda d: np.arange(len(d))))
    table = pd.DataFrame(rows, columns=list(TABLE_COLUMNS))
    out = Path(opts["out"]) if "out" in opts else run_dir / "eval" / route.name
    return table, pd.concat(traces, ignore_index=True).assign(route=route.name), out, describe_route(route, cfg.env.dt)


def trace_figure(traces: pd.DataFrame, policy: str, path: Path) -> None:
    """Lead and ego speed, gear, wheel torque and fuel rate over time: `policy` and the OEM overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    oem, pol = (traces[traces.controller == c] for c in ("oem", policy))
    fig, ax = plt.subplots(4, 1, figsize=(12, 9), sharex=True)
    ax[0].plot(oem.time_s, oem.lead_speed_mps * 3.6, color="0.6", lw=1.0, label="lead vehicle")
    for d, label, style in ((oem, "OEM controller", dict(color="tab:orange", lw=1.0)),
                            (pol, policy, dict(color="tab:blue", lw=1.0))):
        ax[0].plot(d.time_s, d.speed_mps * 3.6, label=label, **style)
        ax[1].step(d.time_s, d.gear, where="post", label=label, **style)
        ax[2].plot(d.time_s, d.wheel_torque_nm / 1000.0, label=label, **style)
        ax[3].plot(d.time_s, d.fuel_rate_gps, label=label, **style)
    for a, ylabel in zip(ax, ("speed [km/h]", "gear", "wheel torque [kNm]", "fuel rate [g/s]")):
        a.set_ylabel(ylabel)
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper right", ncol=3, fontsize=8)
    ax[-1].set_xlabel("time [s]")
    route = traces.route.iloc[0]
    ax[0].set_title(f"{policy} vs OEM controller on {route}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_outputs(table: pd.DataFrame, traces: pd.DataFrame, out: Path) -> list[Path]:
    """summary.csv / summary.md, traces.parquet and one trace figure per learned controller, in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "summary.csv", out / "summary.md", out / "traces.parquet"]
    table.to_csv(files[0], index=False)
    files[1].write_text(table_markdown(table) + "\n")
    traces.to_parquet(files[2], index=False)
    for name in table.controller:
        if name != "oem":
            path = out / f"trace_{name}.png"
            trace_figure(traces, name, path)
            files.append(path)
    return files


# The printed and summary.md table: columns, their headers and formats (fleet_ray.report.markdown).
TABLE_HEADERS = {"controller": "controller", "reward_per_step": "reward/step", "mpg": "MPG",
                 "accel_rmse": "accel RMSE [m/s²]", "shifts_per_km": "shifts/km", "fuel_g": "fuel [g]",
                 "distance_km": "distance [km]", "collisions": "collision"}
TABLE_FORMATS = {"reward_per_step": ".4f", "mpg": ".2f", "accel_rmse": ".3f", "shifts_per_km": ".2f", "fuel_g": ".0f",
                 "distance_km": ".2f", "collisions": lambda c: "yes (run ended)" if c else "no"}


def table_markdown(table: pd.DataFrame) -> str:
    """The evaluation table (one row per controller) in Markdown, as printed and in summary.md."""
    return markdown_table(table[list(TABLE_HEADERS)], formats=TABLE_FORMATS, headers=TABLE_HEADERS)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        run_dir, opts = parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad argument (2, argparse's message printed)
        return int(exc.code or 0)
    except ConfigError as exc:
        print(f"fleet-ray-eval: {exc}", file=sys.stderr)
        return 2
    try:
        table, traces, out, route_line = evaluate_run(run_dir, opts)
        files = write_outputs(table, traces, out)
    except ConfigError as exc:
        print(f"fleet-ray-eval: {exc}", file=sys.stderr)
        return 2
    print(route_line)
    print(table_markdown(table))
    print(f"fleet-ray-eval: wrote {len(files)} files to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
