"""benchmarks/learning.py's state between routes: a stopped run goes on from its last finished route
with the rows of an uninterrupted one, and a state saved with another config is refused by name."""
from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import pytest

from fleet_config import tiny_config
from fleet_ray.routes import build_scenario

REPO = Path(__file__).resolve().parents[1]


def bench():
    spec = importlib.util.spec_from_file_location("bench_learning", REPO / "benchmarks" / "learning.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def config(bc_cache: Path):
    """Two shared vehicles, two routes, validated every route (its best policy travels in the state)."""
    cfg = tiny_config("shared", bc_cache, num_routes=2, short_eval=True)
    return dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, validation_every=1, rollback_tolerance=0.0))


def without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in rows]


class Stop(Exception):
    pass


def stop_at_route(n: int):
    """A log that stops the run as route n's line is printed (before that route's state is saved)."""
    def log(msg: str) -> None:
        if msg.strip().startswith(f"route {n:3d}:"):
            raise Stop
    return log


@pytest.fixture(scope="module")
def stopped_and_resumed(tmp_path_factory, bc_cache):
    """An uninterrupted 2-route run's rows; the same run stopped before route 1's state was saved, then
    resumed from its state file (kept after the run: run_fleet leaves it, main() removes it)."""
    lb, cfg = bench(), config(bc_cache)
    route = build_scenario(cfg.scenario, cfg.fleet.size).eval_route
    whole, _ = lb.run_fleet(cfg, route, lambda msg: None)
    state = tmp_path_factory.mktemp("learning") / "run.json.shared_s0.state.pt"
    with pytest.raises(Stop):
        lb.run_fleet(cfg, route, stop_at_route(1), state)
    stopped_with_state = state.exists()
    said: list[str] = []
    parts, _ = lb.run_fleet(cfg, route, said.append, state)
    return lb, cfg, route, state, whole, parts, said, stopped_with_state


def test_a_stopped_run_resumed_from_its_state_writes_the_rows_of_an_uninterrupted_one(stopped_and_resumed):
    _, _, _, _, whole, parts, said, stopped_with_state = stopped_and_resumed
    assert stopped_with_state
    assert any("resumed" in m and "after route 0" in m for m in said)
    assert [r["route"] for r in parts] == [-1, 0, 1]
    assert any(v.get("validation_reward_per_step") is not None for v in whole[1]["vehicles"])
    assert without_wall(parts) == without_wall(whole)


def test_a_state_saved_with_another_config_or_evaluation_route_is_refused_naming_it(stopped_and_resumed):
    lb, cfg, route, state, *_ = stopped_and_resumed
    other = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, group_kl_discrete=0.2))
    with pytest.raises(SystemExit, match=r"agent\.group_kl_discrete: 0\.6 -> 0\.2"):
        lb.run_fleet(other, route, lambda msg: None, state)
    with pytest.raises(SystemExit, match="evaluation route.*another_route"):
        lb.run_fleet(cfg, dataclasses.replace(route, name="another_route"), lambda msg: None, state)
    fewer = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, num_routes=1))
    with pytest.raises(SystemExit, match="--routes 1: expected at least the 2 routes"):
        lb.run_fleet(fewer, route, lambda msg: None, state)
    state.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit, match="unreadable"):
        lb.run_fleet(cfg, route, lambda msg: None, state)
