"""The fleet: checkpoints, the serial runner for every scheme, resume, reproducibility."""
from __future__ import annotations

import logging
import pandas as pd
import pytest
import torch

from fleet_ray.config import SCHEMES
from fleet_ray.schemes import scheme
from fleet_ray.fleet import run
from fleet_ray.fleet.checkpoint import CheckpointDir, CheckpointError, load
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.validation import ConfigError
from fleet_config import tb_hparams, tb_tags, tiny_config


# ----- checkpoints ----------------------------------------------------------------------
def test_checkpoint_roundtrip_keeps_last_two(tmp_path):
    d = CheckpointDir(tmp_path, keep=2)
    for i in range(1, 4):
        d.save(i, {"x": torch.full((3,), float(i)), "i": i})
    assert [p.name for p in d.paths()] == ["ckpt_000002.pt", "ckpt_000003.pt"]
    idx, state = d.load_latest()
    assert idx == 3 and state["i"] == 3 and torch.equal(state["x"], torch.full((3,), 3.0))


def test_truncated_checkpoint_is_a_clear_error_and_previous_is_used(tmp_path, caplog):
    d = CheckpointDir(tmp_path, keep=2)
    d.save(1, {"i": 1})
    newest = d.save(2, {"i": 2, "w": torch.zeros(1000)})
    newest.write_bytes(newest.read_bytes()[:100])  # a crash mid-write of a non-atomic writer
    with pytest.raises(CheckpointError, match=r"ckpt_000002\.pt is unreadable"):
        load(newest)
    with caplog.at_level(logging.WARNING):
        idx, state = d.load_latest()
    assert (idx, state["i"]) == (1, 1)
    assert "falling back to the previous checkpoint" in caplog.text


class Evil:
    """Any class: weights_only loading must refuse to build it."""


def test_checkpoint_refuses_arbitrary_objects(tmp_path):
    path = tmp_path / "ckpt_000001.pt"
    torch.save({"obj": Evil()}, path)
    with pytest.raises(CheckpointError, match="unreadable"):
        load(path)


# ----- the serial fleet -------------------------------------------------------------------
@pytest.mark.parametrize("algo", SCHEMES)
def test_serial_runner_each_scheme(algo, tmp_path, bc_cache):
    cfg = tiny_config(algo, bc_cache, mode="serial")
    summary = run(cfg, tmp_path, quiet=True)
    m = pd.read_parquet(tmp_path / "metrics.parquet")
    assert len(m) == 4 and summary["rows"] == 4
    assert sorted(zip(m.vehicle, m.route_idx)) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert (m.scheme == algo).all() and m[["reward_per_step", "mpg", "accel_rmse", "shifts_per_km"]].notna().all().all()
    assert (m.collisions == 0).all()
    t = pd.read_parquet(tmp_path / "timings.parquet")
    tags = tb_tags(tmp_path / "tb")
    for k in ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km"):
        assert f"vehicle_0/{k}" in tags and f"fleet/{k}_mean" in tags and f"fleet/{k}_max" in tags
        assert f"final/{k}_mean" in tags  # the HParams plugin's metric, also a scalar
    hparams, metric_tags = tb_hparams(tmp_path / "tb")  # the run as an HParams session
    assert (hparams["algo"], hparams["fleet.size"], hparams["agent.hidden_sizes"]) == (algo, 2.0, "[32, 32]")
    assert hparams["scenario.name"] == "single_route" and not any(k.startswith("ray.") for k in hparams)
    assert {"final/reward_per_step_mean", "final/mpg_min", "final/shifts_per_km_max"} <= metric_tags
    sch = scheme(algo)
    if sch.learns_locally:  # local learning: one learner update per segment
        assert (t.kind == "learner_update").sum() == 2 * 2 * 2
        assert "vehicle_1/learner/update_time_s" in tags
    if sch.regularised_by_group:  # shared, subgroup
        g = t[t.kind == "group_update"]
        assert len(g) == 4 and (g.n_agents == 2).all() and (g.bytes_received > 0).all()
        assert "vehicle_0/learner/kl_group_c" in tags
        if algo == "shared":  # the advantage weights' effective sample size, a share of the pooled states
            assert g.zeta_ess_fraction.between(0.0, 1.0 + 1e-9).all()
        # successive group versions reach the vehicles
        assert m[m.vehicle == 0].sort_values("route_idx").group_version.tolist() == [1, 3]
    if sch.sends_experience:  # impala, modified_impala
        assert (t.kind == "central_update").sum() >= 2
    assert (tmp_path / "summary.json").exists()
    assert (tmp_path / "checkpoints" / "vehicle_1" / "ckpt_000002.pt").exists()


def test_serial_runner_same_seed_same_metrics(tmp_path, bc_cache):
    cfg = tiny_config("shared", bc_cache, mode="serial")
    run(cfg, tmp_path / "a", quiet=True)
    run(cfg, tmp_path / "b", quiet=True)
    cols = ["vehicle", "route_idx", "route_name", "reward_per_step", "mpg", "accel_rmse", "shifts_per_km", "fuel_g"]
    a = pd.read_parquet(tmp_path / "a" / "metrics.parquet")[cols]
    b = pd.read_parquet(tmp_path / "b" / "metrics.parquet")[cols]
    pd.testing.assert_frame_equal(a, b)


def test_resume_after_interrupted_run(tmp_path, bc_cache, monkeypatch):
    cfg = tiny_config("shared", bc_cache, mode="serial", num_routes=3)
    calls = {"n": 0}
    original = Vehicle.run_segment

    def crash_on_ninth(self, group=None):
        calls["n"] += 1
        if calls["n"] == 9:  # route 3 of vehicle 0, after two complete checkpointed routes
            raise RuntimeError("power cut")
        return original(self, group)

    monkeypatch.setattr(Vehicle, "run_segment", crash_on_ninth)
    with pytest.raises(RuntimeError, match="power cut"):
        run(cfg, tmp_path, quiet=True)
    monkeypatch.setattr(Vehicle, "run_segment", original)
    assert len(pd.read_parquet(tmp_path / "metrics.parquet")) == 4
    with pytest.raises(ConfigError, match="resume=true"):
        run(cfg, tmp_path, quiet=True)  # a fresh run refuses to overwrite checkpoints
    cfg.resume = True
    summary = run(cfg, tmp_path, quiet=True)
    m = pd.read_parquet(tmp_path / "metrics.parquet")
    assert len(m) == 6 and summary["rows"] == 6
    assert not m.duplicated(["vehicle", "route_idx"]).any()
