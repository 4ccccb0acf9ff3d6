"""The paper's study (Section 5: Scenarios I, II and III) as one list of runs, run one after another
and resumable: `python -m fleet_ray.study --scale study` (launch/study.sh wraps it, also for a
Ray cluster). docs/results.md says what each part measures.

Every run is one `fleet-ray-train` job in its own folder `<outputs>/<scale>/<scenario>/<scheme>_n<N>_s<seed>`.
When it finishes, its small tables (metrics.parquet, timings.parquet, summary.json and the Hydra
overrides) are copied to `<results>/<scale>/<same path>`: that copy is the run's "done" mark, and
what the report reads (`fleet-ray-report results/<scale>`). A re-run skips every run that has it,
and continues an interrupted one from its checkpoints (`resume=true`).
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

from fleet_ray.validation import ConfigError

# The files of a run folder that the report needs (small: kilobytes to a few MB).
RESULT_FILES = ("metrics.parquet", "timings.parquet", "summary.json", ".hydra/overrides.yaml")
DONE_FILE = "summary.json"  # written by the fleet runner only when a run has finished


@dataclass(frozen=True)
class Scale:
    """How large each part of the study is. `overrides` apply to every run (after the preset);
    `routes` is the number of training routes per part."""

    preset: str
    routes: dict[str, int]
    s2_sizes: tuple[int, ...]
    s3_size: int
    overrides: tuple[str, ...] = ()
    part_overrides: dict[str, tuple[str, ...]] = field(default_factory=dict)
    note: str = ""
    route_length_s: float = 2500.0  # the preset's route length (part_overrides may halve it)
    # CPU seconds one vehicle spends on one route of route_length_s (driving, learning, evaluating),
    # measured on this project's 2-core machine; None = not measured (no estimate printed).
    cpu_s_per_vehicle_route: float | None = None
    # ... measured per part at this scale (the run's busy CPU seconds over its vehicle-routes, summary.json),
    # which replace the estimate above: the evaluation after every route costs more on a long evaluation route.
    measured_cpu_s: dict[str, float] = field(default_factory=dict)

    def cost_cpu_s(self, run: "StudyRun") -> float | None:
        """Estimated CPU seconds of one run (vehicles x routes x route length), or None."""
        if run.part in self.measured_cpu_s:
            return run.fleet_size * run.routes * self.measured_cpu_s[run.part]
        if self.cpu_s_per_vehicle_route is None:
            return None
        length = self.route_length_s
        for o in self.part_overrides.get(run.part, ()):
            if o.startswith("scenario.route_length_s="):
                length = float(o.split("=", 1)[1])
        return run.fleet_size * run.routes * length / self.route_length_s * self.cpu_s_per_vehicle_route


SCALES: dict[str, Scale] = {
    # CI: every part, every scheme, tiny; learns nothing.
    "smoke": Scale("smoke", {"s1": 2, "s2": 2, "s3": 2}, s2_sizes=(1, 2), s3_size=3,
                   note="preset=smoke: 300 s routes, 2x32 nets; exercises the study, learns nothing"),
    # This machine (2 cores): the quick preset's learner, 30 training routes of 1,250 s in every part
    # (two updates per route: 60 updates, where the quick preset's 20-route runs peak), the fleet sizes
    # that carry the claims. docs/results.md gives the wall time measured for each part.
    "study": Scale("quick", {"s1": 30, "s2": 30, "s3": 30}, s2_sizes=(1, 5, 10), s3_size=6,
                   # the evaluation after every route with the greedy policy only (the claims use it):
                   # the evaluation routes are longer than these training routes (S-I's 20,474 steps)
                   part_overrides={p: ("scenario.route_length_s=1250", "fleet.update_interval_s=625",
                                       "fleet.eval_stochastic=false")
                                   for p in ("s1", "s2", "s3", "ablation")},
                   note="preset=quick (20 batches of 512 per update, 3x128 nets), 30 routes of 1,250 s, "
                        "greedy evaluation only",
                   # 35-40 s per route for 5 vehicles, two runs side by side (benchmarks/learning.py, Dec 2026)
                   cpu_s_per_vehicle_route=7.5,
                   # benchmarks/results/study_pre_rollback/s3_adaptation/individual_n6_s0/summary.json: 1,703 CPU s
                   # over 180 vehicle-routes, with the stochastic evaluation too (an upper bound now)
                   measured_cpu_s={"s3": 9.5}),
    # The paper's Appendix B and its route counts; for a cluster.
    "paper": Scale("paper", {"s1": 100, "s2": 100, "s3": 60}, s2_sizes=(1, 2, 3, 5, 7, 10), s3_size=15,
                   note="preset=paper: the paper's Appendix B and route counts"),
}
PARTS = ("s1", "s2", "s3", "ablation")
# The ablations the paper lacks (issue "The paper's study"), on Scenario II at N = 5, each against the
# plain run of the same scheme and seed: no free band around the group policy (eps_g = 0, the plain
# Eq. (agent)), the group policy distilled without advantage weighting (zeta = 1), and the
# paper-faithful learner, without the anchor trust region (ours, not the paper's), for both schemes.
ABLATIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "eps_g0": ("shared", ("agent.group_kl_tolerance_discrete=0", "agent.group_kl_tolerance_continuous=0")),
    "zeta1": ("shared", ("sharing.advantage_weighting=false",)),
    "anchor0": ("shared", ("agent.anchor_kl_continuous=0", "agent.anchor_kl_discrete=0")),
    "anchor0-ind": ("individual", ("agent.anchor_kl_continuous=0", "agent.anchor_kl_discrete=0")),
}
ALL_SCHEMES = ("individual", "shared", "impala", "modified_impala")


@dataclass(frozen=True)
class StudyRun:
    """One fleet run of the study."""

    part: str
    scenario: str
    scheme: str
    fleet_size: int
    seed: int
    routes: int
    extra: tuple[str, ...] = field(default=())
    variant: str = ""  # an ablation: RunConfig.variant, and part of the folder name

    @property
    def name(self) -> str:
        scheme = f"{self.scheme}-{self.variant}" if self.variant else self.scheme
        return f"{self.scenario}/{scheme}_n{self.fleet_size}_s{self.seed}"

    def overrides(self, scale: Scale) -> list[str]:
        return [f"preset={scale.preset}", f"scenario={self.scenario}", f"algo={self.scheme}",
                f"fleet.size={self.fleet_size}", f"fleet.num_routes={self.routes}", f"seed={self.seed}",
                *scale.overrides, *scale.part_overrides.get(self.part, ()),
                *([f"variant={self.variant}"] if self.variant else []), *self.extra]


def study_runs(scale: Scale, parts: Sequence[str] = PARTS, seeds: Sequence[int] = (0, 1, 2)) -> list[StudyRun]:
    """Every run the claims of paper Section 5 need, part by part (issue "The paper's study"):
    - s1: single_route and s1_diverse, 5 vehicles, all four schemes;
    - s2: s2_suburban, individual and shared at every size of the scale, modified IMPALA at the largest
      (the claim "sits between" is made at N = 10);
    - s3: s3_adaptation, individual, shared and modified IMPALA at the scale's S3 size;
    - ablation: s2_suburban at N = 5 with each of ABLATIONS (compare with the s2 run of its scheme)."""
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise ConfigError(f"parts={list(parts)!r}: expected some of {list(PARTS)}")
    runs: list[StudyRun] = []
    for seed in seeds:
        if "s1" in parts:
            for scen in ("single_route", "s1_diverse"):
                runs += [StudyRun("s1", scen, s, 5, seed, scale.routes["s1"]) for s in ALL_SCHEMES]
        if "s2" in parts:
            for n in scale.s2_sizes:
                runs += [StudyRun("s2", "s2_suburban", s, n, seed, scale.routes["s2"]) for s in ("individual", "shared")]
            runs.append(StudyRun("s2", "s2_suburban", "modified_impala", max(scale.s2_sizes), seed, scale.routes["s2"]))
        if "s3" in parts:
            runs += [StudyRun("s3", "s3_adaptation", s, scale.s3_size, seed, scale.routes["s3"])
                     for s in ("individual", "shared", "modified_impala")]
        if "ablation" in parts:
            n = 5 if 5 in scale.s2_sizes else max(scale.s2_sizes)
            runs += [StudyRun("ablation", "s2_suburban", scheme, n, seed, scale.routes["s2"], extra=o,
                              variant=v.removesuffix("-ind"))
                     for v, (scheme, o) in ABLATIONS.items()]
    # Seeds innermost would finish one configuration's seeds first; seeds outermost (this order) gives
    # a complete first seed of every part early, so a stopped study already says something.
    return runs


def is_done(run: StudyRun, results: Path) -> bool:
    """A run is done when its tables were collected (collect() copies only finished runs)."""
    return (results / run.name / DONE_FILE).is_file()


def finished(run_dir: Path) -> bool:
    """The fleet runner writes summary.json also when it is interrupted (`"interrupted": true`)."""
    try:
        summary = json.loads((run_dir / DONE_FILE).read_text())
    except (OSError, ValueError):
        return False
    return not summary.get("interrupted", False)


def collect(run_dir: Path, dest: Path) -> None:
    """Copy a finished run's small tables to dest, all or nothing (dest appears with every file or not at all)."""
    missing = [f for f in ("metrics.parquet", DONE_FILE) if not (run_dir / f).is_file()]
    if missing or not finished(run_dir):
        raise ConfigError(f"run folder {str(run_dir)!r}: expected a finished run (metrics.parquet and a "
                          f"summary.json without \"interrupted\": true; missing: {missing})")
    tmp = dest.with_name(f".{dest.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    for f in RESULT_FILES:
        if (run_dir / f).is_file():
            (tmp / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(run_dir / f, tmp / f)
    shutil.rmtree(dest, ignore_errors=True)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp.rename(dest)


def train_command(run: StudyRun, scale: Scale, run_dir: Path, ray_mode: str) -> list[str]:
    cmd = [sys.executable, "-m", "fleet_ray.train", *run.overrides(scale), f"ray={ray_mode}",
           f"hydra.run.dir={run_dir}"]
    if (run_dir / "checkpoints").is_dir():
        cmd.append("resume=true")  # an interrupted run continues where its checkpoints left it
    return cmd


def measured_costs(done: Sequence[StudyRun], results: Path) -> dict[str, float]:
    """Per part, the CPU seconds per vehicle-route its finished runs spent (their summary.json's
    busy_cpu_s over their rows), where at least one has finished: the cost table's measured figure."""
    spent: dict[str, list[float]] = {}
    for run in done:
        try:
            summary = json.loads((results / run.name / DONE_FILE).read_text())
            cpu, rows = float(summary["busy_cpu_s"]), int(summary["rows"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if rows > 0 and cpu > 0:
            acc = spent.setdefault(run.part, [0.0, 0.0])
            acc[0], acc[1] = acc[0] + cpu, acc[1] + rows
    return {part: cpu / rows for part, (cpu, rows) in spent.items()}


def cost_table(runs: Sequence[StudyRun], scale: Scale) -> list[str]:
    """Per part: runs, vehicle-routes, the route length, the measured CPU s per vehicle-route (scaled to
    the part's route length) and the estimated CPU hours, as aligned text lines."""
    lines = [f"{'part':<9}{'runs':>6}{'vehicle-routes':>16}{'route s':>9}{'CPU s / vehicle-route':>23}{'CPU h':>8}"
             "  (CPU s per vehicle-route measured, or estimated from the route length)"]
    for part in PARTS:
        rs = [r for r in runs if r.part == part]
        if not rs:
            continue
        vr = sum(r.fleet_size * r.routes for r in rs)
        cpu = sum(scale.cost_cpu_s(r) or 0.0 for r in rs)
        length = next((float(o.split("=", 1)[1]) for o in scale.part_overrides.get(part, ())
                       if o.startswith("scenario.route_length_s=")), scale.route_length_s)
        how = "measured" if part in scale.measured_cpu_s else "estimated"
        lines.append(f"{part:<9}{len(rs):>6}{vr:>16}{length:>9.0f}{cpu / vr:>23.2f}{cpu / 3600:>8.2f}  {how}")
    return lines


def run_study(runs: Sequence[StudyRun], scale: Scale, scale_name: str, outputs: Path, results: Path,
              ray_mode: str = "local", jobs: int = 1, dry_run: bool = False, log=print) -> int:
    """Run every unfinished run, `jobs` at a time, in the order given; returns 0, or the exit status
    of the first run that failed (no new run starts after a failure; the folders of failed and
    unfinished runs keep their checkpoints, and a re-run of the study continues them)."""
    out_root, res_root = outputs / f"study_{scale_name}", results / scale_name
    todo = [r for r in runs if not is_done(r, res_root)]
    # the cost of a part measured on its finished runs replaces the scale's figure for it
    scale = replace(scale, measured_cpu_s={**scale.measured_cpu_s,
                                           **measured_costs([r for r in runs if is_done(r, res_root)], res_root)})
    log(f"study scale={scale_name} ({scale.note}): {len(runs)} runs, {len(runs) - len(todo)} done, "
        f"{len(todo)} to run, {jobs} at a time; results in {res_root}")
    costs = [scale.cost_cpu_s(r) for r in todo]
    if todo and None not in costs:
        for line in cost_table(todo, scale):
            log(line)
        cpu_h = sum(costs) / 3600
        log(f"estimated {cpu_h:.1f} CPU hours, about {cpu_h / jobs:.1f} h of wall time with {jobs} at a time "
            "(from the measured cost per vehicle-route on a 2-core machine)")
    if dry_run:
        for k, run in enumerate(todo, 1):
            log(f"[{k}/{len(todo)}] {run.name}: {' '.join(train_command(run, scale, out_root / run.name, ray_mode)[1:])}")
        return 0
    t_start = time.monotonic()
    pending = list(enumerate(todo, 1))
    active: list[tuple[int, StudyRun, subprocess.Popen, float]] = []
    failed = 0
    finished = 0
    while pending or active:
        while pending and len(active) < jobs and not failed:
            k, run = pending.pop(0)
            cmd = train_command(run, scale, out_root / run.name, ray_mode)
            log(f"[{k}/{len(todo)}] start {run.name}: {' '.join(cmd[1:])}")
            active.append((k, run, subprocess.Popen(cmd), time.monotonic()))
        if not active:
            break
        time.sleep(0.5)
        for item in list(active):
            k, run, proc, t0 = item
            rc = proc.poll()
            if rc is None:
                continue
            active.remove(item)
            if rc != 0:
                log(f"[{k}/{len(todo)}] {run.name} failed (exit {rc}); its folder {out_root / run.name} is kept, "
                    "and a re-run of the study continues it")
                failed = failed or rc
                continue
            collect(out_root / run.name, res_root / run.name)
            finished += 1
            elapsed = time.monotonic() - t_start
            left = len(todo) - finished
            log(f"[{k}/{len(todo)}] {run.name} done in {(time.monotonic() - t0) / 60:.1f} min; "
                f"{finished}/{len(todo)} in {elapsed / 60:.1f} min, about {elapsed / finished * left / 60:.0f} min to go")
    return failed


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m fleet_ray.study", description=(
        "Run the paper's study (Scenarios I-III x schemes x seeds), skipping finished runs."))
    p.add_argument("--scale", choices=sorted(SCALES), default="study")
    p.add_argument("--parts", nargs="+", default=list(PARTS), help=f"some of {list(PARTS)} (default: all)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--ray", choices=["local", "serial", "cluster"], default="local", dest="ray_mode",
                   help="how each run's fleet runs (ray=...): local Ray (default), serial, or the cluster it is submitted to")
    p.add_argument("--outputs", default="outputs", help="run folders (checkpoints, TensorBoard)")
    p.add_argument("--results", default="results", help="where the finished runs' small tables are kept")
    p.add_argument("--jobs", type=int, default=1,
                   help="runs at a time on this machine (2 on 2 cores with --ray serial; default 1)")
    p.add_argument("--dry-run", action="store_true", help="list the runs still to do, run nothing")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        scale = SCALES[args.scale]
        if len(set(args.seeds)) != len(args.seeds) or any(s < 0 for s in args.seeds):
            raise ConfigError(f"seeds={args.seeds!r}: expected distinct integers >= 0")
        runs = study_runs(scale, args.parts, args.seeds)
        if args.jobs < 1:
            raise ConfigError(f"jobs={args.jobs!r}: expected an integer >= 1")
    except ConfigError as exc:
        print(f"fleet_ray.study: {exc}", file=sys.stderr)
        return 2
    return run_study(runs, scale, args.scale, Path(args.outputs), Path(args.results), args.ray_mode, args.jobs, args.dry_run)


if __name__ == "__main__":
    sys.exit(main())
