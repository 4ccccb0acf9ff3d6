"""A ceiling on what any gear policy can reach on a route: the DP gear bound beside the shipped and tuned tables (JSON).

Per scenario and route (the scenario's evaluation route; the hold-out route of
`benchmarks/learning.py --eval holdout`, a suburban chain from synthesis seed 90,001 that no vehicle
trains on, the same for every scenario there), all deterministic (fleet_ray.env.evaluate: the
evaluation mass, no noise):

- `shipped`, `tuned`: the shipped (OEM) controller and the tuned table, evaluated with `evaluate`;
- `bound_tuned_trace`: the best gear schedule for the speed trace the tuned table drove
  (fleet_ray.env.gear_bound: the env's reward terms and transmission rules on that fixed trace,
  the shift's torque interruption not charged), and `..._interruption_charged` with it charged;
  `tuned_schedule_in_model`: the tuned table's own gears scored by the same model;
- `bound_shipped_trace`: the same on the shipped controller's trace (a cross-check: the ceiling is
  a property of the route more than of the trace it is computed on);
- `bound_desired_trace`: the same on the driver's desired-speed trace (the IDM behind the route's
  lead vehicle, its demand met wherever a gear can give it: no acceleration error);
- `bound_schedule_in_env`: each DP schedule driven through the env (gear changes requested
  towards it, the tuned table's torque law), as `evaluate` measures it;
- `shares`: the tuned table's share of shipped -> bound;
- with `--runs`: each run's learned policies (greedy, newest checkpoint, as fleet-ray-eval loads
  them) on the routes of the run's scenario, with their shares of shipped -> tuned and of
  shipped -> each bound, share = (policy - shipped) / (reference - shipped) in reward/step.

    python benchmarks/gear_bound.py [--scenarios s1_diverse s2_suburban s3_adaptation] [--routes eval holdout]
                                    [--runs RUN_FOLDER ...] [--out path.json]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fleet_ray.env import OEMController, evaluate
from fleet_ray.env import gear_bound as gb
from fleet_ray.env.config import EnvConfig
from fleet_ray.env.oem import SHIPPED, TUNED, Calibration
from fleet_ray.routes.config import PAPER_SCENARIOS, ScenarioConfig
from fleet_ray.routes.cycles import load_cycle
from fleet_ray.routes.route import Route
from fleet_ray.routes.scenarios import SUBURBAN, build_scenario
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.validation import ConfigError, require

SCENARIOS = ("s1_diverse", "s2_suburban", "s3_adaptation")
ROUTE_KINDS = ("eval", "holdout")
HOLDOUT_SEED = 90_001  # synthesis seed of benchmarks/learning.py's hold-out route
FIGURES = ("reward_per_step", "mpg", "shifts_per_km", "accel_rmse", "fuel_g", "distance_km", "steps")
TERMS = ("reward_accel_error", "reward_fuel_rate", "reward_shift", "reward_torque", "reward_power_reserve")
REPO = Path(__file__).resolve().parents[1]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def scenario_route(scenario: str, kind: str) -> Route:
    """The evaluation route of a paper scenario, or the hold-out route (kind 'holdout')."""
    require(scenario in PAPER_SCENARIOS, "scenario", scenario, f"one of {list(PAPER_SCENARIOS)}")
    require(kind in ROUTE_KINDS, "route", kind, f"one of {list(ROUTE_KINDS)}")
    if kind == "holdout":
        return synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
    return build_scenario(ScenarioConfig(name=scenario), 1).eval_route


def _round(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (round(float(v), 6) if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}


def env_figures(result: dict[str, float]) -> dict[str, Any]:
    return _round({k: result[k] for k in (*FIGURES, "collisions")})


def model_figures(figures: dict[str, float]) -> dict[str, Any]:
    return _round({k: figures[k] for k in (*FIGURES, *TERMS)})


def schedule_in_env(route: Route, config: EnvConfig, gears: np.ndarray, calibration: Calibration = TUNED
                    ) -> dict[str, float]:
    """`evaluate` of a controller that requests gear changes towards `gears` (the gear of each step) and
    takes its wheel torque from the calibration's torque law."""
    ctrl = OEMController(config, calibration)
    step = [0]

    def policy(obs: np.ndarray) -> tuple[np.ndarray, int]:
        torque, _ = ctrl.act(obs)
        target = int(gears[min(step[0], len(gears) - 1)])
        step[0] += 1
        return torque, int(np.sign(target - int(round(float(obs[3]))))) + 1
    return evaluate(policy, route, config)


def share(value: float, shipped: float, reference: float) -> float | None:
    """(value - shipped) / (reference - shipped); None where the reference does not differ from shipped."""
    gap = reference - shipped
    return round((value - shipped) / gap, 4) if abs(gap) > 1e-12 else None


def bound_entry(route: Route, speed: np.ndarray, config: EnvConfig, interruption: str
                ) -> tuple[dict[str, Any], gb.GearBound | None]:
    try:
        b = gb.gear_bound(route, speed, config, interruption)
    except ConfigError as exc:
        return {"interruption": interruption, "infeasible": str(exc)}, None
    return {"interruption": interruption, **model_figures(b.figures)}, b


def route_references(route: Route, config: EnvConfig) -> dict[str, Any]:
    """Shipped, tuned and the bounds on one route (module docstring)."""
    t0 = time.perf_counter()
    shipped_trace: dict[str, list] = {}
    shipped = evaluate(OEMController(config, SHIPPED), route, config, trace=shipped_trace)
    trace: dict[str, list] = {}
    tuned = evaluate(OEMController(config, TUNED), route, config, trace=trace)
    veh = gb.vehicle(route, config)
    tuned_speed = np.concatenate([[veh.start_speed], trace["speed_mps"]])
    out: dict[str, Any] = {"route": route.name, "steps": veh.steps, "km": round(route.distance_m / 1000.0, 3),
                           "shipped": env_figures(shipped), "tuned": env_figures(tuned)}
    log(f"  {route.name}: shipped {shipped['reward_per_step']:.5f}, tuned {tuned['reward_per_step']:.5f} "
        f"({time.perf_counter() - t0:.1f} s)")
    out["bound_tuned_trace"], b_tuned = bound_entry(route, tuned_speed, config, "ignore")
    out["bound_tuned_trace_interruption_charged"], _ = bound_entry(route, tuned_speed, config, "charge")
    if b_tuned is not None:
        t = b_tuned.tables
        own = gb.replay_schedule(t.stay, t.shift, t.trans, veh.start_gear, np.asarray(trace["gear"], dtype=np.int64))
        out["tuned_schedule_in_model"] = model_figures(gb.schedule_figures(t, own))
    log(f"  {route.name}: bound on the tuned trace {out['bound_tuned_trace'].get('reward_per_step')} "
        f"({time.perf_counter() - t0:.1f} s)")
    out["bound_shipped_trace"], _ = bound_entry(
        route, np.concatenate([[veh.start_speed], shipped_trace["speed_mps"]]), config, "ignore")
    desired = gb.desired_trace(route, config)
    out["bound_desired_trace"], b_des = bound_entry(route, desired, config, "ignore")
    out["bound_desired_trace_interruption_charged"], _ = bound_entry(route, desired, config, "charge")
    if b_des is not None:
        m = b_des.tables.model
        unmet = np.abs(m.accel_demand - (m.speed[1:] - m.speed[:-1]) / config.dt) > 1e-6
        out["desired_trace"] = {"steps_demand_not_met": int(unmet.sum()), "accel_rmse": b_des.figures["accel_rmse"]}
    log(f"  {route.name}: bound on the desired trace {out['bound_desired_trace'].get('reward_per_step')} "
        f"({time.perf_counter() - t0:.1f} s)")
    out["bound_schedule_in_env"] = {
        name: env_figures(schedule_in_env(route, config, b.schedule.gears))
        for name, b in (("tuned_trace", b_tuned), ("desired_trace", b_des)) if b is not None}
    s, refs = shipped["reward_per_step"], {"tuned": tuned["reward_per_step"]}
    for key in ("bound_tuned_trace", "bound_desired_trace"):
        if "reward_per_step" in out[key]:
            refs[key] = out[key]["reward_per_step"]
    out["shares"] = {f"tuned_of_shipped_to_{k}": share(tuned["reward_per_step"], s, v)
                     for k, v in refs.items() if k != "tuned"}
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    return out


class References:
    """Reference figures per (scenario, route kind, env config), each route computed once."""

    def __init__(self) -> None:
        self._by_route: dict[tuple[str, str], dict[str, Any]] = {}

    def get(self, scenario: str, kind: str, config: EnvConfig) -> dict[str, Any]:
        route = scenario_route(scenario, kind)
        key = (route.name if kind == "holdout" else f"{scenario}/{route.name}", repr(config))
        if key not in self._by_route:
            log(f"{scenario} / {kind}: route {route.name}")
            self._by_route[key] = route_references(route, config)
        else:
            log(f"{scenario} / {kind}: route {route.name} (computed above)")
        return self._by_route[key]


def policy_entries(run_dir: Path, refs: References, scenarios: list[str], kinds: list[str]) -> dict[str, Any]:
    """A run's learned policies on the routes of its scenario, with their shares of the references."""
    import torch

    from fleet_ray.agents.learner import MPOLearner
    from fleet_ray.env import PowertrainEnv
    from fleet_ray.evaluation import load_run_config, trained_policies

    require((run_dir / ".hydra" / "config.yaml").is_file() and (run_dir / "checkpoints").is_dir(), "run",
            str(run_dir), "a fleet_ray run folder (with .hydra/config.yaml and checkpoints/)")
    cfg = load_run_config(run_dir)
    scen = cfg.scenario.name
    require(scen in scenarios, f"run {str(run_dir)!r} scenario", scen, f"one of --scenarios {scenarios}")
    torch.set_num_threads(max(1, cfg.agent.torch_threads))
    policies = trained_policies(run_dir, cfg)
    out: dict[str, Any] = {"run": str(run_dir), "scenario": scen, "env_config_is_default": cfg.env == EnvConfig(),
                           "routes": {}}
    for kind in kinds:
        ref = refs.get(scen, kind, cfg.env)
        route = scenario_route(scen, kind)
        probe = PowertrainEnv(route, cfg.env, randomize=False)
        learner = MPOLearner(probe.observation_space, probe.action_space, cfg.agent)
        act: Callable[[np.ndarray], Any] = lambda obs: learner.act(obs, greedy=True)[0]  # noqa: E731
        rows: dict[str, Any] = {}
        s = ref["shipped"]["reward_per_step"]
        targets = {"tuned": ref["tuned"]["reward_per_step"]}
        targets.update({k: ref[k]["reward_per_step"] for k in ("bound_tuned_trace", "bound_desired_trace")
                        if "reward_per_step" in ref[k]})
        for name, (weights, path) in policies.items():
            learner.load_policy_weights(weights)
            fig = env_figures(evaluate(act, route, cfg.env))
            fig["checkpoint"] = path
            fig["shares"] = {f"of_shipped_to_{k}": share(fig["reward_per_step"], s, v) for k, v in targets.items()}
            rows[name] = fig
            log(f"  {run_dir.name} {name} on {route.name}: {fig['reward_per_step']:.5f} {fig['shares']}")
        out["routes"][kind] = {"route": route.name, "policies": rows,
                               **({} if out["env_config_is_default"] else {"references": ref})}
    return out


def git_state() -> dict[str, Any]:
    """The commit measured and the files under fleet_ray/ (and this script) that differ from it."""
    def run(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""
    changed = [line[3:] for line in run("status", "--porcelain", "fleet_ray", "benchmarks/gear_bound.py").splitlines()
               if len(line) > 3]
    return {"commit": run("rev-parse", "HEAD").strip(), "uncommitted_changes": changed}


ASSUMPTIONS = {
    "trace": "the speed trace is fixed; every reward term of paper Eq. (rewards) is computed as the env does "
             "for driving it in a gear: acceleration error (the IDM's demand along the trace, the same for every "
             "gear), fuel rate, shift, torque (on the wheel torque the trace needs), power reserve; collision penalty",
    "torque": "the wheel torque Heun's step needs with the gear's effective mass; a gear whose full-load curve "
              "(or the action bound) cannot give it is excluded at that step; at a step ending at standstill the "
              "best engine-brake / service-brake split of any torque that stops the truck",
    "rules": "the env's transmission rules exactly: one gear per step, upshift floor, governed speed, reversal "
             "inhibit (DP state: last shift direction and steps the inhibit has left), rev-limit upshift and "
             "lug-limit downshift where operable",
    "interruption": "bound: a shift step scores the better of the env's interrupted step (only where the trace "
                    "needs no positive wheel torque) and the step as if the new gear were engaged throughout "
                    "(the interruption's tracking cost not charged: optimistic); *_interruption_charged: only "
                    "the interrupted step",
    "desired_trace": "the IDM behind the route's lead vehicle, its demand met exactly where a gear the "
                     "transmission can be in can give it (full load, action bound), else the nearest such speed",
    "episode": "the env's deterministic evaluation settings (EnvConfig() unless a run's config differs)",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--routes", nargs="+", default=list(ROUTE_KINDS), help="eval and/or holdout")
    ap.add_argument("--runs", nargs="*", default=[], help="Hydra run folders with checkpoints/")
    ap.add_argument("--out", default="", help="also write the JSON here")
    args = ap.parse_args(argv)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        for s in args.scenarios:
            require(s in PAPER_SCENARIOS, "--scenarios", s, f"one of {list(PAPER_SCENARIOS)}")
        for k in args.routes:
            require(k in ROUTE_KINDS, "--routes", k, f"one of {list(ROUTE_KINDS)}")
        refs = References()
        scen_out = {s: {k: refs.get(s, k, EnvConfig()) for k in args.routes} for s in args.scenarios}
        runs = [policy_entries(Path(r), refs, args.scenarios, args.routes) for r in args.runs]
    except ConfigError as exc:
        print(f"gear_bound: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python", "benchmarks/gear_bound.py", *(sys.argv[1:] if argv is None else argv)])
    result = {"benchmark": "gear_bound", "command": command,
              **git_state(), "wall_s": round(time.perf_counter() - t0, 1),
              "cpu_s": round(time.process_time() - c0, 1), "env_config": dataclasses.asdict(EnvConfig()),
              "assumptions": ASSUMPTIONS, "scenarios": scen_out, "runs": runs}
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
