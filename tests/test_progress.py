"""What a run shows while it starts (issue 31, item 6): a line per start-up phase on stderr before
the bar, and a bar whose unit is what it counts (vehicle-routes, not routes)."""
from __future__ import annotations

import io
import re

import pytest

from fleet_ray.fleet import run
from fleet_ray.fleet.progress import UNIT, Progress
from fleet_config import tiny_config

PHASE = re.compile(r"^fleet-ray \[\s*\d+\.\d s\] (.*)$")


def _phases(err: str) -> list[str]:
    lines = err.replace("\r", "\n").splitlines()
    return [m.group(1) for m in map(PHASE.match, lines) if m]


def test_progress_prints_a_line_per_phase_then_a_bar_over_vehicle_routes():
    out = io.StringIO()
    p = Progress(total=6, desc="shared N=3", file=out, training_line="training: 3 vehicles x 2 routes = 6 vehicle-routes")
    p.phase("starting policy: cloning")
    p.phase("starting Ray")
    assert p.bar is None  # no bar at 0 % while the run starts
    p.training()
    p.route_done({"vehicle": 2, "route_idx": 0, "reward_per_step": -0.3, "mpg": 6.9})
    p.close()
    text = out.getvalue()
    phases = _phases(text)
    assert phases[:2] == ["starting policy: cloning", "starting Ray"]
    assert phases[2].startswith("training: 3 vehicles x 2 routes = 6 vehicle-routes (start-up took ")
    assert "1/6 [" in text and f"{UNIT}" in text and "vehicle=2, route=0" in text

    quiet = io.StringIO()
    q = Progress(total=2, file=quiet, quiet=True)
    q.phase("x")
    q.training()
    q.route_done({"vehicle": 0, "route_idx": 0, "reward_per_step": 0.0, "mpg": 1.0})
    q.close()
    assert quiet.getvalue() == "" and len(q.phases) == 2 and q.phases[1].startswith("training")


def test_a_serial_run_says_each_start_up_phase_and_counts_vehicle_routes(tmp_path, bc_cache, capsys):
    cfg = tiny_config("shared", bc_cache, mode="serial")  # 2 vehicles x 2 routes
    run(cfg, tmp_path / "run")
    err = capsys.readouterr().err
    phases = _phases(err)
    assert [p.split(":")[0].split(" (")[0] for p in phases] == [
        "routes of scenario single_route", "starting policy", "reference",
        "building 2 vehicles and the coordinator", "training"], phases
    assert phases[1].startswith(("starting policy: cloning the shipped controller",
                                 "starting policy: reading the clone of the shipped controller"))
    assert "on the evaluation route " in phases[2]
    assert phases[-1].startswith("training: 2 vehicles x 2 routes = 4 vehicle-routes (start-up took ")
    bar = err.replace("\r", "\n")
    assert "4/4 [" in bar and ("vehicle-route/s" in bar or "s/vehicle-route" in bar)
    assert not re.search(r"\d(s/route|route/s)\b", bar)  # the old unit, which counted vehicle-routes as routes
    # the phase lines come before the bar's first draw
    assert bar.index("training: 2 vehicles") < bar.index("0/4 [")


def test_the_cache_decides_what_the_starting_policy_line_says(tmp_path, bc_cache):
    from fleet_ray.fleet.run import initial_policy, starting_policy_phase

    cfg = tiny_config("shared", tmp_path / "empty_cache")
    assert starting_policy_phase(cfg).startswith("starting policy: cloning the shipped controller (400 steps, 2 epochs)")
    cfg = tiny_config("shared", bc_cache)
    initial_policy(cfg)  # cached now (the session's cache)
    assert starting_policy_phase(cfg).startswith("starting policy: reading the clone")


@pytest.mark.ray
def test_a_ray_run_says_it_starts_ray_and_the_actors(tmp_path, bc_cache, capsys):
    cfg = tiny_config("shared", bc_cache, mode="local", num_routes=1)
    run(cfg, tmp_path / "run")
    phases = _phases(capsys.readouterr().err)
    heads = [p.split(" (")[0].split(":")[0] for p in phases]
    assert heads[:3] == ["routes of scenario single_route", "starting policy", "reference"], phases
    assert heads[3] in ("starting Ray", "Ray")
    assert phases[4].startswith("starting 2 vehicle actors (") and "and the coordinator actor" in phases[4]
    assert phases[5].startswith("training: 2 vehicles x 1 route = 2 vehicle-routes")
