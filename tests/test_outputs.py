"""Numbers labelled as what they are (issue 31, item 5): the evaluation route's seconds and steps, the
group update's every timed part in timings.parquet, the coordinator's wall time in TensorBoard, and
HParams with the keys a sweep varies."""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pandas as pd
import pytest

from fleet_config import tb_hparams, tiny_config
from fleet_ray import evaluation
from fleet_ray.fleet.outputs import RunOutputs
from fleet_ray.logging.writers import TIMING_COLUMNS, sweep_hparams
from fleet_ray.routes.route import Route

IDENTITY = {"algo", "variant", "seed", "scenario.name", "fleet.size", "fleet.num_routes"}


def test_the_evaluation_route_is_described_in_seconds_and_steps():
    route = Route("truck_regional_delivery_18t", np.full(1601, 10.0))  # 1 Hz: 1,600 s
    assert evaluation.describe_route(route, 0.5) == "route truck_regional_delivery_18t: 1,600 s, 3,200 steps of 0.5 s"
    assert evaluation.describe_route(route, 1.0).endswith(": 1,600 s, 1,600 steps of 1 s")


def test_fleet_ray_eval_prints_the_routes_true_seconds(tmp_path, monkeypatch, capsys):
    """fleet-ray-eval printed `route … (3200 s)`: the OEM trace's steps, at Δt = 0.5 s twice the seconds."""
    route, dt = Route("r", np.full(1601, 10.0)), 0.5
    table = pd.DataFrame([{"controller": "oem", "reward_per_step": -0.3, "mpg": 6.9, "accel_rmse": 0.1,
                           "shifts_per_km": 2.6, "fuel_g": 1.0, "distance_km": 16.0, "collisions": 0,
                           "checkpoint": ""}])
    traces = pd.DataFrame({"controller": ["oem"] * 3200, "route": ["r"] * 3200})
    monkeypatch.setattr(evaluation, "parse_args", lambda argv: (tmp_path, {}))
    monkeypatch.setattr(evaluation, "evaluate_run",
                        lambda run_dir, opts: (table, traces, tmp_path / "out", evaluation.describe_route(route, dt)))
    monkeypatch.setattr(evaluation, "write_outputs", lambda table, traces, out: [])
    assert evaluation.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "route r: 1,600 s, 3,200 steps of 0.5 s" and "(3200 s)" not in out


GROUP_DIAG = dict(kind="group_update", n_agents=2, t_total_s=1.0, t_batch_sampling_s=0.11, t_agent_targets_s=0.29,
                  t_advantage_weights_s=0.05, t_loss_s=0.2, t_backward_s=0.2, t_optimizer_step_s=0.1,
                  t_diagnostics_s=0.05, bytes_received=100, bytes_sent=10, version=1)


def test_timings_carry_every_timed_part_and_tensorboard_the_wall_time_since_start(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = tiny_config("shared", tmp_path)
    outputs = RunOutputs(cfg, tmp_path)
    outputs.on_coordinator(dict(GROUP_DIAG, wall_clock_s=outputs.t0 + 12.5))
    outputs.tb.close()
    t = pd.read_parquet(tmp_path / "timings.parquet")
    assert t.loc[0, "t_agent_targets_s"] == pytest.approx(0.29) and t.loc[0, "t_diagnostics_s"] == pytest.approx(0.05)
    parts = ["t_batch_sampling_s", "t_agent_targets_s", "t_advantage_weights_s", "t_loss_s", "t_backward_s",
             "t_optimizer_step_s", "t_diagnostics_s"]
    assert t.loc[0, parts].sum() == pytest.approx(t.loc[0, "t_total_s"])
    assert t.loc[0, "wall_clock_s"] == pytest.approx(outputs.t0 + 12.5)  # float64 Unix time, to the microsecond
    acc = EventAccumulator(str(next((tmp_path / "tb").glob("events.out.tfevents.*"))), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert "coordinator/wall_clock_s" not in tags  # Unix time as float32: 128 s steps
    assert acc.Scalars("coordinator/wall_time_s")[0].value == pytest.approx(12.5, abs=1e-3)


def test_a_resumed_run_reads_timings_written_before_the_new_columns(tmp_path):
    cfg = tiny_config("shared", tmp_path)
    old = {c: 0.0 for c in TIMING_COLUMNS if c not in ("t_agent_targets_s", "t_diagnostics_s")}
    old.update(run_id="r", kind="group_update", vehicle=-1, index=0, n_agents=2, bytes_received=0, bytes_sent=0)
    pd.DataFrame([old]).to_parquet(tmp_path / "timings.parquet")
    outputs = RunOutputs(dataclasses.replace(cfg, resume=True), tmp_path)
    outputs.on_coordinator(dict(GROUP_DIAG, wall_clock_s=time.time()))
    outputs.tb.close()
    t = pd.read_parquet(tmp_path / "timings.parquet")
    assert len(t) == 2 and math.isnan(t.loc[0, "t_agent_targets_s"]) and t.loc[1, "t_agent_targets_s"] == 0.29


def test_hparams_hold_the_runs_identity_and_what_its_command_line_set(tmp_path):
    """HParams listed 115 config leaves (physics constants included); now the keys a sweep varies."""
    cfg = tiny_config("shared", tmp_path)
    (tmp_path / ".hydra").mkdir()
    (tmp_path / ".hydra" / "overrides.yaml").write_text(
        "- preset=smoke\n- fleet.size=2\n- agent.actor_lr=0.001\n- '+env.reward={fuel_rate: 2.0}'\n"
        "- ray=serial\n- ray.max_restarts=1\n- hydra.run.dir=x\n- bc_cache_dir=/tmp/bc\n")
    outputs = RunOutputs(cfg, tmp_path)
    outputs.finish()
    hparams, _ = tb_hparams(tmp_path / "tb")
    reward_leaves = {f"env.reward.{k}" for k in ("accel_error", "fuel_rate", "shift", "torque", "power_reserve")}
    assert set(hparams) == IDENTITY | {"preset", "agent.actor_lr"} | reward_leaves
    assert hparams["preset"] == "smoke" and hparams["agent.actor_lr"] == pytest.approx(cfg.agent.actor_lr)
    assert not any(k.startswith(("env.dt", "env.drag", "ray", "hydra")) for k in hparams)
    assert set(sweep_hparams(cfg)) == IDENTITY  # started from Python: no overrides
