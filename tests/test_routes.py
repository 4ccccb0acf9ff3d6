"""Routes: shipped cycles, validation, Markov-chain synthesis and the scenario builders."""
from __future__ import annotations

import time

import numpy as np
import pytest

from fleet_ray.routes import (HIGHWAY, PAPER_SCENARIOS, ROUTE_TYPES, SUBURBAN, URBAN, Route, ScenarioConfig,
                              build_scenario, cycle_stats, list_cycles, load_cycle, synthesize_cycles)
from fleet_ray.routes.synthesis import STANDSTILL_MPS
from fleet_ray.validation import ConfigError

# Tolerances of the 50-cycle set mean against the source (docs/routes.md, "Synthesis")
REL_TOL = {"mean_speed_mps": 0.06, "accel_std_mps2": 0.20, "stops_per_km": 0.65, "rpa_mps2": 0.40}
ABS_TOL = {"idle_share": 0.02, "accel_p05_mps2": 0.20, "accel_p95_mps2": 0.10}


def test_shipped_cycles_are_listed_loaded_and_clean():
    names = list_cycles()
    assert len(names) == 41 and len(list_cycles("truck")) == 21
    assert len(list_cycles("bus")) == 6 and len(list_cycles("car")) == 14
    for name in names:
        route = load_cycle(name)
        accel = np.diff(route.speed_mps)
        assert route.speed_mps[0] < 1.0 and route.speed_mps[-1] == 0.0  # from and to standstill
        assert np.abs(route.grade_rad).max() < (0.08 if name.startswith("truck") else 0.14)  # no 0.6 rad padding
        if name.startswith("truck"):
            assert np.abs(accel).max() <= 1.2  # no jumps into another trace's tail
    urban = load_cycle(URBAN)
    assert 27.0 < urban.distance_m / 1000 < 29.0 and np.abs(urban.grade_rad).max() > 0.01
    assert np.all(load_cycle("car_wltc").grade_rad == 0.0)


def test_load_cycle_returns_fresh_arrays():
    a = load_cycle(SUBURBAN)
    a.speed_mps[:] = 0.0
    assert load_cycle(SUBURBAN).speed_mps.max() > 20.0


def test_unknown_cycle_error_lists_known_names():
    with pytest.raises(ConfigError, match="cycle='nope'.*truck_urban_delivery_18t"):
        load_cycle("nope")
    with pytest.raises(ConfigError, match="kind='plane'"):
        list_cycles("plane")


@pytest.mark.parametrize("speed, grade, match", [
    ([1.0] * 5, None, "at least 10 samples"),
    ([1.0, np.nan] + [1.0] * 10, None, "non-finite value at index 1"),
    ([1.0, -0.5] + [1.0] * 10, None, "speeds >= 0"),
    ([100.0] * 12, None, "is it in km/h"),
    (np.ones((12, 2)), None, "1-D"),
    ([1.0] * 12, [0.0] * 11, "grade_rad.*shape"),
    ([1.0] * 12, [0.5] * 12, r"\|grade\| <= 0.35"),
    ("fast", None, "expected a 1-D array of numbers"),
])
def test_bad_routes_rejected_by_name(speed, grade, match):
    with pytest.raises(ConfigError, match=match):
        Route("bad", speed, grade)


def test_route_defaults_to_zero_grade_float64():
    r = Route("r", list(range(12)))
    assert r.speed_mps.dtype == np.float64 and r.grade_rad.shape == (12,) and not r.grade_rad.any()


@pytest.mark.parametrize("name", ROUTE_TYPES)
@pytest.mark.parametrize("seed", [0, 1])
def test_synthesised_cycles_match_source_statistics(name, seed):
    source = load_cycle(name)
    cycles = synthesize_cycles(source, 50, seed)
    assert len(cycles) == 50
    ref = cycle_stats(source)
    stats = [cycle_stats(c) for c in cycles]
    for key, tol in REL_TOL.items():
        mean = np.mean([s[key] for s in stats])
        assert abs(mean / ref[key] - 1.0) <= tol, (key, mean, ref[key])
    for key, tol in ABS_TOL.items():
        mean = np.mean([s[key] for s in stats])
        assert abs(mean - ref[key]) <= tol, (key, mean, ref[key])
    for c in cycles:
        assert c.speed_mps[0] == 0.0 and c.speed_mps[-1] == 0.0
        assert c.speed_mps.max() <= source.speed_mps.max() + 1e-9
        assert abs(c.duration_s - source.duration_s) <= 30  # plus the final stop ramp
    # synthesised cycles differ from each other and from the source
    assert len({round(c.distance_m) for c in cycles}) > 40


def test_synthesis_is_deterministic_in_seed_and_validates():
    src = load_cycle(URBAN)
    a, b, c = (synthesize_cycles(src, 3, s, length_s=600) for s in (5, 5, 6))
    assert all(np.array_equal(x.speed_mps, y.speed_mps) for x, y in zip(a, b))
    assert not np.array_equal(a[0].speed_mps, c[0].speed_mps)
    assert 600 <= a[0].duration_s <= 630
    with pytest.raises(ConfigError, match="synthesize_cycles.n=0"):
        synthesize_cycles(src, 0, 0)
    with pytest.raises(ConfigError, match="synthesize_cycles.length_s=3"):
        synthesize_cycles(src, 1, 0, length_s=3)
    with pytest.raises(ConfigError, match="a cycle that moves"):
        synthesize_cycles(Route("parked", np.zeros(20)), 1, 0)


def test_cycle_stats_on_a_hand_made_cycle():
    # 10 s stop, 10 s at 1 m/s^2 up to 10 m/s, 20 s cruise, 10 s down, 10 s stop
    v = np.concatenate([np.zeros(10), np.arange(0, 10), np.full(20, 10.0), np.arange(10, 0, -1), np.zeros(11)])
    s = cycle_stats(Route("hand", v))
    assert s["distance_km"] == pytest.approx(0.3, rel=0.02)
    assert s["idle_share"] == pytest.approx(np.mean(v < STANDSTILL_MPS))
    assert s["stops_per_km"] == pytest.approx(1 / s["distance_km"])
    assert s["accel_p95_mps2"] == pytest.approx(1.0) and s["accel_p05_mps2"] == pytest.approx(-1.0)


def test_scenarios_build_fast_deterministic_and_as_specified():
    t0 = time.perf_counter()
    scen = {name: build_scenario(ScenarioConfig(name=name), 15) for name in PAPER_SCENARIOS}
    assert time.perf_counter() - t0 < 2.0  # < 1 s on an idle core; slack for a shared CI machine
    single, s1, s2, s3 = (scen[n] for n in PAPER_SCENARIOS)
    assert single.eval_route.name == SUBURBAN and single.route_set(0)[0] is single.eval_route
    assert len(s1.route_set(0)) == 25 and len({r.name for r in s1.route_set(0)}) == 25
    assert s1.eval_route.distance_m == pytest.approx(sum(load_cycle(n).distance_m for n in ROUTE_TYPES))
    assert len(s2.route_set(3)) == 50 and s2.eval_route.name == SUBURBAN
    for i in range(15):  # vehicle i trains on type i % 3
        assert s3.route_set(i)[0].name.startswith(ROUTE_TYPES[i % 3])
    assert s3.route_set(0) is not s3.route_set(1)
    # composite evaluation route: 10 % urban, 45 % suburban, 45 % highway by duration
    total = len(s3.eval_route)
    n_sub = len(load_cycle(SUBURBAN))
    assert n_sub / total == pytest.approx(0.45, abs=0.02)
    again = build_scenario(ScenarioConfig(name="s3_adaptation"), 15)
    assert np.array_equal(again.route_set(2)[7].speed_mps, s3.route_set(2)[7].speed_mps)
    other = build_scenario(ScenarioConfig(name="s3_adaptation", synth_seed=1), 15)
    assert not np.array_equal(other.route_set(2)[7].speed_mps, s3.route_set(2)[7].speed_mps)
    assert load_cycle(HIGHWAY).name == HIGHWAY


def test_training_route_is_a_shift_of_chained_cycles():
    sc = build_scenario(ScenarioConfig(name="s1_diverse", route_length_s=3000.0), 5)
    a = sc.sample_training_route(2, np.random.default_rng(4))
    b = sc.sample_training_route(2, np.random.default_rng(4))
    c = sc.sample_training_route(2, np.random.default_rng(5))
    assert len(a) == 3001 and a.duration_s == 3000.0
    assert np.array_equal(a.speed_mps, b.speed_mps) and not np.array_equal(a.speed_mps, c.speed_mps)
    # it opens with one of the set's cycles (cut if that alone is longer than the shift)
    assert any(np.array_equal(a.speed_mps[: len(r)], r.speed_mps[: len(a)]) for r in sc.route_set(2))


def test_scenario_bad_inputs_rejected_by_name():
    sc = build_scenario(ScenarioConfig(name="s2_suburban", n_synth_routes=3), 4)
    with pytest.raises(ConfigError, match="vehicle_idx=4"):
        sc.route_set(4)
    with pytest.raises(ConfigError, match="fleet_size=0"):
        build_scenario(ScenarioConfig(), 0)
    with pytest.raises(ConfigError, match="scenario.name='s9'"):
        ScenarioConfig(name="s9")
