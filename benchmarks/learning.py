"""Does the fleet learn? The quick preset on s2_suburban, schemes x seeds, per-route fleet figures (JSON).

Runs every (scheme, seed) fleet serially (the same Vehicle / Coordinator code as on Ray, in
lockstep: deterministic in the seed) and records after every training route the fleet mean / min
/ max of reward/step, MPG, accel RMSE and shifts/km on the evaluation route, beside the shipped
controller's (the one every vehicle's clone starts from) and the tuned-table anchor's figures on
the same route. `--eval holdout` evaluates on a synthesised *training-distribution* route instead
(a chain that no vehicle trains on): use it to tune anything; the scenario's evaluation route is
for the final, once-only measurement (docs/learner.md, "Learning benchmark").

    python benchmarks/learning.py --out benchmarks/results/learning_s2.json            # the issue's run
    python benchmarks/learning.py --schemes shared --seeds 0 --routes 60 --out ...      # the long run
    python benchmarks/learning.py --eval holdout --vehicles 1 --routes 10 --seeds 0     # a quick check
    python benchmarks/learning.py --schemes shared peer --out benchmarks/results/peer/compare.json  # peer vs shared

Each finished (scheme, seed) is written to --out at once, and a re-run skips those already there.
A (scheme, seed) that is running keeps its fleet's state (every vehicle's learner, replay buffer and
generators, the coordinator, the rows so far) in `<out>.<scheme>_s<seed>.state.pt` after every route:
the same command, re-run after the process was stopped, goes on from the last finished route with the
rows an uninterrupted run writes. A state saved with another config (any key that changes results, or
another evaluation route) is refused, naming the keys. The file is removed once the run is in --out,
unless --keep-state: then a later run with more --routes goes on from it.
Every route row also holds the bytes the fleet moved on it (`bytes`: contributions, experience and
published policies sent, and what algo=peer's vehicles fetched from each other; the accounting of
RunOutputs.bytes_moved) and its wall time; the printed JSON ends with `schemes`: per scheme over
its seeds, the final fleet mean, its spread over seeds and over vehicles, bytes per route and wall time.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from fleet_ray.atomic import write_text_atomic
from fleet_ray.env import OEMController, evaluate
from fleet_ray.env.oem import SHIPPED, tuned_calibration
from fleet_ray.fleet.checkpoint import CheckpointError, load, save_atomic
from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.fleet.peer import LocalPeers
from fleet_ray.fleet.run import initial_policy
from fleet_ray.fleet.run_folder import config_changes, config_tree, flat_config
from fleet_ray.fleet.vehicle import PROBE_METRICS, VALIDATION_METRICS, Vehicle
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.routes.scenarios import SUBURBAN
from fleet_ray.routes.cycles import load_cycle
from fleet_ray.schemes import scheme as scheme_of
from fleet_ray.train import CONF_DIR, to_run_config

METRICS = ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km")
# Learner diagnostics averaged per route (the anchor's KLs and multipliers show whether it binds).
LEARNER_DIAG = ("loss_group", "group_active", "group_pull", "kl_group_d", "kl_group_c", "temperature_d", "kl_estep_d", "q_mean",
                "kl_anchor_c", "kl_anchor_d", "alpha_anchor_c", "alpha_anchor_d", "kl_discrete", "policy_std",
                "kl_mean", "kl_std", "temperature_c", "critic_loss")
# Group-update diagnostics averaged per route (how much of the pool the advantage weights keep; the fit).
GROUP_DIAG = ("zeta_ess_fraction", "kl_group_agent_mean", "advantage_std")
# algo=peer: what each vehicle's own fit pooled and how far its peers' networks were behind its own.
PEER_DIAG = ("n_agents", "peer_version_lag_mean", "bytes_received")
# Every run's "routes" list starts with route -1: the fleet before any learning (the clone).
HOLDOUT_SEED = 90_001  # synthesis seed of the hold-out route; the training sets use synth_seed (0) onwards


def group_evaluator(coordinator, env, cfg, eval_route):
    """() -> the published policy's (subgroup 0's, with subgroups) greedy figures on eval_route."""
    from fleet_ray.agents.learner import MPOLearner
    actor = MPOLearner(env.observation_space, env.action_space, cfg.agent)

    def group_eval() -> dict[str, float]:
        actor.load_policy_weights(coordinator.latest().weights)
        e = evaluate(lambda o: actor.act(o, greedy=True)[0], eval_route, cfg.env)
        return {m: float(e[m]) for m in METRICS}
    return group_eval


def state_path(out_path: Path, key: str) -> Path:
    """Where a running (scheme, seed) keeps its fleet's state between routes: beside --out."""
    return out_path.with_name(f"{out_path.name}.{key.replace('/seed', '_s')}.state.pt")


def save_state(path: Path, cfg, eval_route, rows: list[dict], wall_s: float, vehicles, coordinator) -> None:
    """The fleet after its last finished route, in one file written atomically."""
    save_atomic({"config": json.dumps(config_tree(cfg)), "eval_route": eval_route.name, "rows": json.dumps(rows),
                 "wall_s": wall_s, "vehicles": [v.state_dict() for v in vehicles],
                 "coordinator": None if coordinator is None else coordinator.state_dict()}, path)


def load_state(path: Path, cfg, eval_route, vehicles, coordinator) -> tuple[list[dict], float]:
    """Put the fleet where save_state left it; (rows so far, wall seconds so far). SystemExit (exit 1)
    naming the path and the keys where the state is unreadable or was saved with another config."""
    try:
        state = load(path)
    except CheckpointError as err:
        raise SystemExit(f"error: {err}; remove it to start this run again from route 0") from None
    refused, _ = config_changes(flat_config(json.loads(state["config"])), cfg)
    if state["eval_route"] != eval_route.name:
        refused.append(("evaluation route", state["eval_route"], eval_route.name))
    if refused:
        shown = ", ".join(f"{k}: {json.dumps(a)} -> {json.dumps(b)}" for k, a, b in refused)
        raise SystemExit(f"error: {path} was saved by a run with another config ({shown}); run with its "
                         "settings, or remove the file to start this run again from route 0")
    rows = json.loads(state["rows"])
    if len(rows) - 1 > cfg.fleet.num_routes:
        raise SystemExit(f"error: --routes {cfg.fleet.num_routes}: expected at least the {len(rows) - 1} routes "
                         f"{path} holds")
    for v, s in zip(vehicles, state["vehicles"], strict=True):
        v.load_state_dict(s)
    if coordinator is not None:
        coordinator.load_state_dict(state["coordinator"])
    return rows, float(state["wall_s"])


def run_fleet(cfg, eval_route, log, state: Path | None = None) -> tuple[list[dict], float]:
    """One serial fleet run; per route the fleet mean/min/max and every vehicle's figures, and the run's
    wall seconds. `state`: a file the fleet is saved to after every route and resumed from if present."""
    t_run = time.perf_counter()
    torch.set_num_threads(cfg.agent.torch_threads)
    start = initial_policy(cfg)
    vehicles = [Vehicle(i, cfg, start, None) for i in range(cfg.fleet.size)]
    for v in vehicles:
        v.scenario.eval_route = eval_route
    coordinator = None
    if scheme_of(cfg.algo).has_coordinator:
        from fleet_ray.env import PowertrainEnv
        env = PowertrainEnv(eval_route, cfg.env, randomize=False)
        coordinator = Coordinator(cfg, start, env.observation_space, env.action_space)
    latest = (lambda: coordinator.latest()) if coordinator else (lambda: None)
    peers = LocalPeers() if scheme_of(cfg.algo).distils_from_peers else None  # algo=peer: in process
    # The published group (or central) policy, greedy on the same route: is it better than its laggards?
    group_eval = group_evaluator(coordinator, env, cfg, eval_route) if coordinator else None
    if state is not None and state.exists():
        rows, wall_before = load_state(state, cfg, eval_route, vehicles, coordinator)
        for v in vehicles if peers is not None else ():  # what the vehicles held on offer (as serial.py does)
            v.offer_latest(peers)
        log(f"  resumed from {state} after route {len(rows) - 2}")
    else:
        # The start: every vehicle's greedy policy before it has learned anything (the no-collapse reference).
        start_evals = [evaluate(lambda o, v=v: v.learner.act(o, greedy=True)[0], eval_route, cfg.env)
                       for v in vehicles]
        rows = [{"route": -1, "wall_s": 0.0, "vehicles": [{m: float(e[m]) for m in METRICS} for e in start_evals],
                 "learner": {}, **{m: {"mean": float(np.mean([e[m] for e in start_evals])),
                                       "min": float(np.min([e[m] for e in start_evals])),
                                       "max": float(np.max([e[m] for e in start_evals]))} for m in METRICS}}]
        wall_before = 0.0
    for r in range(len(rows) - 1, cfg.fleet.num_routes):
        t0 = time.perf_counter()
        for v in vehicles:
            v.start_route(latest())
            if r == 0 and v.best is not None:  # the start's validation score: the first best (fleet.validation_every)
                rows[0]["vehicles"][v.id]["validation_reward_per_step"] = v.best[0]
        running = list(vehicles)
        diag: dict[str, list[float]] = {}
        moved = 0  # bytes, as RunOutputs.bytes_moved counts them
        while running:
            outs = []
            for v in running:
                out = v.run_segment(latest(), peers)
                outs.append(out)
                moved += out.bytes_sent + int(out.peer.get("bytes_received", 0))
                for k in LEARNER_DIAG:
                    if k in out.learner:
                        diag.setdefault(k, []).append(out.learner[k])
                for k in GROUP_DIAG + PEER_DIAG:  # algo=peer: each vehicle's own group fit
                    if k in out.peer:
                        diag.setdefault(k, []).append(out.peer[k])
                if coordinator:
                    coordinator.submit(out)
            if coordinator:
                g = coordinator.update()
                if g:
                    moved += int(g.get("bytes_received", 0)) + int(g.get("bytes_sent", 0)) * cfg.fleet.size
                for k in GROUP_DIAG:
                    if g and k in g:
                        diag.setdefault(k, []).append(g[k])
            running = [v for v, o in zip(running, outs) if not o.route_done]
        evals = [v.finish_route(latest(), coordinator.latest_version() if coordinator else -1) for v in vehicles]
        row = {"route": r, "wall_s": round(time.perf_counter() - t0, 2), "bytes": moved,
               "vehicles": [{m: float(e[m]) for m in METRICS}
                            | {f"stoch_{m}": float(e[f"stoch_{m}"]) for m in METRICS}
                            | {k: float(e[k]) for k in PROBE_METRICS + VALIDATION_METRICS
                               if np.isfinite(e.get(k, np.nan))} for e in evals],
               "learner": {k: float(np.mean(x)) for k, x in diag.items()}}
        if group_eval is not None:
            row["group"] = group_eval()
        for m in METRICS:
            vals = [e[m] for e in evals]
            row[m] = {"mean": float(np.mean(vals)), "min": float(np.min(vals)), "max": float(np.max(vals))}
        rows.append(row)
        log(f"  route {r:3d}: reward {row['reward_per_step']['mean']:.4f} [{row['reward_per_step']['min']:.4f}, "
            f"{row['reward_per_step']['max']:.4f}]  mpg {row['mpg']['mean']:.3f}  rmse {row['accel_rmse']['mean']:.3f}  "
            f"shifts/km {row['shifts_per_km']['mean']:.2f} (max {row['shifts_per_km']['max']:.2f})  "
            f"anchor KL c/d {row['learner'].get('kl_anchor_c', 0):.4f}/{row['learner'].get('kl_anchor_d', 0):.3f} "
            f"alpha {row['learner'].get('alpha_anchor_c', 0):.2f}/{row['learner'].get('alpha_anchor_d', 0):.2f}  "
            + (f"group {row['group']['reward_per_step']:.4f}  " if "group" in row else "")
            + f"stochastic {np.mean([e['stoch_reward_per_step'] for e in evals]):.4f}  {row['bytes'] / 1e6:.2f} MB  "
            f"{row['wall_s']}s")
        if state is not None:
            save_state(state, cfg, eval_route, rows, wall_before + time.perf_counter() - t_run, vehicles, coordinator)
    return rows, round(wall_before + time.perf_counter() - t_run, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--schemes", nargs="+", default=["individual", "shared"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--vehicles", type=int, default=5)
    ap.add_argument("--routes", type=int, default=20)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--scenario", default="s2_suburban")
    ap.add_argument("--eval", choices=["scenario", "holdout"], default="scenario")
    ap.add_argument("--override", nargs="*", default=[], help="extra Hydra overrides, e.g. agent.xi_discrete=0.01")
    ap.add_argument("--out", default="")
    ap.add_argument("--keep-state", action="store_true",
                    help="keep each run's state file once it is in --out (a later run with more --routes goes on from it)")
    args = ap.parse_args()
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    out_path = Path(args.out) if args.out else None
    result = json.loads(out_path.read_text()) if out_path and out_path.exists() else {}
    runs = result.setdefault("runs", {})
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        base = compose("config", overrides=[f"preset={args.preset}", f"scenario={args.scenario}", "ray=serial"])
    from fleet_ray.routes import build_scenario
    cfg0 = to_run_config(base)
    scenario = build_scenario(cfg0.scenario, 1)
    eval_route = (scenario.eval_route if args.eval == "scenario"
                  else synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0])
    tuned = tuned_calibration()
    refs = {name: evaluate(OEMController(cfg0.env, cal), eval_route, cfg0.env)
            for name, cal in (("shipped", SHIPPED), ("tuned", tuned))}
    result.update(benchmark="learning", preset=args.preset, scenario=args.scenario, eval=args.eval,
                  eval_route=eval_route.name, vehicles=args.vehicles, routes=args.routes, overrides=args.override,
                  command=" ".join(["python", "benchmarks/learning.py"] + sys.argv[1:]),
                  reference={k: {m: float(v[m]) for m in METRICS} for k, v in refs.items()},
                  tuned_calibration={"upshift_rpm": tuned.upshift_rpm, "downshift_rpm": tuned.downshift_rpm,
                                     "feedback_gain": tuned.feedback_gain})
    log(f"eval route {eval_route.name}: shipped {result['reference']['shipped']}  tuned {result['reference']['tuned']}")
    for scheme in args.schemes:
        for seed in args.seeds:
            key = f"{scheme}/seed{seed}"
            if key in runs and len(runs[key]["routes"]) == args.routes + 1:
                log(f"{key}: done already, skipped")
                continue
            with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
                cfg = to_run_config(compose("config", overrides=[
                    f"preset={args.preset}", f"scenario={args.scenario}", "ray=serial", f"algo={scheme}",
                    f"seed={seed}", f"fleet.size={args.vehicles}", f"fleet.num_routes={args.routes}", *args.override]))
            log(f"{key}: {args.vehicles} vehicles x {args.routes} routes")
            state = state_path(out_path, key) if out_path else None
            rows, wall_s = run_fleet(cfg, eval_route, log, state)
            runs[key] = {"scheme": scheme, "seed": seed, "wall_s": wall_s, "routes": rows}
            if out_path:
                write_text_atomic(out_path, json.dumps(result))
                if not args.keep_state:
                    state.unlink(missing_ok=True)
    print(json.dumps({k: v for k, v in result.items() if k != "runs"} | {
        "summary": {k: {m: r["routes"][-1][m] for m in METRICS} | run_cost(r) for k, r in runs.items()},
        "schemes": compare_schemes(runs)}))


def run_cost(run: dict) -> dict[str, float]:
    """A run's bytes moved per training route (mean over its routes) and its wall time."""
    moved = [row["bytes"] for row in run["routes"] if row["route"] >= 0 and "bytes" in row]
    return {"bytes_per_route": float(np.mean(moved)) if moved else float("nan"), "wall_s": run["wall_s"]}


def compare_schemes(runs: dict) -> dict[str, dict]:
    """Per scheme over its seeds: each metric's final fleet mean (mean over seeds), the seeds' std of it and
    the mean over seeds of the final spread over vehicles (max - min); bytes per route and wall time."""
    out: dict[str, dict] = {}
    for name in dict.fromkeys(r["scheme"] for r in runs.values()):
        mine = [r for r in runs.values() if r["scheme"] == name]
        finals = [r["routes"][-1] for r in mine]
        costs = [run_cost(r) for r in mine]
        out[name] = {"seeds": [r["seed"] for r in mine], **{m: {
            "fleet_mean": float(np.mean([f[m]["mean"] for f in finals])),
            "seed_std": float(np.std([f[m]["mean"] for f in finals], ddof=1)) if len(finals) > 1 else 0.0,
            "vehicle_spread": float(np.mean([f[m]["max"] - f[m]["min"] for f in finals]))} for m in METRICS},
            "bytes_per_route": float(np.mean([c["bytes_per_route"] for c in costs])),
            "wall_s": float(np.mean([c["wall_s"] for c in costs]))}
    return out


if __name__ == "__main__":
    main()
