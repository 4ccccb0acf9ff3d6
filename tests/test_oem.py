"""The rule-based OEM controller: drives every shipped cycle, and its shift/torque rules."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fleet_ray.env import EnvConfig, OEMController, PowertrainEnv, evaluate
from fleet_ray.env.oem import REFERENCE, SHIPPED, Calibration
from fleet_ray.validation import ConfigError
from fleet_ray.routes import list_cycles, load_cycle


@pytest.fixture(scope="module")
def oem() -> OEMController:
    return OEMController()


@pytest.mark.parametrize("mass", [8000.0, 24000.0])
def test_oem_drives_every_shipped_cycle_without_collision(oem, mass):
    # all 41 shipped cycles (21 truck, 6 bus, 14 car) at both ends of the mass range;
    # the per-cycle table is in docs/simulator.md (benchmarks/oem_table.py prints it)
    for name in list_cycles():
        res = evaluate(oem, load_cycle(name), mass_kg=mass)
        assert res["collisions"] == 0, (name, mass)
        assert all(math.isfinite(v) for v in res.values()), (name, res)
        assert 2.0 < res["mpg"] < 15.0, (name, res["mpg"])
        assert res["accel_rmse"] < 0.5, (name, res["accel_rmse"])
        assert res["shifts_per_km"] < 70.0, (name, res["shifts_per_km"])
        assert -1.0 < res["reward_per_step"] < 0.0


@pytest.mark.parametrize("mass", [8000.0, 24000.0])
def test_oem_drives_graded_cycles_when_braking_bound_is_raised(mass):
    # with road grade, 18 kN*m cannot hold a 24-t truck behind a lead stopping at 1 m/s^2 on the
    # urban cycle's 7.5 % descents (docs/simulator.md, "Road grade"); 30 kN*m can
    cfg = EnvConfig(use_grade=True, max_wheel_torque_nm=30000.0)
    for name in ("truck_urban_delivery_18t", "truck_regional_delivery_18t", "truck_long_haul_18t", "bus_coach_13m"):
        res = evaluate(OEMController(cfg), load_cycle(name), cfg, mass_kg=mass)
        assert res["collisions"] == 0 and res["accel_rmse"] < 0.5, (name, res)


def test_oem_tracks_well_at_the_nominal_mass(oem):
    res = evaluate(oem, load_cycle("truck_regional_delivery_18t"))  # eval mass = OEM nominal mass
    assert res["accel_rmse"] < 0.15 and res["shifts_per_km"] < 5.0


def test_oem_actions_are_in_the_action_space(oem):
    env = PowertrainEnv(load_cycle("truck_urban_delivery_18t"))
    obs, _ = env.reset(seed=1)
    for _ in range(400):
        action = oem(obs)
        assert env.action_space.contains(action)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break


def test_shift_table_rules():
    cfg, oem = EnvConfig(), OEMController(calibration=REFERENCE)
    assert oem.gear_change(0.0, 0.5, 6) == -1  # stopped in 6th: go down
    assert oem.gear_change(0.0, 0.5, 1) == 0  # first gear is the floor
    assert oem.gear_change(22.0, 0.0, 10) == 0  # cruising in top gear
    assert oem.gear_change(3.5, 1.0, 2) == 1  # ~1,900 rpm in 2nd under full demand: up
    assert oem.gear_change(3.0, 1.0, 2) == 0  # ~1,650 rpm: hold under full demand (upshift at 1,750)
    assert oem.gear_change(3.0, 0.0, 2) == 1  # ... but up when cruising (upshift at 1,350)
    assert oem.gear_change(5.0, 0.0, 9) == -1  # lugging: down
    assert cfg.idm_max_accel == 1.0


def test_torque_follows_demand_and_saturates(oem):
    cruise = oem.wheel_torque(20.0, 0.0, 0.0, 0.0, 10)
    assert cruise > 0  # road load feed-forward
    assert oem.wheel_torque(20.0, 0.0, 0.5, 0.5, 10) > cruise
    assert oem.wheel_torque(20.0, 0.0, -2.0, -2.0, 10) < 0
    assert oem.wheel_torque(20.0, 0.0, -6.0, -6.0, 10) == -EnvConfig().max_wheel_torque_nm
    tq, shift = oem.act(np.array([20.0, 0.0, 0.2, 10, 0.2, 10], np.float32))
    assert tq.dtype == np.float32 and tq.shape == (1,) and shift in (0, 1, 2)


def test_shipped_calibration_holds_gears_longer_than_the_reference():
    shipped, ref = OEMController(calibration=SHIPPED), OEMController(calibration=REFERENCE)
    # ~1,550 rpm in 6th while cruising: the reference table upshifts (1,350), the shipped one holds (1,750)
    v = 1550.0 / ref._rpm_per_mps[6]
    assert ref.gear_change(v, 0.0, 6) == 1 and shipped.gear_change(v, 0.0, 6) == 0
    route = load_cycle("truck_regional_delivery_18t")
    assert evaluate(shipped, route)["mpg"] < evaluate(ref, route)["mpg"]


@pytest.mark.parametrize("bad", [dict(upshift_rpm=(500.0, 1500.0)), dict(downshift_rpm=(1400.0, 1500.0)),
                                 dict(feedback_gain=-0.1)])
def test_calibration_rejects_bad_values(bad):
    kw = dict(upshift_rpm=(1350.0, 1750.0), downshift_rpm=(950.0, 1150.0), feedback_gain=0.25) | bad
    with pytest.raises(ConfigError, match=next(iter(bad))):
        Calibration(**kw)
