"""The rule-based baseline beside the fleet (issue 31, item 4): the shipped controller's and the tuned
table's figures on the run's evaluation route, computed once per run, in reference.json, summary.json,
the end-of-run table and TensorBoard; a final evaluation that collided is said in one line."""
from __future__ import annotations

import dataclasses
import importlib
import json

import pytest

from fleet_config import tiny_config
from fleet_ray.env import OEMController, evaluate
from fleet_ray.env.oem import SHIPPED, TUNED
from fleet_ray.fleet.outputs import RunOutputs, summary_table
from fleet_ray.logging.writers import METRIC_COLUMNS
from fleet_ray.routes import build_scenario
from fleet_ray.validation import ConfigError

run_mod = importlib.import_module("fleet_ray.fleet.run")  # the package's `run` is the function
METRICS = ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km", "collisions")


def _tb_scalars(tb_dir) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[tuple[int, float]]] = {}
    for events in tb_dir.glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return out


def test_the_run_reports_the_shipped_and_tuned_controllers_once_and_resume_reads_them_back(tmp_path, bc_cache,
                                                                                          monkeypatch, capsys):
    cfg = tiny_config("individual", bc_cache, num_routes=1)
    route = build_scenario(cfg.scenario, cfg.fleet.size).eval_route
    expected = {name: evaluate(OEMController(cfg.env, cal), route, cfg.env) for name, cal in
                (("shipped", SHIPPED), ("tuned", TUNED))}
    calls = []
    monkeypatch.setattr(run_mod, "evaluate", lambda *a, **k: calls.append(a[1].name) or evaluate(*a, **k))

    summary = run_mod.run(cfg, tmp_path)
    assert calls == [route.name, route.name]  # one deterministic evaluation per reference controller
    for name in ("shipped", "tuned"):
        assert summary[name] == pytest.approx({k: float(v) for k, v in expected[name].items()})
    assert summary["eval_route"] == {"name": route.name, "duration_s": route.duration_s,
                                     "steps": int(round(route.duration_s / cfg.env.dt))}
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["shipped"] == summary["shipped"] and on_disk["tuned"] == summary["tuned"]
    table = capsys.readouterr().out
    shipped_line = next(line for line in table.splitlines() if line.startswith("shipped controller"))
    assert shipped_line.split()[2:] == [f"{expected['shipped'][k]:.4f}" for k in METRICS]
    assert any(line.startswith("tuned table") for line in table.splitlines())
    assert f"last evaluation on {route.name} ({route.duration_s:,.0f} s" in table
    scalars = _tb_scalars(tmp_path / "tb")
    assert scalars["reference/shipped/reward_per_step"] == [(0, pytest.approx(expected["shipped"]["reward_per_step"]))]
    assert scalars["reference/tuned/mpg"] == [(0, pytest.approx(expected["tuned"]["mpg"]))]

    # resume: the figures the run started with are read back, not evaluated again
    stored = json.loads((tmp_path / "reference.json").read_text())
    stored["shipped"]["reward_per_step"] = -9.0
    (tmp_path / "reference.json").write_text(json.dumps(stored))
    calls.clear()
    resumed = run_mod.run(dataclasses.replace(cfg, resume=True), tmp_path, quiet=True)
    assert calls == [] and resumed["shipped"]["reward_per_step"] == -9.0


def test_a_resume_on_another_evaluation_route_or_with_a_broken_reference_file_is_refused(tmp_path):
    cfg = dataclasses.replace(tiny_config("individual", tmp_path), resume=True)
    route = build_scenario(cfg.scenario, cfg.fleet.size).eval_route
    path = tmp_path / "reference.json"
    path.write_text(json.dumps({"eval_route": {"name": "car_wltc"}, "shipped": {}, "tuned": {}}))
    with pytest.raises(ConfigError, match=rf"eval_route='{route.name}': expected the route this run started on, 'car_wltc'"):
        run_mod.reference_figures(cfg, route, tmp_path)
    path.write_text("{half")
    with pytest.raises(ConfigError, match="reference.json: unreadable"):
        run_mod.reference_figures(cfg, route, tmp_path)
    assert path.read_text() == "{half"  # nothing rewritten


def _row(vehicle: int, route_idx: int, collisions: int) -> dict:
    row = {k: 0.0 for k in METRIC_COLUMNS}
    row.update(vehicle=vehicle, route_idx=route_idx, collisions=collisions, route_name="r", group_version=-1,
               policy_lag=0, reward_per_step=-0.3, mpg=6.9)
    return row


def test_a_final_evaluation_that_collided_is_said_in_one_line(tmp_path):
    cfg = tiny_config("individual", tmp_path, size=3)
    outputs = RunOutputs(cfg, tmp_path, reference={"shipped": {k: 0.0 for k in METRICS}})
    # vehicle 0 collided on route 0 only (not its last), vehicles 1 and 2 on their last evaluation
    for v, collided in ((0, (1, 0)), (1, (0, 1)), (2, (1, 1))):
        for r, c in enumerate(collided):
            outputs.on_route(_row(v, r, c), [])
    summary = outputs.finish()
    assert summary["final_collisions"] == [1, 2]
    warnings = [line for line in summary_table(summary).splitlines() if "collision" in line and "warning" in line]
    assert warnings == ["warning: the final evaluation of 2 of 3 vehicles ended in a collision with the lead vehicle "
                        "(vehicles 1, 2): their figures cover the route only up to it"]
    assert "warning" not in summary_table(dict(summary, final_collisions=[]))
