"""fleet.eval_stochastic: the stochastic policy's evaluation after every route, and nothing else, is
switched off (NaN stoch_* columns); the learning and the greedy evaluation are the same."""
from __future__ import annotations

import dataclasses

import pandas as pd

from fleet_config import tiny_config
from fleet_ray.fleet import run

STOCH = ["stoch_reward_per_step", "stoch_mpg", "stoch_accel_rmse", "stoch_shifts_per_km"]
GREEDY = ["reward_per_step", "mpg", "accel_rmse", "shifts_per_km", "fuel_g", "validation_reward_per_step"]


def test_the_stochastic_evaluation_can_be_left_out_without_touching_learning(tmp_path, bc_cache):
    cfg = tiny_config("individual", bc_cache, num_routes=2, size=1)
    cfg = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, validation_every=1))
    off = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, eval_stochastic=False))
    run(cfg, tmp_path / "on", quiet=True)
    run(off, tmp_path / "off", quiet=True)
    m_on = pd.read_parquet(tmp_path / "on" / "metrics.parquet").sort_values(["vehicle", "route_idx"]).reset_index(drop=True)
    m_off = pd.read_parquet(tmp_path / "off" / "metrics.parquet").sort_values(["vehicle", "route_idx"]).reset_index(drop=True)
    assert m_on[STOCH].notna().all().all()
    assert m_off[STOCH].isna().all().all()
    assert len(m_off) == len(m_on) == 2
    pd.testing.assert_frame_equal(m_on[GREEDY], m_off[GREEDY])
