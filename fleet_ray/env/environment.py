"""The truck powertrain environment (paper Sections 4.1-4.2): gymnasium `fleet_ray/Powertrain-v0`.

Observation [V, A, A_des, gear, A_des(t-1), gear(t-1)] (the paper's state), followed by five
deterministic functions of it that a truck's controller reads anyway (docs/learner.md, "What the
critic sees, and what the gear head may do"): the engine speed in the current gear, one gear up
and one gear down [rpm, from the wheel speed, 0 where the gear does not exist, capped at
RPM_OBS_MAX], and whether an upshift and a downshift are operable now (1/0).
Action (wheel torque [N*m], gear-change index 0/1/2 = -1/0/+1). Each step of dt seconds:
1. the gear change is applied if it keeps the gear in 1..10 and the engine speed in
   [idle, governed] (after an upshift: at least the upshift floor, 900 rpm) and does not reverse
   the last shift within 3 s (else ignored); at the rev
   limit the transmission upshifts, below the lug limit it downshifts, whatever was asked
   (docs/simulator.md); a shift interrupts engine torque for the whole step;
2. positive torque is limited by the full-load curve in the gear; negative torque uses the
   engine brake first, the rest on the service brakes (paper Section 4.1);
3. Eq. (vehicle) is integrated with Heun's method; fuel from the (rpm, torque) table;
4. the IDM driver computes the next desired acceleration from the gap to the lead vehicle.
The step is scalar `math` on precomputed Python lists (>= 20k steps/s, benchmarks/env_step.py).
"""
from __future__ import annotations

import dataclasses
import math
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from fleet_ray.env import powertrain as pt
from fleet_ray.env.config import EnvConfig
from fleet_ray.env.driver import MIN_DEMAND_MPS2, equilibrium_gap, idm_accel
from fleet_ray.routes.route import Route, as_route
from fleet_ray.validation import ConfigError, require

RPM_OBS_MAX = 3000.0  # engine-speed features are capped here (a low gear at high speed would be far above)
OBS_LOW = np.array([0.0, -6.0, MIN_DEMAND_MPS2, 1.0, MIN_DEMAND_MPS2, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                   dtype=np.float32)
OBS_HIGH = np.array([45.0, 6.0, 6.0, pt.N_GEARS, 6.0, pt.N_GEARS, RPM_OBS_MAX, RPM_OBS_MAX, RPM_OBS_MAX, 1.0, 1.0, 1.0],
                    dtype=np.float32)
REV_LIMIT_RPM = pt.GOVERNED_RPM  # at or above it in gear, "stay" is not operable while an upshift is
UPSHIFT_FLOOR_RPM = 900.0  # default of EnvConfig.upshift_floor_rpm: an upshift is operable only to at least this speed
LUG_LIMIT_RPM = 700.0  # default of EnvConfig.lug_limit_rpm: below it in gear, "stay" is not operable while a downshift is (the TCU downshifts)
PAPER_STATE_DIM = 6  # the paper's state; the rest of the observation is derived from it
# Discrete action index -> observation index of its operability flag (-1: always operable); read by the
# policy to mask refused gear changes (fleet_ray.agents.networks.set_action_mask_index).
GEAR_ACTION_MASK_OBS = (10, 11, 9)
# The critic's afterstate block (fleet_ray.agents.networks.set_afterstate_features): for gear actions
# (down, stay, up) the gear they lead to (obs 3 - 1 / + 0 / + 1), its engine speed (obs 8 / 6 / 7) and
# whether the action shifts (1 / 0 / 1). Masked (inoperable) actions are never scored.
AFTERSTATE_INDEX = [[3, 3, 3], [8, 6, 7], [-1, -1, -1]]
AFTERSTATE_OFFSET = [[-1.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 1.0]]
V_OBS_MAX = float(OBS_HIGH[0])
GRADE_STEP_M = 5.0  # resolution of the grade-by-position table
PR_SPEED_STEP = 0.05  # m/s, resolution of the best-gear power table P_r,max(v)
LAUNCH_RPM = 1000.0  # initial gear at reset: the highest gear at or above this speed


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


@lru_cache(maxsize=16)
def _max_power_table(wheel_radius: float, final_drive: float) -> tuple[float, ...]:
    """P_r,max(v): full-load power in the best operable gear at speed v (idle power while slipping)."""
    tab = pt.engine_tables()
    out = []
    per_gear = pt.rpm_per_mps(final_drive, wheel_radius)[1:]
    for n in range(int(OBS_HIGH[0] / PR_SPEED_STEP) + 2):
        v = n * PR_SPEED_STEP
        best = 0.0
        for k in per_gear:
            rpm = max(v * k, pt.IDLE_RPM)
            if rpm <= pt.GOVERNED_RPM:
                best = max(best, pt.rpm_curve(tab, tab.full_load, rpm) * rpm * pt.RPM_TO_RADPS)
        out.append(best if best > 0.0 else 1.0)
    return tuple(out)


def derived_features(v: float, gear: int, rpm_per_mps: tuple[float, ...], up_blocked: bool = False,
                     down_blocked: bool = False, rev_limit: bool = True, lug_limit: bool = True,
                     lug_limit_rpm: float = LUG_LIMIT_RPM, upshift_floor_rpm: float = UPSHIFT_FLOOR_RPM,
                     ) -> tuple[float, float, float, float, float, float]:
    """Engine speed in the gear, one up and one down (0 where absent, capped), and the operability of an
    upshift / a downshift / staying by the same rules step() enforces: a shift keeps the engine speed
    in [idle, governed] (an upshift: in [`upshift_floor_rpm`, governed]) and does not reverse the last one
    within the reversal inhibit (`*_blocked`);
    staying is not operable at the rev limit while an upshift is (`rev_limit`: the TCU upshifts), nor
    below the lug limit while a downshift is (`lug_limit`: the TCU downshifts)."""
    def rpm(g: int) -> float:
        if not 1 <= g <= pt.N_GEARS:
            return 0.0
        r = v * rpm_per_mps[g]
        return r if r < RPM_OBS_MAX else RPM_OBS_MAX
    up_ok = gear < pt.N_GEARS and v * rpm_per_mps[gear + 1] >= upshift_floor_rpm and not up_blocked
    down_ok = gear > 1 and v * rpm_per_mps[gear - 1] <= pt.GOVERNED_RPM and not down_blocked
    stay_ok = not ((rev_limit and up_ok and v * rpm_per_mps[gear] >= REV_LIMIT_RPM)
                   or (lug_limit and down_ok and v * rpm_per_mps[gear] < lug_limit_rpm))
    return rpm(gear), rpm(gear + 1), rpm(gear - 1), float(up_ok), float(down_ok), float(stay_ok)


class PowertrainEnv(gym.Env):
    """A truck with a 10-speed AMT and a diesel engine, driven by an IDM driver behind a lead vehicle."""

    metadata = {"render_modes": []}

    def __init__(self, route: Route | np.ndarray, config: EnvConfig | None = None, randomize: bool = True):
        self.route = as_route(route)
        self.config = config if config is not None else EnvConfig()
        require(isinstance(self.config, EnvConfig), "config", type(self.config).__name__, "an EnvConfig or None")
        self.randomize = bool(randomize)
        c = self.config
        self.observation_space = gym.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        t_max = float(c.max_wheel_torque_nm)
        self.action_space = gym.spaces.Tuple((
            gym.spaces.Box(np.array([-t_max], np.float32), np.array([t_max], np.float32), dtype=np.float32),
            gym.spaces.Discrete(3)))
        self._tab = pt.engine_tables()
        self._t_max = t_max
        self._t_tol = t_max * (1.0 + 1e-5)
        # per-gear constants (index 0 unused so gear numbers index directly)
        self._ratio = pt.total_ratios(c.final_drive_ratio)
        self._rpm_per_mps = pt.rpm_per_mps(c.final_drive_ratio, c.wheel_radius_m)
        self._pr_table = _max_power_table(c.wheel_radius_m, c.final_drive_ratio)
        self._aero = 0.5 * c.air_density * c.drag_coefficient * c.frontal_area_m2
        w = c.reward
        self._w = (w.accel_error / c.max_accel_error, w.fuel_rate / pt.MAX_FUEL_GPS, w.shift,
                   w.torque / t_max, w.power_reserve)
        self._steps = int(round(self.route.duration_s / c.dt))
        self._times = np.arange(self._steps + 1) * c.dt
        self._road_x = np.concatenate([[0.0], np.cumsum(0.5 * (self.route.speed_mps[1:] + self.route.speed_mps[:-1]))])
        self._k = -1  # no episode yet
        self._inhibit_steps = int(round(c.shift_reversal_inhibit_s / c.dt))

    # ------------------------------------------------------------------ episode set-up
    def _draw_episode(self) -> None:
        c, rng = self.config, self.np_random
        if self.randomize:
            self.mass_kg = float(rng.uniform(*c.mass_range_kg))
            self.headway_s = float(rng.uniform(*c.headway_range_s))
            self.s0_m = float(rng.uniform(*c.s0_range_m))
        else:
            self.mass_kg = float(c.eval_mass_kg)
            self.headway_s = 0.5 * (c.headway_range_s[0] + c.headway_range_s[1])
            self.s0_m = 0.5 * (c.s0_range_m[0] + c.s0_range_m[1])
        speed = self.route.speed_mps
        if self.randomize and c.speed_noise_std > 0:
            phi = math.exp(-1.0 / c.speed_noise_corr_s)  # AR(1) noise at 1 Hz, stationary std speed_noise_std
            eps = rng.standard_normal(len(speed)) * c.speed_noise_std * math.sqrt(1.0 - phi * phi)
            noise = np.empty_like(speed)
            acc = rng.standard_normal() * c.speed_noise_std
            for i, e in enumerate(eps):
                acc = phi * acc + e
                noise[i] = acc
            speed = np.maximum(speed + noise * np.minimum(1.0, speed / 2.0), 0.0)  # stops stay stops
        v_lead = np.interp(self._times, np.arange(len(speed), dtype=np.float64), speed)
        x_lead = np.concatenate([[0.0], np.cumsum(0.5 * (v_lead[1:] + v_lead[:-1]) * c.dt)])
        self._v_lead, self._x_lead = v_lead.tolist(), x_lead.tolist()
        # per-gear effective masses: rotating wheels always, the engine only while the clutch is closed
        self._m_free = self.mass_kg + pt.rotating_mass_kg(0.0, c.wheel_radius_m, clutch_closed=False)
        self._m_engaged = tuple(self.mass_kg + pt.rotating_mass_kg(r, c.wheel_radius_m) for r in self._ratio)
        weight = self.mass_kg * pt.G
        if c.use_grade:
            grid = np.arange(0.0, self._road_x[-1] + 2 * GRADE_STEP_M, GRADE_STEP_M)
            psi = np.interp(grid, self._road_x, self.route.grade_rad)
            self._f_roll = (weight * c.rolling_coefficient * np.cos(psi)).tolist()
            self._f_grade = (weight * np.sin(psi)).tolist()
        else:
            self._f_roll = [weight * c.rolling_coefficient]
            self._f_grade = [0.0]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._draw_episode()
        c = self.config
        v = self._v_lead[0]
        gap = equilibrium_gap(v, c.idm_desired_speed_mps, c.idm_delta, self.headway_s, self.s0_m)
        self._v, self._x, self._k = v, self._x_lead[0] - gap, 0
        gear = 1
        for g in range(pt.N_GEARS, 0, -1):
            if v * self._rpm_per_mps[g] >= LAUNCH_RPM:
                gear = g
                break
        self._gear = gear
        self._last_shift = 0  # direction of the last shift (+1 / -1; 0: none yet)
        self._inhibit_left = 0  # steps during which that shift may not be reversed
        self._a_des = self._idm(v, self._v_lead[0], gap)
        a_des = _clip(self._a_des, MIN_DEMAND_MPS2, 6.0)
        obs = np.array([min(v, V_OBS_MAX), 0.0, a_des, gear, a_des, gear,
                        *derived_features(v, gear, self._rpm_per_mps, rev_limit=c.rev_limit_upshift,
                                          lug_limit=c.lug_limit_downshift, lug_limit_rpm=c.lug_limit_rpm,
                                          upshift_floor_rpm=c.upshift_floor_rpm)],
                       dtype=np.float32)
        info = {"mass_kg": self.mass_kg, "headway_s": self.headway_s, "s0_m": self.s0_m, "gap_m": gap}
        return obs, info

    def _idm(self, v: float, v_lead: float, gap: float) -> float:
        c = self.config
        return idm_accel(v, v_lead, gap, c.idm_max_accel, c.idm_comfort_decel, c.idm_delta,
                         c.idm_desired_speed_mps, self.headway_s, self.s0_m)

    def _blocked(self) -> tuple[bool, bool]:
        """(upshift blocked, downshift blocked) by the reversal inhibit at the next step."""
        if self._inhibit_left <= 0:
            return False, False
        return self._last_shift < 0, self._last_shift > 0

    # ------------------------------------------------------------------ the hot path
    def _parse_action(self, action) -> tuple[float, int]:
        try:
            torque_part, shift_idx = action
            if isinstance(torque_part, np.ndarray):
                if torque_part.size != 1:
                    raise ValueError("torque must hold one value")
                torque = float(torque_part.reshape(-1)[0])
            elif isinstance(torque_part, (list, tuple)):
                (torque,) = torque_part
                torque = float(torque)
            else:
                torque = float(torque_part)
            shift = int(shift_idx)
        except (TypeError, ValueError, IndexError):
            raise ConfigError(f"action={action!r}: expected (array([wheel_torque_nm]), gear_change_index in {{0, 1, 2}})") from None
        if not -self._t_tol <= torque <= self._t_tol:  # NaN fails too
            raise ConfigError(f"action torque={torque!r}: expected a wheel torque in "
                              f"[{-self._t_max}, {self._t_max}] N*m")
        if shift != shift_idx or not 0 <= shift <= 2:
            raise ConfigError(f"action gear change index={shift_idx!r}: expected 0, 1 or 2 (= -1, 0, +1)")
        return _clip(torque, -self._t_max, self._t_max), shift

    def step(self, action):
        if self._k < 0 or self._k >= self._steps:
            raise RuntimeError("PowertrainEnv.step() called before reset() or after the episode ended")
        torque_req, shift = self._parse_action(action)
        c, gear = self.config, self._gear
        new_gear, shifted = self._select_gear(shift)
        rpm, t_eng, t_wheel, engaged = self._split_torque(torque_req, new_gear, shifted)
        fuel_rate = pt.fuel_rate_gps(self._tab, rpm, t_eng)
        v_new, accel, dist = self._advance(t_wheel, new_gear, engaged)
        k = self._k
        v_lead = self._v_lead[k]
        gap = self._x_lead[k] - self._x
        collision = gap <= 0.0
        # 4. driver and reward, Eq. (rewards)
        a_des_prev = self._a_des
        a_des = self._idm(v_new, v_lead, gap)
        r_acc, r_fuel, r_shift, r_tq, r_pr = self._reward_terms(a_des_prev - accel, fuel_rate, new_gear - gear,
                                                                torque_req, v_new, new_gear, t_eng)
        reward = r_acc + r_fuel + r_shift + r_tq + r_pr
        if collision:
            reward -= c.collision_penalty
        self._v, self._gear, self._a_des = v_new, new_gear, a_des
        obs = np.array([v_new if v_new < V_OBS_MAX else V_OBS_MAX, _clip(accel, -6.0, 6.0), _clip(a_des, MIN_DEMAND_MPS2, 6.0), new_gear,
                        _clip(a_des_prev, MIN_DEMAND_MPS2, 6.0), gear,
                        *derived_features(v_new, new_gear, self._rpm_per_mps, *self._blocked(), c.rev_limit_upshift,
                                          c.lug_limit_downshift, c.lug_limit_rpm, c.upshift_floor_rpm)],
                       dtype=np.float32)
        truncated = k >= self._steps and not collision
        if collision:
            self._k = self._steps  # no further steps
        info = {
            "fuel_g": fuel_rate * c.dt, "fuel_rate_gps": fuel_rate, "distance_m": dist, "engine_speed_rpm": rpm,
            "engine_torque_nm": t_eng, "wheel_torque_nm": t_wheel, "gear": new_gear, "gap_m": gap,
            "speed_mps": v_new, "lead_speed_mps": v_lead, "accel_mps2": accel, "accel_des_mps2": a_des_prev,
            "accel_error": a_des_prev - accel, "collision": collision, "reward_accel_error": r_acc,
            "reward_fuel_rate": r_fuel, "reward_shift": r_shift, "reward_torque": r_tq,
            "reward_power_reserve": r_pr,
        }
        return obs, reward, collision, truncated, info

    def _select_gear(self, shift: int) -> tuple[int, bool]:
        """1. The gear of this step: the asked shift (0 down, 1 stay, 2 up) where it is operable (gears
        1..10, no reversal inside the inhibit, the upshift floor, the governed speed after a
        downshift), else the TCU's own at the rev and lug limits; updates the reversal inhibit.
        Returns (gear, shifted)."""
        c, v, gear = self.config, self._v, self._gear
        new_gear = gear + shift - 1
        shifted = False
        reverses = self._inhibit_left > 0 and shift - 1 == -self._last_shift
        if new_gear != gear and 1 <= new_gear <= pt.N_GEARS and not reverses:
            rpm_new = v * self._rpm_per_mps[new_gear]
            shifted = rpm_new >= c.upshift_floor_rpm if new_gear > gear else rpm_new <= pt.GOVERNED_RPM
        if (not shifted and c.rev_limit_upshift and gear < pt.N_GEARS and v * self._rpm_per_mps[gear] >= REV_LIMIT_RPM
                and not (self._inhibit_left > 0 and self._last_shift < 0)
                and v * self._rpm_per_mps[gear + 1] >= c.upshift_floor_rpm):
            # the engine is at its rev limit and an upshift is operable: the TCU takes it (over-speed
            # protection; the stay flag of the observation said so), whatever was asked
            new_gear, shift, shifted = gear + 1, 2, True
        if (not shifted and c.lug_limit_downshift and gear > 1 and v * self._rpm_per_mps[gear] < c.lug_limit_rpm
                and not (self._inhibit_left > 0 and self._last_shift > 0)
                and v * self._rpm_per_mps[gear - 1] <= pt.GOVERNED_RPM):
            # the engine is below its lug limit and a downshift is operable: the TCU takes it (a truck is
            # not left lugging or slipping its clutch in a high gear; the stay flag said so)
            new_gear, shift, shifted = gear - 1, 0, True
        if shifted:
            # refused at the next inhibit_steps - 1 steps: reversing is allowed shift_reversal_inhibit_s after
            self._last_shift, self._inhibit_left = shift - 1, max(self._inhibit_steps - 1, 0)
        else:
            new_gear = gear
            self._inhibit_left = max(self._inhibit_left - 1, 0)
        return new_gear, shifted

    def _split_torque(self, torque_req: float, gear: int, shifted: bool) -> tuple[float, float, float, bool]:
        """2. The wheel-torque request split between the engine (full-load and engine-brake limited) and
        the service brakes, in `gear`; a shift interrupts the engine's torque for the step. Returns
        (engine rpm, engine torque, wheel torque, clutch engaged)."""
        tab, eta = self._tab, self.config.driveline_efficiency
        ratio = self._ratio[gear]
        rpm_wheel = self._v * self._rpm_per_mps[gear]
        engaged = rpm_wheel >= pt.IDLE_RPM and not shifted  # else the clutch is open or slipping
        rpm = rpm_wheel if rpm_wheel >= pt.IDLE_RPM else pt.IDLE_RPM
        if shifted:  # torque interruption: no engine torque for the step; service brakes still work
            t_eng = 0.0
            t_wheel = torque_req if torque_req < 0.0 else 0.0
        elif torque_req >= 0.0:
            t_full = pt.rpm_curve(tab, tab.full_load, rpm)
            t_eng = torque_req / (ratio * eta)
            if t_eng > t_full:
                t_eng = t_full
                t_wheel = t_full * ratio * eta
            else:
                t_wheel = torque_req
        else:
            t_wheel = torque_req
            if engaged:
                t_brake = pt.rpm_curve(tab, tab.engine_brake, rpm)
                t_eng = torque_req * eta / ratio  # wheel drives engine: power flows back through the driveline
                if t_eng < t_brake:
                    t_eng = t_brake  # the rest goes to the service brakes
            else:
                t_eng = 0.0
        return rpm, t_eng, t_wheel, engaged

    def _advance(self, t_wheel: float, gear: int, engaged: bool) -> tuple[float, float, float]:
        """3. One step of the longitudinal dynamics, Eq. (vehicle), by Heun's method; moves the truck
        and the step counter on. Returns (new speed, acceleration, distance)."""
        c, v, dt = self.config, self._v, self.config.dt
        m_eff = self._m_engaged[gear] if engaged else self._m_free
        if c.use_grade:
            i = int(self._x / GRADE_STEP_M) if self._x > 0.0 else 0
            i = i if i < len(self._f_roll) else len(self._f_roll) - 1
            f_const = t_wheel / c.wheel_radius_m - self._f_roll[i] - self._f_grade[i]
        else:
            f_const = t_wheel / c.wheel_radius_m - self._f_roll[0]
        aero = self._aero
        a0 = (f_const - aero * v * v) / m_eff
        v_pred = v + a0 * dt
        v_pred = v_pred if v_pred > 0.0 else 0.0
        v_new = v + 0.5 * (a0 + (f_const - aero * v_pred * v_pred) / m_eff) * dt
        v_new = v_new if v_new > 0.0 else 0.0
        accel = (v_new - v) / dt
        dist = 0.5 * (v + v_new) * dt
        self._x += dist
        self._k += 1
        return v_new, accel, dist

    def _reward_terms(self, accel_error: float, fuel_rate: float, gear_change: int, torque_req: float,
                      v_new: float, gear: int, t_eng: float) -> tuple[float, float, float, float, float]:
        """The five weighted reward terms, Eq. (rewards): acceleration error, fuel rate, shift, torque
        and power reserve (the reserve at the new speed in `gear` against the most the speed allows)."""
        tab = self._tab
        rpm_next = v_new * self._rpm_per_mps[gear]
        rpm_next = rpm_next if rpm_next >= pt.IDLE_RPM else pt.IDLE_RPM
        omega_next = rpm_next * pt.RPM_TO_RADPS
        reserve = (pt.rpm_curve(tab, tab.full_load, rpm_next) - (t_eng if t_eng > 0.0 else 0.0)) * omega_next
        pr_idx = int(v_new / PR_SPEED_STEP)
        pr_max = self._pr_table[pr_idx if pr_idx < len(self._pr_table) else -1]
        w_acc, w_fuel, w_shift, w_tq, w_pr = self._w
        return (-w_acc * abs(accel_error), -w_fuel * fuel_rate, -w_shift * abs(gear_change), -w_tq * abs(torque_req),
                -w_pr * _clip((pr_max - reserve) / pr_max, 0.0, 1.0))

def make_env(route: Route | np.ndarray, config: EnvConfig | None = None, randomize: bool = True,
             seed: int | None = None) -> PowertrainEnv:
    """A PowertrainEnv, reset with `seed` when one is given (unwrapped: no gymnasium checker overhead)."""
    env = PowertrainEnv(route, config, randomize)
    if seed is not None:
        env.reset(seed=seed)
    return env


def with_mass(config: EnvConfig | None, mass_kg: float | None) -> EnvConfig:
    """The config with its deterministic evaluation mass replaced (validated by EnvConfig)."""
    cfg = config if config is not None else EnvConfig()
    return cfg if mass_kg is None else dataclasses.replace(cfg, eval_mass_kg=float(mass_kg))
