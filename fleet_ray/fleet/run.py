"""`run(cfg, run_dir)`: one fleet run from a typed RunConfig to a finished run folder."""
from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import threading
from pathlib import Path
from typing import Any

import torch
from fleet_ray.agents.bc import StartingPoint, bc_cache_key, clone_oem_policy
from fleet_ray.config import RunConfig
from fleet_ray.env import OEMController, PowertrainEnv, evaluate
from fleet_ray.atomic import write_text_atomic
from fleet_ray.env.oem import SHIPPED, tuned_calibration
from fleet_ray.faults import ActorLost
from fleet_ray.fleet.checkpoint import CheckpointDir
from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.fleet.outputs import REFERENCE_CONTROLLERS, RunOutputs, summary_table
from fleet_ray.fleet.progress import UNIT, Progress, count
from fleet_ray.fleet.run_folder import RunLock, check_resume_config
from fleet_ray.fleet.serial import run_serial
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.routes import build_scenario
from fleet_ray.schemes import scheme
from fleet_ray.validation import ConfigError

log = logging.getLogger(__name__)


class RunInterrupted(KeyboardInterrupt):
    """The run stopped on SIGINT / SIGTERM with its folder consistent (resume=true continues it)."""

    def __init__(self, run_dir: str, rows: int, total: int):
        super().__init__(f"run_dir={run_dir!r}: interrupted after {rows} of {total} {UNIT}s; continue it with "
                         "resume=true")
        self.run_dir, self.rows, self.total = run_dir, rows, total


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def _routes_done(run_dir: Path, fleet_size: int) -> tuple[dict[int, int], dict[int, dict]]:
    """Routes each vehicle's newest readable checkpoint holds (its file index), and the metrics row of
    the last of them that the checkpoint carries."""
    done, last_rows = {}, {}
    for i in range(fleet_size):
        found = CheckpointDir(run_dir / "checkpoints" / f"vehicle_{i}").load_latest(buffer=False)
        done[i] = found[0] if found else 0
        if found and found[1].get("last_row"):
            last_rows[i] = dict(found[1]["last_row"])
    return done, last_rows


def _bc_cache(cfg: RunConfig) -> tuple[str, int]:
    cache = cfg.bc_cache_dir or os.path.join(os.path.expanduser("~"), ".cache", "fleet_ray")
    return cache, (cfg.seed if cfg.bc_seed is None else cfg.bc_seed)


def initial_policy(cfg: RunConfig) -> StartingPoint:
    """The identical sub-optimal starting policy: the shipped controller, cloned (paper Sec. 4.2),
    with a critic warmed up on it and its experience."""
    cache, seed = _bc_cache(cfg)
    return clone_oem_policy(cfg.env, cfg.agent, seed=seed, cache_dir=cache, num_steps=cfg.bc_steps,
                            epochs=cfg.bc_epochs)


def starting_policy_phase(cfg: RunConfig) -> str:
    """The start-up line for initial_policy: read from the cache, or made (and cached) now."""
    cache, seed = _bc_cache(cfg)
    path = Path(cache) / f"oem_clone_{bc_cache_key(cfg.env, cfg.agent, seed, cfg.bc_steps, cfg.bc_epochs)}.pt"
    if path.exists():
        return f"starting policy: reading the clone of the shipped controller and its warmed-up critic from {path}"
    k = cfg.agent.bc_critic_ensemble
    critics = "a critic" if k == 1 else f"{k} critics (distilled to their mean)"
    return (f"starting policy: cloning the shipped controller ({cfg.bc_steps:,} steps, {cfg.bc_epochs} epochs) and "
            f"warming up {critics} on it ({cfg.agent.bc_critic_steps:,} steps each); cached in {cache} for later runs")


REFERENCE_FILE = "reference.json"


def reference_figures(cfg: RunConfig, route, run_dir: Path) -> dict[str, Any]:
    """The rule-based controllers on the run's evaluation route, one deterministic evaluation each:
    `shipped` (the calibration every clone starts from) and `tuned` (the grid-searched table, the
    headroom anchor), with the route's name, duration and steps. Computed when a run starts and
    written to reference.json; a resumed run reads them back instead of evaluating again, so both
    parts of a run are compared with the same figures (and a resume on another evaluation route
    is refused)."""
    path = Path(run_dir) / REFERENCE_FILE
    route_info = {"name": route.name, "duration_s": float(route.duration_s),
                  "steps": int(round(route.duration_s / cfg.env.dt))}  # as PowertrainEnv steps it
    if cfg.resume and path.exists():
        try:
            stored = json.loads(path.read_text())
            ok = isinstance(stored, dict) and all(isinstance(stored.get(k), dict) for k in REFERENCE_CONTROLLERS)
        except (OSError, ValueError):
            ok = False
        if not ok:
            raise ConfigError(f"{path}: unreadable; expected the JSON the run wrote when it started (remove it to "
                              "evaluate the reference controllers again)")
        if stored.get("eval_route", {}).get("name") != route.name:
            raise ConfigError(f"eval_route={route.name!r}: expected the route this run started on, "
                              f"{stored.get('eval_route', {}).get('name')!r} ({path}); resume with the run's scenario")
        return stored
    figures: dict[str, Any] = {"eval_route": route_info}
    for name, calibration in (("shipped", SHIPPED), ("tuned", tuned_calibration())):
        figures[name] = {k: float(v) for k, v in evaluate(OEMController(cfg.env, calibration), route, cfg.env).items()}
    write_text_atomic(path, json.dumps(figures, indent=2, sort_keys=True))
    return figures


def run(cfg: RunConfig, run_dir: Path, quiet: bool = False) -> dict[str, Any]:
    """Train the fleet per cfg (serial, local Ray or cluster); write the run folder; return the summary.

    The folder is held for the run (run.lock; a second run there is refused while this one lives), a
    resume whose config changes results is refused (config.json; fleet_ray.fleet.run_folder), and a
    write that fails (a full disk) stops the run with WriteError naming the file, everything written
    before it intact, so resume=true continues once there is space again. An actor Ray will not
    restart again (out of memory, or ray.max_restarts used up) stops it with ActorLost after the
    summary is written (`interrupted` true, `stopped` the message, the restarts counted)."""
    run_dir = Path(run_dir)
    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        with RunLock(run_dir):
            return _run(cfg, run_dir, quiet)
    finally:
        if created and run_dir.is_dir() and not any(run_dir.iterdir()):  # refused: leave nothing behind
            run_dir.rmdir()


def _progress(cfg: RunConfig, quiet: bool) -> Progress:
    """A line per start-up phase on stderr, then the bar over vehicle-routes (fleet_ray.fleet.progress)."""
    total = cfg.fleet.total_routes
    schedule = " (fleet.join / fleet.leave)" if total != cfg.fleet.size * cfg.fleet.num_routes else ""
    return Progress(total, desc=f"{cfg.algo} N={cfg.fleet.size}", quiet=quiet,
                    training_line=f"training: {count(cfg.fleet.size, 'vehicle')} x "
                                  f"{count(cfg.fleet.num_routes, 'route')}{schedule} = {total} {UNIT}s")


def _restore(cfg: RunConfig, run_dir: Path, outputs: RunOutputs, progress: Progress) -> dict[int, int]:
    """A resumed run's tables cut to the routes its checkpoints hold (a row that reached a checkpoint
    but not its table is written from the checkpoint), and the bar told what was driven before.
    Returns routes done per vehicle (0 for a fresh run)."""
    done, last_rows = _routes_done(run_dir, cfg.fleet.size)
    outputs.keep_routes(done)
    have = {(r["vehicle"], r["route_idx"]) for r in outputs.metrics.rows}
    for v, row in last_rows.items():  # stopped between a checkpoint and its row: the row is in the checkpoint
        if (v, done[v] - 1) not in have and row.get("route_idx") == done[v] - 1:
            outputs.on_route(row, [])
    progress.initial = sum(len(range(cfg.fleet.routes_of(v).start, min(d, cfg.fleet.routes_of(v).stop)))
                           for v, d in done.items())
    if progress.initial:
        progress.training_line += f", {progress.initial} driven before the resume"
    return done


def _drive_serial(cfg: RunConfig, start: Any, spaces: tuple, ckpt_root: Path, on_route: Any, outputs: RunOutputs,
                  progress: Progress) -> None:
    """ray=serial: every vehicle and the coordinator (schemes with one) in this process, in lockstep; the
    coordinator resumes from its latest checkpoint."""
    has_coordinator = scheme(cfg.algo).has_coordinator
    progress.phase(f"building {count(cfg.fleet.size, 'vehicle')}"
                   f"{' and the coordinator' if has_coordinator else ''} (ray=serial: one process, no Ray)")
    vehicles = [Vehicle(i, cfg, start, ckpt_root / f"vehicle_{i}") for i in range(cfg.fleet.size)]
    coordinator = None
    coord_ckpt = CheckpointDir(ckpt_root / "coordinator")
    if has_coordinator:
        coordinator = Coordinator(cfg, start, *spaces)
        found = coord_ckpt.load_latest()
        if found is not None:
            coordinator.load_state_dict(found[1])
    progress.training()
    run_serial(vehicles, coordinator, cfg.fleet, on_route, outputs.on_coordinator,
               lambda c: coord_ckpt.save(c.updates, c.state_dict()))


def _run(cfg: RunConfig, run_dir: Path, quiet: bool) -> dict[str, Any]:
    ckpt_root = run_dir / "checkpoints"
    has_ckpt = ckpt_root.exists() and any(ckpt_root.rglob("ckpt_*.pt"))
    if has_ckpt and not cfg.resume:
        raise ConfigError(f"run_dir={str(run_dir)!r}: expected a fresh folder; it holds checkpoints of an earlier "
                          "run (pass resume=true to continue it)")
    total = cfg.fleet.total_routes
    progress = _progress(cfg, quiet)
    progress.phase(f"routes of scenario {cfg.scenario.name}")
    scenario = build_scenario(cfg.scenario, cfg.fleet.size)  # bad route files fail here, before anything is written
    check_resume_config(cfg, run_dir)  # refuses a resume that would mix two runs; records config.json
    if cfg.ray.mode == "serial" or cfg.ray.mode == "local":
        torch.set_num_threads(cfg.agent.torch_threads)
    progress.phase(starting_policy_phase(cfg))
    start = initial_policy(cfg)
    bc_report = start.report
    probe = PowertrainEnv(scenario.eval_route, cfg.env, randomize=False)
    spaces = (probe.observation_space, probe.action_space)
    # The controller every vehicle's clone starts from and the tuned table, on the same evaluation
    # route: the rows beside the fleet's in the end-of-run table, the report and TensorBoard.
    route = scenario.eval_route
    progress.phase(f"reference: {'reading' if cfg.resume and (run_dir / REFERENCE_FILE).exists() else 'evaluating'} "
                   f"the shipped controller and the tuned table on the evaluation route {route.name} "
                   f"({route.duration_s:,.0f} s)")
    reference = reference_figures(cfg, route, run_dir)

    outputs = RunOutputs(cfg, run_dir, reference=reference)
    done = _restore(cfg, run_dir, outputs, progress)
    ray_stats: dict[str, float] = {"actor_restarts": 0}

    def on_route(row, segments):
        outputs.on_route(row, segments)
        progress.route_done(row)

    # SIGTERM (`ray job stop`, a preempted head, `kill`) takes the same way out as Ctrl-C: the tables
    # are flushed as they go, TensorBoard and the summary are closed below, every checkpoint on disk
    # is whole (atomic writes), and resume=true continues to the rows of an uninterrupted run.
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    interrupted = None
    lost: ActorLost | None = None  # an actor Ray will not restart again: the summary says so, then it is raised
    try:
        if cfg.ray.mode == "serial":
            _drive_serial(cfg, start, spaces, ckpt_root, on_route, outputs, progress)
        else:
            from fleet_ray.fleet.ray_runner import run_ray  # Ray stays at the edge

            ray_stats = run_ray(cfg, run_dir, start, spaces, done, on_route, outputs.on_coordinator, progress=progress)
    except KeyboardInterrupt as exc:
        interrupted = exc
        ray_stats.update(getattr(exc, "ray_stats", {}))  # the restarts counted until then (fleet_ray.fleet.ray_runner)
    except ActorLost as exc:
        lost = exc
    except BaseException:  # e.g. WriteError (a full disk): stop here, without writing more
        with contextlib.suppress(Exception):
            outputs.tb.close()
        raise
    finally:
        progress.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    stopped = {**lost.stats, "stopped": str(lost)} if lost is not None else {}
    summary = outputs.finish({**ray_stats, **stopped, "interrupted": interrupted is not None or lost is not None,
                              "bc": {k: v for k, v in bc_report.items() if isinstance(v, (int, float, str))}})
    if lost is not None:
        raise lost
    if interrupted is not None:
        log.warning("run interrupted after %d of %d vehicle-routes; continue it with resume=true", summary["rows"], total)
        raise RunInterrupted(str(run_dir), summary["rows"], total) from interrupted
    if not quiet:
        print(summary_table(summary))
    return summary
