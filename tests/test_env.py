"""The truck environment: gymnasium contract, physics against independent integration, enforcement."""
from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from fleet_ray.env import ENV_ID, EnvConfig, OEMController, PowertrainEnv, evaluate, make_env
from fleet_ray.env import powertrain as pt
from fleet_ray.routes import Route, load_cycle
from fleet_ray.validation import ConfigError

KEEP = 1  # gear-change index for "stay in gear"
INFO_KEYS = {"fuel_g", "fuel_rate_gps", "distance_m", "engine_speed_rpm", "engine_torque_nm", "gear", "gap_m",
             "accel_error", "collision", "reward_accel_error", "reward_fuel_rate", "reward_shift", "reward_torque",
             "reward_power_reserve"}


def torque(nm: float) -> np.ndarray:
    return np.array([nm], dtype=np.float32)


def constant_route(speed: float, seconds: int = 120) -> Route:
    return Route(f"const{speed}", np.full(seconds + 1, speed))


def test_gymnasium_checker_passes_and_env_is_registered():
    env = PowertrainEnv(load_cycle("truck_urban_delivery_18t"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advisory warnings (non-normalised Box) are not failures
        check_env(env, skip_render_check=True)
    made = gym.make(ENV_ID, route=np.linspace(0.0, 10.0, 30))
    obs, _ = made.reset(seed=3)
    assert made.observation_space.contains(obs)
    assert np.all(np.isfinite(made.observation_space.low)) and np.all(np.isfinite(made.observation_space.high))
    assert obs.shape == (12,) and obs.dtype == np.float32


def test_coast_down_matches_independent_rk4_within_one_percent():
    cfg = EnvConfig(lug_limit_downshift=False)  # the clutch stays closed in 10th (no TCU downshift)
    env = PowertrainEnv(constant_route(25.0), cfg, randomize=False)
    obs, _ = env.reset(seed=0)
    assert obs[0] == pytest.approx(25.0) and obs[3] == 10  # starts at 25 m/s in top gear
    speeds, dists = [], []
    for _ in range(120):  # 60 s of zero wheel torque, staying in gear
        obs, _, term, trunc, info = env.step((torque(0.0), KEEP))
        assert info["gear"] == 10 and not term
        speeds.append(float(obs[0]))
        dists.append(info["distance_m"])
    # independent model: M_eff dv/dt = -(M g C_r + 0.5 rho C_d A_f v^2), clutch closed in 10th
    m = cfg.eval_mass_kg
    ratio = pt.GEAR_RATIOS[-1] * cfg.final_drive_ratio
    m_eff = m + (pt.WHEEL_INERTIA + pt.ENGINE_INERTIA * ratio**2) / cfg.wheel_radius_m**2

    def dvdt(v: float) -> float:
        return -(m * 9.81 * cfg.rolling_coefficient + 0.5 * cfg.air_density * cfg.drag_coefficient
                 * cfg.frontal_area_m2 * v * v) / m_eff

    v, x, h, ref_v, ref_x = 25.0, 0.0, 0.005, [], []
    for k in range(1, 120 * 100 + 1):  # RK4 at 5 ms, sampled every 0.5 s
        k1 = dvdt(v)
        k2 = dvdt(v + 0.5 * h * k1)
        k3 = dvdt(v + 0.5 * h * k2)
        k4 = dvdt(v + h * k3)
        x += h * (v + h * (k1 + k2 + k3) / 6.0)  # position from the same RK4 stages
        v += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        if k % 100 == 0:
            ref_v.append(v)
            ref_x.append(x)
    assert ref_v[-1] < 20.0  # it really decelerated
    np.testing.assert_allclose(speeds, ref_v, rtol=0.01)
    assert sum(dists) == pytest.approx(ref_x[-1], rel=0.01)


@pytest.mark.parametrize("mass, band", [(8000.0, (8.0, 13.0)), (24000.0, (5.5, 8.5))])
def test_steady_80_kmh_cruise_fuel_economy_in_plausible_band(mass, band):
    # band and its sources: docs/simulator.md, "Steady-cruise check"
    res = evaluate(OEMController(), constant_route(80.0 / 3.6, 600), mass_kg=mass)
    assert res["collisions"] == 0
    assert res["distance_km"] == pytest.approx(80.0 / 3.6 * 600 / 1000, rel=0.02)
    assert band[0] <= res["mpg"] <= band[1], res


def test_heavier_truck_burns_more_fuel_at_same_cruise():
    route = constant_route(80.0 / 3.6, 300)
    light, heavy = (evaluate(OEMController(), route, mass_kg=m) for m in (8000.0, 24000.0))
    assert heavy["fuel_g"] > 1.2 * light["fuel_g"]


def _rollout(env: PowertrainEnv, seed: int, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    oem = OEMController()
    observations, rewards = [obs], []
    for _ in range(n):
        tq, shift = oem(obs)
        tq = np.clip(tq + rng.normal(0, 2000.0, 1).astype(np.float32), -18000, 18000).astype(np.float32)
        obs, r, term, trunc, _ = env.step((tq, shift))
        observations.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(observations), np.array(rewards)


def test_same_seed_same_trajectory_and_different_seed_differs():
    route = load_cycle("truck_regional_delivery_18t")
    a = _rollout(PowertrainEnv(route), seed=7)
    b = _rollout(PowertrainEnv(route), seed=7)
    c = _rollout(PowertrainEnv(route), seed=8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_randomisation_ranges_and_nominal_evaluation_setting():
    cfg = EnvConfig()
    env = PowertrainEnv(load_cycle("truck_urban_delivery_18t"), cfg)
    draws = []
    for seed in range(20):
        _, info = env.reset(seed=seed)
        draws.append((info["mass_kg"], info["headway_s"], info["s0_m"]))
    draws = np.array(draws)
    for col, (lo, hi) in enumerate((cfg.mass_range_kg, cfg.headway_range_s, cfg.s0_range_m)):
        assert lo <= draws[:, col].min() < draws[:, col].max() <= hi
    nominal = PowertrainEnv(load_cycle("truck_urban_delivery_18t"), cfg, randomize=False)
    _, info = nominal.reset(seed=5)
    assert (info["mass_kg"], info["headway_s"], info["s0_m"]) == (cfg.eval_mass_kg, 3.5, 6.0)
    assert nominal._v_lead == pytest.approx(
        np.interp(np.arange(len(nominal._v_lead)) * cfg.dt, np.arange(len(nominal.route)), nominal.route.speed_mps))


def test_observation_stays_in_its_bounds_beyond_truck_limits():
    env = PowertrainEnv(Route("fast", np.full(30, 60.0)), randomize=False)  # a 216 km/h lead
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(10):
        obs, *_ = env.step((torque(-18000.0), KEEP))
        assert env.observation_space.contains(obs)


def test_episode_truncates_at_route_end_with_info():
    route = Route("short", np.linspace(0.0, 5.0, 21))  # 20 s -> 40 steps of 0.5 s
    env = make_env(route, seed=0)
    oem, steps, obs = OEMController(), 0, env.reset(seed=0)[0]
    while True:
        obs, r, term, trunc, info = env.step(oem(obs))
        steps += 1
        assert INFO_KEYS <= set(info) and np.isfinite(r)
        parts = sum(info[k] for k in INFO_KEYS if k.startswith("reward_"))
        assert r == pytest.approx(parts)
        if term or trunc:
            break
    assert trunc and not term and steps == 40
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(oem(obs))


def test_collision_terminates_with_penalty():
    env = PowertrainEnv(constant_route(5.0, 60), randomize=False)
    env.reset(seed=0)
    for _ in range(120):
        obs, r, term, trunc, info = env.step((torque(18000.0), KEEP))  # full throttle into the lead
        if term:
            break
    assert term and not trunc and info["collision"] and info["gap_m"] <= 0
    assert r < -env.config.collision_penalty + 1e-9


def test_gear_enforcement_keeps_engine_in_range():
    env = PowertrainEnv(constant_route(0.0, 30), randomize=False)
    env.reset(seed=0)
    _, _, _, _, info = env.step((torque(0.0), 2))  # upshift at standstill: engine would fall below idle
    assert info["gear"] == 1
    _, _, _, _, info = env.step((torque(0.0), 0))  # downshift below first gear
    assert info["gear"] == 1
    env = PowertrainEnv(constant_route(25.0, 30), EnvConfig(shift_reversal_inhibit_s=0.0), randomize=False)
    env.reset(seed=0)  # (the reversal inhibit off: this checks the engine-speed rules alone)
    _, _, _, _, info = env.step((torque(0.0), 0))  # 10 -> 9 at 25 m/s: 1,697 rpm, allowed
    assert info["gear"] == 9
    _, _, _, _, info = env.step((torque(0.0), 0))  # 9 -> 8 would need ~2,300 rpm > governed: refused
    assert info["gear"] == 9
    _, _, _, _, info = env.step((torque(0.0), 2))  # 9 -> 10 back up is fine
    assert info["gear"] == 10 and pt.IDLE_RPM <= info["engine_speed_rpm"] <= pt.GOVERNED_RPM


def test_torque_limits_engine_brake_then_service_brake_and_shift_interruption():
    cfg = EnvConfig()
    env = PowertrainEnv(constant_route(25.0, 30), cfg, randomize=False)
    env.reset(seed=0)
    tab = pt.engine_tables()
    _, _, _, _, info = env.step((torque(18000.0), KEEP))  # more than 10th gear can give
    t_full = pt.rpm_curve(tab, tab.full_load, info["engine_speed_rpm"])
    assert info["engine_torque_nm"] == pytest.approx(t_full)
    ratio = cfg.final_drive_ratio * pt.GEAR_RATIOS[-1]
    assert info["wheel_torque_nm"] == pytest.approx(t_full * ratio * cfg.driveline_efficiency)
    assert info["fuel_rate_gps"] > 5.0
    _, _, _, _, info = env.step((torque(-800.0), KEEP))  # light braking: engine alone (motored), fuel cut
    assert info["engine_torque_nm"] == pytest.approx(-800.0 * cfg.driveline_efficiency / ratio)
    assert info["fuel_rate_gps"] == 0.0
    _, _, _, _, info = env.step((torque(-18000.0), KEEP))  # hard braking: engine brake maxed, rest service
    assert info["engine_torque_nm"] == pytest.approx(pt.rpm_curve(tab, tab.engine_brake, info["engine_speed_rpm"]))
    assert info["wheel_torque_nm"] == -18000.0
    _, _, _, _, info = env.step((torque(5000.0), 0))  # a downshift interrupts engine torque for the step
    assert info["gear"] == 9 and info["wheel_torque_nm"] == 0.0 and info["engine_torque_nm"] == 0.0
    assert info["reward_shift"] == pytest.approx(-cfg.reward.shift)


def test_fuel_map_matches_its_documented_anchors():
    tab = pt.engine_tables()
    rpm = np.arange(pt.IDLE_RPM, pt.GOVERNED_RPM + 1, 25.0)
    full = [pt.rpm_curve(tab, tab.full_load, r) for r in rpm]
    assert max(pt.fuel_rate_gps(tab, r, t) for r, t in zip(rpm, full)) == pytest.approx(pt.MAX_FUEL_GPS, rel=0.01)
    bsfc = [pt.bsfc_g_per_kwh(tab, r, f * t) for r, t in zip(rpm, full) for f in (0.1, 0.25, 0.5, 0.75, 1.0)]
    assert 195.0 <= min(bsfc) <= 205.0  # peak brake efficiency ~42 %
    assert pt.bsfc_g_per_kwh(tab, 1200.0, 200.0) > 1.4 * min(bsfc)  # much worse at 10 % load
    assert 0.3 <= pt.fuel_rate_gps(tab, pt.IDLE_RPM, 0.0) <= 0.7  # idle flow, g/s
    assert pt.fuel_rate_gps(tab, 1500.0, -400.0) == 0.0  # motoring: fuel cut-off


def test_grade_option_slows_truck_uphill():
    up = Route("uphill", np.full(61, 20.0), np.full(61, 0.03))
    flat_env = PowertrainEnv(up, EnvConfig(use_grade=False), randomize=False)
    hill_env = PowertrainEnv(up, EnvConfig(use_grade=True), randomize=False)
    finals = []
    for env in (flat_env, hill_env):
        obs, _ = env.reset(seed=0)
        for _ in range(20):
            obs, *_ = env.step((torque(0.0), KEEP))
        finals.append(obs[0])
    m = EnvConfig().eval_mass_kg
    assert finals[1] < finals[0] - 0.5 * 9.81 * math.sin(0.03) * 10.0 * m / (m + 1000.0)


@pytest.mark.parametrize("action, match", [
    ((np.array([1e6], np.float32), 1), "action torque=1000000.0"),
    ((np.array([np.nan], np.float32), 1), "action torque=nan"),
    ((np.array([0.0], np.float32), 3), "gear change index=3"),
    ((np.array([0.0], np.float32), 1.5), "gear change index=1.5"),
    ((np.array([0.0, 1.0], np.float32), 1), "expected \\(array"),
    (0.0, "expected \\(array"),
])
def test_bad_actions_are_rejected_by_name(action, match):
    env = make_env(constant_route(10.0, 30), seed=0)
    with pytest.raises(ConfigError, match=match):
        env.step(action)


def test_bad_routes_and_parameters_are_rejected_by_name():
    with pytest.raises(ConfigError, match="non-finite"):
        PowertrainEnv(np.array([0.0, 1.0, np.nan] + [1.0] * 10))
    with pytest.raises(ConfigError, match="speeds >= 0"):
        PowertrainEnv(np.array([0.0, -1.0] + [1.0] * 10))
    with pytest.raises(ConfigError, match="1-D"):
        PowertrainEnv(np.ones((12, 2)))
    with pytest.raises(ConfigError, match="at least 10 samples"):
        PowertrainEnv(np.ones(5))
    with pytest.raises(ConfigError, match="env.eval_mass_kg=100.0"):
        EnvConfig(eval_mass_kg=100.0)
    with pytest.raises(ConfigError, match="env.mass_range_kg"):
        EnvConfig(mass_range_kg=[24000.0, 8000.0])
    with pytest.raises(ConfigError, match="env.idm_max_accel"):
        EnvConfig(idm_max_accel=0.0)
    with pytest.raises(ConfigError, match="env.eval_mass_kg"):
        evaluate(OEMController(), constant_route(10.0), mass_kg=1e6)
    with pytest.raises(RuntimeError, match="before reset"):
        PowertrainEnv(constant_route(10.0)).step((torque(0.0), KEEP))


def test_engine_speed_features_and_operability_flags_follow_the_gear():
    cfg = EnvConfig()
    env = PowertrainEnv(constant_route(15.0), cfg, randomize=False)
    obs, _ = env.reset(seed=0)
    k = pt.rpm_per_mps(cfg.final_drive_ratio, cfg.wheel_radius_m)
    g = int(obs[3])
    assert obs[6] == pytest.approx(15.0 * k[g], rel=1e-5)
    assert obs[7] == pytest.approx(15.0 * k[g + 1], rel=1e-5) if g < 10 else obs[7] == 0.0
    assert obs[8] == pytest.approx(min(15.0 * k[g - 1], 3000.0), rel=1e-5)
    # flags = exactly what step() will do: an operable shift happens, an inoperable one is ignored
    for action, flag in ((2, 9), (0, 10)):
        probe = PowertrainEnv(constant_route(15.0), cfg, randomize=False)
        o, _ = probe.reset(seed=0)
        _, _, _, _, info = probe.step((torque(0.0), action))
        assert (info["gear"] != g) == bool(o[flag])
    standing = PowertrainEnv(constant_route(0.0), cfg, randomize=False).reset(seed=0)[0]
    assert standing[3] == 1 and standing[9] == 0.0 and standing[10] == 0.0  # no shift from a standstill in 1st


def test_a_shift_is_not_reversed_within_the_inhibit_time():
    cfg = EnvConfig()  # 3 s = 6 steps
    env = PowertrainEnv(constant_route(15.0, 60), cfg, randomize=False)
    obs, _ = env.reset(seed=0)
    g = int(obs[3])
    obs, *_, info = env.step((torque(2000.0), 0))  # downshift
    assert info["gear"] == g - 1 and obs[9] == 0.0  # the upshift back is now blocked (flag 0)
    for _ in range(5):
        obs, *_, info = env.step((torque(2000.0), 2))  # try to upshift back within 2.5 s: refused
        assert info["gear"] == g - 1
    assert obs[9] == 1.0  # the flag announces the next step's freedom
    obs, *_, info = env.step((torque(2000.0), 2))  # 3 s (6 steps) after the downshift: allowed
    assert info["gear"] == g
    free = PowertrainEnv(constant_route(15.0, 60), EnvConfig(shift_reversal_inhibit_s=0.0), randomize=False)
    free.reset(seed=0)
    free.step((torque(2000.0), 0))
    assert free.step((torque(2000.0), 2))[4]["gear"] == g  # without the inhibit it hunts freely


def _stay_asked(v: float, gear: int, cfg: EnvConfig) -> dict:
    """One step asking "stay", at constant speed v in `gear`; the step's info."""
    env = PowertrainEnv(constant_route(v, 30), cfg, randomize=False)
    env.reset(seed=0)
    env._gear = gear
    return env.step((torque(0.0), KEEP))[4]


def test_at_the_rev_limit_the_transmission_upshifts_and_stay_is_flagged_inoperable():
    cfg = EnvConfig()
    k = pt.rpm_per_mps(cfg.final_drive_ratio, cfg.wheel_radius_m)
    v = 2150.0 / k[3]  # 2,150 rpm in 3rd: above the governed speed
    info = _stay_asked(v, 3, cfg)  # "stay" asked at the limit: the TCU upshifts
    assert info["gear"] == 4 and info["reward_shift"] < 0
    assert _stay_asked(2000.0 / k[3], 3, cfg)["gear"] == 3  # under the limit "stay" stays
    assert _stay_asked(v, 3, EnvConfig(rev_limit_upshift=False))["gear"] == 3
    # the flag: from the derived features directly (what the policy's mask reads)
    from fleet_ray.env.environment import derived_features
    assert derived_features(v, 3, k)[5] == 0.0 and derived_features(2000.0 / k[3], 3, k)[5] == 1.0
    assert derived_features(2150.0 / k[10], 10, k)[5] == 1.0  # no gear above: staying is the only choice


def test_below_the_lug_limit_the_transmission_downshifts_and_stay_is_flagged_inoperable():
    cfg = EnvConfig()
    k = pt.rpm_per_mps(cfg.final_drive_ratio, cfg.wheel_radius_m)
    v = 650.0 / k[8]  # 650 rpm in 8th: below the lug limit (700), 7th is operable
    info = _stay_asked(v, 8, cfg)  # "stay" asked below the limit: the TCU downshifts
    assert info["gear"] == 7 and info["reward_shift"] < 0
    assert _stay_asked(750.0 / k[8], 8, cfg)["gear"] == 8  # above the limit "stay" stays
    assert _stay_asked(v, 8, EnvConfig(lug_limit_downshift=False))["gear"] == 8
    from fleet_ray.env.environment import derived_features
    assert derived_features(v, 8, k)[5] == 0.0 and derived_features(750.0 / k[8], 8, k)[5] == 1.0
    assert derived_features(0.0, 1, k)[5] == 1.0  # first gear at a stop: nothing lower, staying is the choice
    assert derived_features(v, 8, k, down_blocked=True)[5] == 1.0  # a downshift refused by the inhibit: stay
    # env.lug_limit_rpm moves the limit: at 800, 750 rpm in 8th is below it (step and flag agree)
    assert _stay_asked(750.0 / k[8], 8, EnvConfig(lug_limit_rpm=800.0))["gear"] == 7
    assert derived_features(750.0 / k[8], 8, k, lug_limit_rpm=800.0)[5] == 0.0
    with pytest.raises(ConfigError, match=r"env.lug_limit_rpm=300.0: expected a number in \[600.0, 1200.0\]"):
        EnvConfig(lug_limit_rpm=300.0)


def test_an_upshift_below_the_floor_is_refused_and_flagged_inoperable():
    cfg = EnvConfig()
    k = pt.rpm_per_mps(cfg.final_drive_ratio, cfg.wheel_radius_m)
    from fleet_ray.env.environment import derived_features
    for rpm_after, operable in ((850.0, False), (950.0, True)):
        v = rpm_after / k[7]  # 6th -> 7th would land at rpm_after
        assert derived_features(v, 6, k)[3] == float(operable)
        env = PowertrainEnv(constant_route(v, 30), cfg, randomize=False)
        env.reset(seed=0)
        env._gear = 6
        assert env.step((torque(0.0), 2))[4]["gear"] == (7 if operable else 6)
    # the old floor (idle) lets the 850 rpm upshift through
    assert derived_features(850.0 / k[7], 6, k, upshift_floor_rpm=pt.IDLE_RPM)[3] == 1.0
    with pytest.raises(ConfigError, match=r"env.upshift_floor_rpm=500.0: expected a number in \[600.0, 1400.0\]"):
        EnvConfig(upshift_floor_rpm=500.0)


def test_the_rule_based_controllers_never_meet_the_transmission_rules():
    """The shipped, reference and tuned calibrations give identical figures with and without the
    rev-limit upshift, the lug-limit downshift and the upshift floor, on urban, regional and
    long-haul cycles; so does every calibration of the tuning grid (benchmarks/oem_tuning.py) on a
    stretch of the regional one: the floor is their own anti-hunting rule (100 rpm above a downshift
    line >= 800 rpm), so the anchor and its headroom do not move."""
    from fleet_ray.env.oem import REFERENCE, SHIPPED, TUNED
    from fleet_ray.env.tuning import calibration_grid

    off = EnvConfig(rev_limit_upshift=False, lug_limit_downshift=False, upshift_floor_rpm=pt.IDLE_RPM)
    for name in ("truck_urban_delivery_18t", "truck_regional_delivery_18t", "truck_long_haul_18t"):
        route = load_cycle(name)
        for cal in (SHIPPED, REFERENCE, TUNED):
            runs = [evaluate(OEMController(c, cal).act, route, c) for c in (EnvConfig(), off)]
            assert runs[0] == runs[1], (name, cal)
    stretch = Route("regional_stretch", load_cycle("truck_regional_delivery_18t").speed_mps[:900])
    grid = calibration_grid([1050, 1150, 1250, 1350, 1450, 1550, 1650, 1750], [300], [800, 900, 1000, 1100],
                            (0.1, 0.25, 0.5))
    assert len(grid) >= 90
    for cal in grid:
        runs = [evaluate(OEMController(c, cal).act, stretch, c) for c in (EnvConfig(), off)]
        assert runs[0] == runs[1], cal
