"""The gear-schedule bound (fleet_ray/env/gear_bound.py, benchmarks/gear_bound.py): DP against exhaustive
search, the bound against the repo's controllers, and bad input."""
from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from fleet_ray.env import OEMController, evaluate
from fleet_ray.env import gear_bound as gb
from fleet_ray.env.config import EnvConfig
from fleet_ray.env.oem import REFERENCE, SHIPPED, TUNED
from fleet_ray.routes.cycles import load_cycle
from fleet_ray.routes.route import Route, cut_route
from fleet_ray.routes.scenarios import SUBURBAN
from fleet_ray.validation import ConfigError

REPO = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_gear_bound", REPO / "benchmarks" / "gear_bound.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def env_gear_step(rules: gb.TransmissionRules, v: float, gear: int, last_shift: int, inhibit_left: int,
                  request: int) -> tuple[int, bool, int, int]:
    """The gear logic of PowertrainEnv.step, written out again: (gear, shifted, last shift, inhibit left)."""
    k, n = rules.rpm_per_mps, rules.n_gears
    new_gear, shift, shifted = gear + request, request + 1, False
    reverses = inhibit_left > 0 and shift - 1 == -last_shift
    if new_gear != gear and 1 <= new_gear <= n and not reverses:
        rpm_new = v * k[new_gear]
        shifted = rpm_new >= rules.upshift_floor_rpm if new_gear > gear else rpm_new <= rules.governed_rpm
    if (not shifted and rules.rev_limit_upshift and gear < n and v * k[gear] >= rules.rev_limit_rpm
            and not (inhibit_left > 0 and last_shift < 0) and v * k[gear + 1] >= rules.upshift_floor_rpm):
        new_gear, shift, shifted = gear + 1, 2, True
    if (not shifted and rules.lug_limit_downshift and gear > 1 and v * k[gear] < rules.lug_limit_rpm
            and not (inhibit_left > 0 and last_shift > 0) and v * k[gear - 1] <= rules.governed_rpm):
        new_gear, shift, shifted = gear - 1, 0, True
    if shifted:
        return new_gear, True, shift - 1, max(rules.inhibit_steps - 1, 0)
    return gear, False, last_shift, max(inhibit_left - 1, 0)


def exhaustive_best(rules: gb.TransmissionRules, speed: np.ndarray, stay: np.ndarray, shift: np.ndarray,
                    start_gear: int) -> tuple[float, int]:
    """Best total reward over every distinct gear sequence the rules allow (depth-first, no merging), and
    the number of complete sequences with a finite reward."""
    stay_l, shift_l, v_l = stay.tolist(), shift.tolist(), speed.tolist()
    n_t = len(v_l)
    best, count = -np.inf, 0

    def dfs(k: int, gear: int, last: int, left: int, acc: float) -> None:
        nonlocal best, count
        if k == n_t:
            count += 1
            best = max(best, acc)
            return
        seen = set()
        for request in (-1, 0, 1):
            out = env_gear_step(rules, v_l[k], gear, last, left, request)
            if out in seen:
                continue
            seen.add(out)
            g, shifted, last2, left2 = out
            r = (shift_l if shifted else stay_l)[k][g - 1]
            if r != -np.inf:
                dfs(k + 1, g, last2, left2, acc + r)
    dfs(0, start_gear, 0, 0, 0.0)
    return best, count


# ------------------------------------------------------------------------------------ (a) DP = exhaustive search
def test_dp_matches_exhaustive_search_on_a_synthetic_cost_table_with_every_rule_binding():
    """Four gears, an inhibit of 4 steps, speeds at which the rev limit, the lug limit, the upshift floor and
    the governed speed all bind in some gear; random rewards with some steps not drivable in some gears."""
    rules = gb.TransmissionRules(rpm_per_mps=(0.0, 300.0, 230.0, 175.0, 135.0), inhibit_steps=4)
    speed = np.array([4.0, 5.0, 6.5, 8.0, 9.5, 10.0, 11.5, 12.5, 11.0, 9.0, 7.0, 6.0, 5.5, 4.0, 3.0, 2.5, 3.5, 5.0])
    flags = gb.rpm_flags(rules, speed)
    for bit in (gb.UP_OK, gb.DOWN_OK, gb.AT_REV, gb.BELOW_LUG):
        assert (flags & bit).any() and not (flags & bit).all()
    trans = gb.transitions(rules, speed)
    rng = np.random.default_rng(0)
    sequences = 0
    for trial in range(4):
        stay = rng.normal(size=(speed.size, 4))
        shift = rng.normal(size=(speed.size, 4)) - 0.3
        stay[rng.random(stay.shape) < 0.03] = -np.inf
        shift[rng.random(shift.shape) < 0.03] = -np.inf
        for start in (1, 3):
            best, count = exhaustive_best(rules, speed, stay, shift, start)
            if not np.isfinite(best):
                with pytest.raises(ConfigError, match="trace step"):
                    gb.solve_schedule(stay, shift, trans, start)
                continue
            sched = gb.solve_schedule(stay, shift, trans, start)
            sequences += count
            assert sched.total == pytest.approx(best, abs=1e-12)
            again = gb.replay_schedule(stay, shift, trans, start, sched.gears)
            assert again.total == pytest.approx(best, abs=1e-12)
            assert np.array_equal(again.shifted, sched.shifted)
    assert sequences > 1000


def test_dp_matches_exhaustive_search_on_a_hand_made_60_step_trace_with_the_env_reward():
    """60 steps of cruise at 14 +- 3 m/s behind a steady lead, the env's reward tables; a 12 s reversal
    inhibit keeps the number of gear sequences the rules allow small enough to list them all (8,077
    when a shift step is scored as engaged: the best of them shifts up and back down)."""
    cfg = dataclasses.replace(EnvConfig(), shift_reversal_inhibit_s=12.0)
    route = Route("hand_made_cruise", np.full(31, 14.0))
    speed = 14.0 + 3.0 * np.sin(2.0 * np.pi * np.arange(61) / 60.0)
    model = gb.trace_model(route, speed, cfg)
    assert model.steps == 60
    for interruption in gb.INTERRUPTIONS:
        tables = gb.reward_tables(model, interruption)
        best, count = exhaustive_best(model.rules, speed[:-1], tables.stay, tables.shift, model.vehicle.start_gear)
        sched = gb.solve_schedule(tables.stay, tables.shift, tables.trans, model.vehicle.start_gear)
        assert count > (5000 if interruption == "ignore" else 20)
        assert sched.total == pytest.approx(best, rel=1e-12)
        if interruption == "ignore":
            assert sched.shifted.sum() == 2 and set(sched.gears) == {8, 9}
        fig = gb.schedule_figures(tables, sched)
        assert fig["reward_per_step"] * model.steps == pytest.approx(best, rel=1e-12)


# ------------------------------------------------------------------------------------ (b) no controller beats it
@pytest.fixture(scope="module")
def short_route() -> Route:
    return cut_route(load_cycle(SUBURBAN), 400, name="suburban_400s")


def test_no_controller_of_the_repo_beats_the_bound_on_its_own_trace(short_route):
    """Shipped, reference and tuned tables: on the trace each drove, its env reward <= the model's score of
    its own gears (interruption charged) <= the DP bound with it charged <= the bound (not charged); the
    model reproduces the env's fuel rate at every step that does not end at standstill."""
    veh = gb.vehicle(short_route)
    for cal in (SHIPPED, REFERENCE, TUNED):
        trace: dict[str, list] = {}
        res = evaluate(OEMController(calibration=cal), short_route, trace=trace)
        speed = np.concatenate([[veh.start_speed], trace["speed_mps"]])
        gears = np.asarray(trace["gear"], dtype=np.int64)
        assert len(set(gears)) > 3
        model = gb.trace_model(short_route, speed)
        charged = gb.reward_tables(model, "charge")
        own = gb.replay_schedule(charged.stay, charged.shift, charged.trans, veh.start_gear, gears)
        assert np.all(own.rewards >= np.asarray(trace["reward"]) - 1e-12)
        k = np.arange(model.steps)
        fuel = np.where(own.shifted, charged.shift_terms.fuel_gps[k, gears - 1],
                        charged.stay_terms.fuel_gps[k, gears - 1])
        moving = speed[1:] > 0.0
        np.testing.assert_allclose(fuel[moving], np.asarray(trace["fuel_rate_gps"])[moving], rtol=1e-9, atol=1e-9)
        bound_charged = gb.gear_bound(short_route, speed, interruption="charge").figures["reward_per_step"]
        bound = gb.gear_bound(short_route, speed).figures["reward_per_step"]
        assert res["reward_per_step"] <= own.total / model.steps + 1e-12
        assert own.total / model.steps <= bound_charged + 1e-12
        assert bound_charged <= bound + 1e-12


def test_required_torque_inverts_the_env_step(short_route):
    veh = gb.vehicle(short_route)
    rng = np.random.default_rng(1)
    v = np.concatenate([rng.uniform(0.0, 30.0, 300), np.zeros(20), rng.uniform(0.0, 0.3, 20)])
    torque = np.concatenate([rng.uniform(-18000.0, 18000.0, 300), rng.uniform(-18000.0, 3000.0, 40)])
    mass = rng.choice(np.asarray(veh.m_engaged[1:] + (veh.m_free,)), v.size)
    resist = np.full(v.size, veh.resistance(np.zeros(1))[0])
    vn = gb.heun_speed(veh, v, torque, mass, resist)
    back = gb.required_torque(veh, v, vn, mass, resist)
    moving = vn > 0.0
    np.testing.assert_allclose(back[moving], torque[moving], rtol=1e-7, atol=1e-6)
    # ending at standstill: the returned torque is the largest that still stops the truck
    np.testing.assert_allclose(gb.heun_speed(veh, v, back, mass, resist)[~moving], 0.0, atol=1e-9)
    assert np.all(back[~moving] >= torque[~moving] - 1e-6)


def test_desired_trace_meets_the_demand_and_its_bound_is_drivable(short_route):
    speed = gb.desired_trace(short_route)
    b = gb.gear_bound(short_route, speed)
    m = b.tables.model
    assert m.steps == gb.vehicle(short_route).steps and b.figures["accel_rmse"] < 0.05
    assert b.figures["reward_per_step"] > evaluate(OEMController(calibration=TUNED), short_route)["reward_per_step"]
    with pytest.raises(ConfigError, match="trace step"):  # a launch needs shifts under load
        gb.gear_bound(short_route, speed, interruption="charge")


# ------------------------------------------------------------------------------------ (c) bad input
def test_bad_input_is_refused_naming_the_value(short_route):
    with pytest.raises(ConfigError, match=r"speed=.*shape \(0,\)"):
        gb.trace_model(short_route, [])
    with pytest.raises(ConfigError, match=r"speed=.*nan.*index 3"):
        gb.trace_model(short_route, [0.0, 0.5, 1.0, float("nan"), 1.0])
    with pytest.raises(ConfigError, match=r"speed\[0\]=4.0"):
        gb.trace_model(short_route, [4.0, 4.0])
    with pytest.raises(ConfigError, match=r"speed='900 values': expected at most 799"):
        gb.trace_model(short_route, np.zeros(900))
    with pytest.raises(ConfigError, match="interruption='maybe'"):
        gb.reward_tables(gb.trace_model(short_route, np.zeros(5)), "maybe")
    tables = gb.reward_tables(gb.trace_model(short_route, np.zeros(5)))
    with pytest.raises(ConfigError, match=r"gears\[0\]=5"):
        gb.replay_schedule(tables.stay, tables.shift, tables.trans, 1, np.array([5, 5, 5, 5]))
    bench = _bench()
    with pytest.raises(ConfigError, match="scenario='s9_unknown'"):
        bench.scenario_route("s9_unknown", "eval")
    with pytest.raises(ConfigError, match="route='test'"):
        bench.scenario_route("s2_suburban", "test")
    assert bench.main(["--scenarios", "s9_unknown"]) == 2
