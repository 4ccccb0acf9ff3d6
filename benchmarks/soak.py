"""A fleet left alone under chaos (issue 32, item 1): a shared fleet on local Ray for --minutes, with a
vehicle or the coordinator SIGKILLed every --kill-every-s seconds or so (seeded), sampled after every
route. Prints one JSON object:

- rows: expected (every route a vehicle's newest checkpoint holds), present, duplicated (rows of
  metrics.parquet with the same (vehicle, route_idx)), missing, unexpected, and in_checkpoint_only
  (the row of a route checkpointed just before the stop, carried by the checkpoint: resume=true
  writes it, as after any stop);
- restarts: the kills, each actor's processes seen (its actor.pid), the driver's counts (summary.json);
- rss: every actor's resident set (MB) after every route, its slope in MB per route fitted within each
  process (a restarted actor starts afresh) over the routes after the replay buffer is full, and the
  largest; the driver's alongside (it holds the tables, which grow by design); rss_parts the same
  figures (no series) for its anonymous, file-backed and shared-memory parts;
- fds: every actor's open file descriptors, the same way;
- checkpoints: the size of checkpoints/ over time;
- targets: 0 rows lost or duplicated, RSS slope within 1 MB per route per actor, descriptors flat,
  the checkpoint folder bounded.

The quick preset's replay buffer (300,000 transitions) would never fill in 30 minutes, and an actor's
RSS grows until it has (its pages are touched as it fills), so the soak sets agent.replay_capacity to
--replay-capacity (80,000: with the clone's 60,000 transitions and 5,000 per 2,500 s route, full after
the fourth route) and says so in the JSON. The run stops at the first route after --minutes (the clock
starts once every actor is up; the starting policy is cloned and cached before that), and no actor is
killed after --minutes, so that route comes.

    python benchmarks/soak.py > benchmarks/results/soak/soak_30min.json          # 10 vehicles, 30 minutes
    python benchmarks/soak.py --minutes 3 fleet.size=3                           # a short check
    python benchmarks/soak.py --minutes 0.5 --kill-every-s 5 preset=smoke fleet.size=2   # the machinery

Arguments are Hydra overrides of the training command (fleet-ray-train); SOAK_OVERRIDES below are the
soak's own, and an override of the same key given here replaces it.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

# The soak's fleet: the quick preset's shared fleet of 10 on local Ray, routes enough that only the
# clock ends it, restarts enough for every kill, and a replay buffer that fills within a few routes.
SOAK_OVERRIDES = {"preset": "quick", "algo": "shared", "ray": "local", "fleet.size": "10",
                  "fleet.num_routes": "100000", "ray.max_restarts": "1000"}
RSS_SLOPE_TARGET_MB = 1.0  # MB per route per actor, after the buffer is full
FD_GROWTH_TARGET = 4  # descriptors an actor's process may gain over the soak after the buffer is full
CHECKPOINT_GROWTH_TARGET = 1.15  # the folder's largest size late in the soak over its largest early on
COORDINATOR = "coordinator"
# The parts of a resident set reported beside it (no series): growth in shmem is Ray's object store
# mapped into the process, not memory the process holds on its own.
RSS_PARTS = ("anon", "file", "shmem")
# An actor's series: seconds, its route (the fleet's mean for the coordinator), its process (0, 1, ...), the value.
SERIES_COLUMNS = ["t_s", "route", "process", "value"]


# ----- what a process holds (Linux /proc) ------------------------------------------------------------
def process_sample(pid: int) -> dict[str, float] | None:
    """A process's resident set and its three parts (MB: anonymous, file-backed, and shared memory,
    where Ray's object store is mapped) and its open file descriptors, from /proc; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    kb = {line.split(":")[0]: int(line.split()[1]) for line in status.splitlines()
          if line.startswith(("VmRSS:", "RssAnon:", "RssFile:", "RssShmem:"))}
    return {"rss_mb": kb.get("VmRSS", 0) / 1024, "anon_mb": kb.get("RssAnon", 0) / 1024,
            "file_mb": kb.get("RssFile", 0) / 1024, "shmem_mb": kb.get("RssShmem", 0) / 1024, "fds": float(fds)}


def is_ray_worker(pid: int) -> bool:
    """Whether pid is a Ray worker process now ("ray::..." in /proc/<pid>/cmdline): a pid file read just
    before its actor died names no process, or in time another one."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().startswith(b"ray::")
    except OSError:
        return False


def folder_bytes(folder: Path) -> int:
    """Bytes of the files under a folder now (files that vanish meanwhile, an atomic rename's
    temporary files, are skipped)."""
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.stat(os.path.join(root, name)).st_size
            except FileNotFoundError:
                continue
    return total


def actor_pids(checkpoints: Path) -> dict[str, int]:
    """The process of each actor now: `vehicle_<i>` and `coordinator` from their actor.pid files."""
    pids = {}
    for pid_file in checkpoints.glob("*/actor.pid"):
        try:
            pids[pid_file.parent.name] = int(pid_file.read_text())
        except (OSError, ValueError):  # being replaced, or not yet written
            continue
    return pids


# ----- the figures ------------------------------------------------------------------------------------
def within_process_slope(points: Iterable[tuple[int, float, float]]) -> float | None:
    """The slope of y over x pooled within processes: points are (pid, x, y), each process keeps its own
    level (a restarted actor starts afresh), the slope is common. None with fewer than 3 points or no
    spread in x within any process."""
    by_pid: dict[int, list[tuple[float, float]]] = {}
    for pid, x, y in points:
        by_pid.setdefault(pid, []).append((float(x), float(y)))
    sxx = sxy = 0.0
    n = 0
    for pts in by_pid.values():
        xs, ys = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
        sxx += float(((xs - xs.mean()) ** 2).sum())
        sxy += float(((xs - xs.mean()) * (ys - ys.mean())).sum())
        n += len(pts)
    return sxy / sxx if n >= 3 and sxx > 0 else None


def within_process_growth(points: Iterable[tuple[int, float, float]]) -> float:
    """The largest rise of y within one process (its last value less its smallest before it): what a
    process gained and kept."""
    by_pid: dict[int, list[tuple[float, float]]] = {}
    for pid, x, y in points:
        by_pid.setdefault(pid, []).append((float(x), float(y)))
    growth = 0.0
    for pts in by_pid.values():
        ys = [y for _, y in sorted(pts)]
        growth = max(growth, ys[-1] - min(ys))
    return growth


def row_accounting(keys: Sequence[tuple[int, int]], done: Mapping[int, int],
                   carried: Mapping[int, int]) -> dict[str, int]:
    """The rows of metrics.parquet against the checkpoints. `keys`: (vehicle, route_idx) of every row as
    stored (a duplicate appears twice); `done`: the routes each vehicle's newest checkpoint holds;
    `carried`: the route_idx of the row each newest checkpoint carries. Expected: every (v, r) with
    r < done[v]; in_checkpoint_only: an expected row absent from the table that its vehicle's checkpoint
    carries (stopped between the checkpoint and the row; resume writes it)."""
    counts = Counter((int(v), int(r)) for v, r in keys)
    expected = {(v, r) for v, n in done.items() for r in range(n)}
    present = set(counts)
    pending = {(v, r) for v, r in carried.items() if (v, r) in expected and (v, r) not in present}
    return {"expected": len(expected), "present": len(present & expected),
            "duplicated": sum(c - 1 for c in counts.values()), "missing": len(expected - present - pending),
            "unexpected": len(present - expected), "in_checkpoint_only": len(pending)}


def rows_in_folder(run_dir: Path, fleet_size: int) -> dict[str, int]:
    """row_accounting of a run folder: metrics.parquet read as stored (not through the keyed table, which
    would hide a duplicate) against each vehicle's newest checkpoint."""
    import pyarrow.parquet as pq

    from fleet_ray.fleet.checkpoint import CheckpointDir

    table = pq.read_table(run_dir / "metrics.parquet", columns=["vehicle", "route_idx"]).to_pydict()
    done, carried = {}, {}
    for v in range(fleet_size):
        found = CheckpointDir(run_dir / "checkpoints" / f"vehicle_{v}").load_latest(buffer=False)
        done[v] = found[0] if found else 0
        if found and "route_idx" in found[1].get("last_row", {}):
            carried[v] = int(found[1]["last_row"]["route_idx"])
    return row_accounting(list(zip(table["vehicle"], table["route_idx"])), done, carried)


# ----- the soak ---------------------------------------------------------------------------------------
class Sampler:
    """After every route (RunOutputs.on_route, in the driver's thread): every actor's and the driver's
    process figures and the checkpoint folder's size. A vehicle's x is the routes it has finished; the
    coordinator's and the driver's, the fleet's mean. Stops the run (KeyboardInterrupt, the way Ctrl-C
    stops it) at the first route after `minutes` from the moment every actor is up (`actors`: the
    vehicles, and the coordinator where the scheme has one)."""

    def __init__(self, run_dir: Path, fleet_size: int, actors: Sequence[str], minutes: float):
        self.checkpoints = run_dir / "checkpoints"
        self.fleet_size, self.actors, self.minutes = fleet_size, list(actors), minutes
        self.t0: float | None = None  # every actor up
        self.routes: dict[int, int] = {}  # routes finished per vehicle, from the rows
        self.rows = 0
        self.samples: list[dict[str, Any]] = []  # one per actor per route
        self.folder: list[tuple[float, int, int]] = []  # (seconds, rows, bytes)
        self.pids_seen: dict[str, set[int]] = {}
        self.first_row = threading.Event()

    def note_pids(self, pids: Mapping[str, int]) -> None:
        for name, pid in pids.items():
            self.pids_seen.setdefault(name, set()).add(pid)
        if self.t0 is None and set(self.actors) <= set(pids):
            self.t0 = time.monotonic()

    def elapsed(self) -> float:
        return time.monotonic() - self.t0 if self.t0 is not None else 0.0

    def over(self) -> bool:
        """Whether --minutes have passed since every actor was up."""
        return self.t0 is not None and self.elapsed() >= self.minutes * 60

    def on_row(self, row: Mapping[str, Any]) -> None:
        self.rows += 1
        self.routes[int(row["vehicle"])] = int(row["route_idx"]) + 1
        fleet_x = self.rows / self.fleet_size
        pids = actor_pids(self.checkpoints)
        self.note_pids(pids)
        t = round(self.elapsed(), 2)
        for name, pid in sorted({**pids, "driver": os.getpid()}.items()):
            figures = process_sample(pid)
            if figures is None:  # killed meanwhile
                continue
            x = self.routes.get(int(name.split("_")[1]), 0) if name.startswith("vehicle_") else fleet_x
            self.samples.append({"actor": name, "pid": pid, "t_s": t, "x": x, **figures})
        self.folder.append((t, self.rows, folder_bytes(self.checkpoints)))
        self.first_row.set()
        if self.over():
            raise KeyboardInterrupt(f"soak: {self.minutes:g} minutes")


class Chaos(threading.Thread):
    """Seeded SIGKILLs: from the first route on, every kill_every_s x U(0.5, 1.5) seconds, a vehicle or
    the coordinator drawn uniformly; an actor not yet back from its last kill (same pid) is skipped. None
    after --minutes, so that the route the soak stops at comes (kills faster than recoveries would hold
    the fleet back for good)."""

    def __init__(self, sampler: Sampler, kill_every_s: float, seed: int):
        super().__init__(daemon=True)
        self.sampler, self.kill_every_s = sampler, kill_every_s
        self.rng = np.random.default_rng(seed)
        self.kills: list[dict[str, Any]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.sampler.first_row.is_set() and not self.stop.is_set():
            self.sampler.note_pids(actor_pids(self.sampler.checkpoints))
            time.sleep(0.2)
        owners = self.sampler.actors
        last: dict[str, int] = {}
        while not self.stop.wait(float(self.rng.uniform(0.5, 1.5)) * self.kill_every_s) and not self.sampler.over():
            pids = actor_pids(self.sampler.checkpoints)
            self.sampler.note_pids(pids)
            owner = owners[int(self.rng.integers(len(owners)))]
            pid = pids.get(owner)
            if pid is None or last.get(owner) == pid or not is_ray_worker(pid):  # not back yet, or gone
                continue
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                continue
            last[owner] = pid
            self.kills.append({"t_s": round(self.sampler.elapsed(), 1), "actor": owner, "pid": pid})


def buffer_full_after(cfg: Any, run_dir: Path) -> tuple[int, int, int]:
    """(routes after which a vehicle's replay buffer is full, the clone's transitions, transitions per
    route): the buffer starts with the clone's experience and gains route_length_s / dt per route."""
    from fleet_ray.fleet.checkpoint import load_start

    clone = len(load_start(run_dir / "checkpoints" / "start.pt").experience["reward"])
    per_route = int(round(cfg.scenario.route_length_s / cfg.env.dt))
    return max(0, -(-(cfg.agent.replay_capacity - clone) // per_route)), clone, per_route


def settled(samples: Sequence[Mapping[str, Any]], from_x: float) -> list[Mapping[str, Any]]:
    """The samples a fit uses: from route from_x on (the buffer full), and of each process only those
    after the route it started in (a restarted actor reloads its checkpoint and warms up again, as the
    first process did before the buffer filled)."""
    start: dict[int, float] = {}
    for s in samples:
        start.setdefault(s["pid"], s["x"])
    return [s for s in samples if s["x"] >= from_x and s["x"] > start[s["pid"]]]


def thinned(rows: Sequence[Any], points: int) -> list[Any]:
    """At most `points` of rows, evenly spaced, the last one kept."""
    if len(rows) <= points:
        return list(rows)
    idx = np.unique(np.linspace(0, len(rows) - 1, points).round().astype(int))
    return [rows[i] for i in idx]


def actor_figures(samples: Sequence[Mapping[str, Any]], key: str, from_x: float,
                  points: int = 80) -> dict[str, dict[str, Any]]:
    """Per actor: the slope of `key` per route within its processes over the settled samples, its rise
    within a process there, its first, last and largest values, and the series (at most `points` of
    [t_s, x, process number, value])."""
    out = {}
    for name in sorted({s["actor"] for s in samples}):
        mine = [s for s in samples if s["actor"] == name]
        late = [(s["pid"], s["x"], s[key]) for s in settled(mine, from_x)]
        slope = within_process_slope(late)
        number = {pid: i for i, pid in enumerate(dict.fromkeys(s["pid"] for s in mine))}
        out[name] = {"per_route": None if slope is None else round(slope, 4),
                     "growth_within_process": round(within_process_growth(late), 2) if late else None,
                     "first": round(mine[0][key], 2), "last": round(mine[-1][key], 2),
                     "max": round(max(s[key] for s in mine), 2), "samples": len(mine), "samples_fitted": len(late),
                     "processes": len(number),
                     "series": thinned([[s["t_s"], round(s["x"], 2), number[s["pid"]], round(s[key], 2)] for s in mine],
                                       points)}
    return out


def checkpoint_figures(folder: Sequence[tuple[float, int, int]], from_rows: int, points: int = 60) -> dict[str, Any]:
    """The checkpoint folder's size over time (at most `points` of them), and whether it is bounded:
    its largest size in the second half of the time after the buffer is full (rows >= from_rows) at most
    CHECKPOINT_GROWTH_TARGET times its largest in the first half."""
    step = max(1, len(folder) // points)
    series = [[t, rows, round(b / 2**20, 2)] for t, rows, b in folder[::step]]
    late = [(t, b) for t, rows, b in folder if rows >= from_rows]
    ratio = None
    if len(late) >= 4:
        mid = (late[0][0] + late[-1][0]) / 2
        first, second = [b for t, b in late if t <= mid], [b for t, b in late if t > mid]
        ratio = max(second) / max(first) if first and second else None
    return {"mb_over_time": series, "columns": ["t_s", "rows", "mb"],
            "max_mb": round(max(b for *_, b in folder) / 2**20, 2) if folder else None,
            "last_mb": round(folder[-1][2] / 2**20, 2) if folder else None,
            "late_over_early_max": None if ratio is None else round(ratio, 3)}


def report(cfg: Any, args: argparse.Namespace, overrides: list[str], run_dir: Path, sampler: Sampler, chaos: Chaos,
           summary: Mapping[str, Any], wall_s: float) -> dict[str, Any]:
    fill, clone, per_route = buffer_full_after(cfg, run_dir)
    actors = [s for s in sampler.samples if s["actor"] != "driver"]
    rss = actor_figures(actors, "rss_mb", fill)
    fds = actor_figures(actors, "fds", fill)
    slopes = {name: f["per_route"] for name, f in rss.items() if f["per_route"] is not None}
    worst = max(slopes, key=lambda n: slopes[n]) if slopes else None
    rows = rows_in_folder(run_dir, cfg.fleet.size)
    ckpt = checkpoint_figures(sampler.folder, from_rows=fill * cfg.fleet.size)
    fd_growth = max((f["growth_within_process"] or 0.0) for f in fds.values()) if fds else None
    kills = Counter(k["actor"] for k in chaos.kills)
    return {
        "benchmark": "soak", "command": "python benchmarks/soak.py " + " ".join(sys.argv[1:]),
        "overrides": overrides, "minutes": args.minutes, "kill_every_s": args.kill_every_s, "chaos_seed": args.seed,
        "scenario": cfg.scenario.name, "algo": cfg.algo, "fleet_size": cfg.fleet.size,
        "route_length_s": cfg.scenario.route_length_s,
        "replay_capacity": cfg.agent.replay_capacity, "clone_transitions": clone, "transitions_per_route": per_route,
        "buffer_full_after_routes": fill,
        "note": (f"agent.replay_capacity={cfg.agent.replay_capacity} (the quick preset has 300,000, which would not "
                 f"fill in the soak): the buffer is full once a vehicle has finished {fill} routes; slopes are "
                 "fitted from there on"),
        "wall_s": round(wall_s, 1), "soak_s": round(sampler.elapsed(), 1),
        "routes_per_vehicle": {"min": min(sampler.routes.values(), default=0),
                               "max": max(sampler.routes.values(), default=0)},
        "rows": rows,
        "restarts": {"kills": len(chaos.kills), "kills_by_actor": dict(sorted(kills.items())),
                     "processes_seen_less_one": {n: len(p) - 1 for n, p in sorted(sampler.pids_seen.items())},
                     **{k: summary.get(k) for k in ("actor_restarts", "coordinator_restarts", "memory_restarts",
                                                    "dropped_messages", "max_recovery_s")},
                     "kill_log": chaos.kills},
        "rss_mb": {"per_actor": rss, "series_columns": SERIES_COLUMNS,
                   "largest_slope_per_route": {"actor": worst, "mb": slopes.get(worst)},
                   "largest_mb": max((f["max"] for f in rss.values()), default=None),
                   "driver": actor_figures([s for s in sampler.samples if s["actor"] == "driver"], "rss_mb", fill)},
        "rss_parts_mb": {part: {name: {k: v for k, v in f.items() if k != "series"}
                                for name, f in actor_figures(actors, f"{part}_mb", fill).items()}
                         for part in RSS_PARTS},
        "fds": {"per_actor": fds, "series_columns": SERIES_COLUMNS, "largest_growth_within_process": fd_growth},
        "checkpoints": ckpt,
        "targets": {
            "rows_lost_or_duplicated_0": rows["missing"] == 0 and rows["duplicated"] == 0 and rows["unexpected"] == 0,
            "rss_slope_within_1mb_per_route": bool(slopes) and max(slopes.values()) <= RSS_SLOPE_TARGET_MB,
            "descriptors_flat": fd_growth is not None and fd_growth <= FD_GROWTH_TARGET,
            "checkpoints_bounded": ckpt["late_over_early_max"] is not None
            and ckpt["late_over_early_max"] <= CHECKPOINT_GROWTH_TARGET},
        "summary": {k: summary.get(k) for k in ("rows", "interrupted", "stopped")},
    }


def fail(message: str) -> None:
    """One line on stderr and exit status 2, as fleet-ray-train refuses bad input."""
    print(f"soak.py: {message}", file=sys.stderr)
    sys.exit(2)


def merged_overrides(user: Sequence[str], replay_capacity: int) -> list[str]:
    """SOAK_OVERRIDES with agent.replay_capacity, then the user's; a user's key replaces the soak's."""
    ours = {**SOAK_OVERRIDES, "agent.replay_capacity": str(replay_capacity)}
    theirs = {}
    for item in user:
        key, sep, value = item.partition("=")
        if not sep:
            fail(f"override {item!r}: expected key=value (a Hydra override)")
        theirs[key.lstrip("+~")] = item
    return [f"{k}={v}" for k, v in ours.items() if k not in theirs] + list(theirs.values())


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. fleet.size=3 preset=smoke")
    p.add_argument("--minutes", type=float, default=30.0, help="how long the fleet runs once every actor is up")
    p.add_argument("--kill-every-s", type=float, default=120.0, help="mean seconds between SIGKILLs (0: no chaos)")
    p.add_argument("--seed", type=int, default=2026, help="the chaos schedule's seed")
    p.add_argument("--replay-capacity", type=int, default=80_000, help="agent.replay_capacity of the soak")
    p.add_argument("--run-dir", default="", help="the run folder (default: a temporary one, removed after)")
    a = p.parse_args(argv)
    for name in ("minutes", "kill_every_s"):
        if not getattr(a, name) >= 0:
            p.error(f"--{name.replace('_', '-')}={getattr(a, name)}: expected a number >= 0")
    if a.replay_capacity < 1:
        p.error(f"--replay-capacity={a.replay_capacity}: expected an integer >= 1")
    return a


def soak(args: argparse.Namespace, run_dir: Path) -> dict[str, Any]:
    from hydra import compose, initialize_config_dir

    from fleet_ray.fleet.outputs import RunOutputs
    from fleet_ray.fleet.run import run
    from fleet_ray.schemes import scheme
    from fleet_ray.train import CONF_DIR, to_run_config

    overrides = merged_overrides(args.overrides, args.replay_capacity)
    try:
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = to_run_config(compose("config", overrides=overrides))
    except Exception as exc:  # a bad value or key (ConfigError), an unknown option (Hydra's own)
        fail(f"invalid configuration: {str(exc).splitlines()[0]}")
    if cfg.ray.mode != "local":
        fail(f"ray.mode={cfg.ray.mode!r}: expected local (the soak reads the actors' /proc)")
    actors = [f"vehicle_{i}" for i in range(cfg.fleet.size)]
    actors += [COORDINATOR] if scheme(cfg.algo).has_coordinator else []
    sampler = Sampler(run_dir, cfg.fleet.size, actors, args.minutes)
    chaos = Chaos(sampler, args.kill_every_s, args.seed)
    own_on_route = RunOutputs.on_route

    def sampled(self, row, segments):
        own_on_route(self, row, segments)
        sampler.on_row(row)

    RunOutputs.on_route = sampled
    t0 = time.monotonic()
    if args.kill_every_s > 0:
        chaos.start()
    try:
        summary = run(cfg, run_dir, quiet=True)
    except KeyboardInterrupt:  # the clock stopped it (fleet_ray.fleet.run.RunInterrupted): the summary is written
        summary = json.loads((run_dir / "summary.json").read_text())
    finally:
        RunOutputs.on_route = own_on_route
        chaos.stop.set()
    return report(cfg, args, overrides, run_dir, sampler, chaos, summary, time.monotonic() - t0)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse(argv)
    # stdout holds the JSON only: what Ray relays from its processes (the raylet's word on a killed
    # worker, the actors' logs) goes to stderr meanwhile
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(sys.stderr):
        out = soak(args, Path(args.run_dir) if args.run_dir else Path(tmp) / "run")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
