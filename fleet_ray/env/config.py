"""Typed configuration of the truck environment (paper Table 1, Section 4.1-4.2).

Owned by the env module. Fields are Hydra-compatible (float/int/str/bool/list, nested
dataclasses) because the same classes are the Hydra schema (see fleet_ray/config.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from fleet_ray.validation import require, require_interval, require_positive, require_range


@dataclass
class RewardWeights:
    """Weights of the five normalised reward terms, paper Eq. (rewards)."""

    accel_error: float = 1.0  # W_A
    fuel_rate: float = 1.0  # W_fr (tuned: docs/simulator.md, "Reward weights")
    shift: float = 0.1  # W_g
    torque: float = 0.05  # W_Tt
    power_reserve: float = 0.02  # W_pr (tuned: docs/simulator.md, "Reward weights")

    def __post_init__(self) -> None:
        for name in ("accel_error", "fuel_rate", "shift", "torque", "power_reserve"):
            require(getattr(self, name) >= 0, f"reward.{name}", getattr(self, name), "a weight >= 0")


@dataclass
class EnvConfig:
    """Vehicle, driver and simulation settings. Ranges are drawn per training route."""

    dt: float = 0.5  # s, paper Table 1
    mass_range_kg: list[float] = field(default_factory=lambda: [8000.0, 24000.0])
    eval_mass_kg: float = 16000.0  # deterministic evaluation
    headway_range_s: list[float] = field(default_factory=lambda: [3.0, 4.0])
    s0_range_m: list[float] = field(default_factory=lambda: [5.0, 7.0])
    speed_noise_std: float = 0.5  # m/s, noise on the lead vehicle's speed profile (training only)
    use_grade: bool = False  # paper leaves grade out; real cycles carry it
    reward: RewardWeights = field(default_factory=RewardWeights)
    # Vehicle (paper Table 1); engine and gearbox data live in fleet_ray/env/powertrain.py
    frontal_area_m2: float = 7.71
    drag_coefficient: float = 0.8
    rolling_coefficient: float = 0.015
    wheel_radius_m: float = 0.498
    final_drive_ratio: float = 2.64
    driveline_efficiency: float = 0.937  # paper's final-drive efficiency, used for the whole driveline
    max_wheel_torque_nm: float = 18000.0  # T_t,max: the action bound, both signs
    air_density: float = 1.2  # kg/m^3
    # Driver: Intelligent Driver Model (Treiber et al. 2000); b and delta from paper Table 1
    idm_max_accel: float = 1.0  # a [m/s^2], see docs/simulator.md
    idm_comfort_decel: float = 3.0  # b [m/s^2]
    idm_delta: float = 4.0
    idm_desired_speed_mps: float = 30.0  # v0: above every truck cycle's top speed (85 km/h)
    speed_noise_corr_s: float = 20.0  # correlation time of the lead-speed noise (training only)
    # Transmission control: a shift may not be reversed (up then down, or down then up) within this
    # time of the previous one, as a TCU's anti-hunting logic does (docs/simulator.md); 0 = off.
    shift_reversal_inhibit_s: float = 3.0
    # Over-speed protection: at the rev limit (governed speed) in gear, the TCU upshifts if it can
    # ("stay" is not operable there; docs/simulator.md).
    rev_limit_upshift: bool = True
    lug_limit_downshift: bool = True
    lug_limit_rpm: float = 700.0  # the lug limit: below it in gear (a downshift operable) the TCU downshifts
    # The upshift floor: an upshift is operable only if the engine speed after it is at least this
    # (every calibration's own rule keeps 100 rpm above its downshift line, >= 800: docs/simulator.md).
    upshift_floor_rpm: float = 900.0
    # Reward normalisers and episode end
    max_accel_error: float = 3.0  # Delta A_max [m/s^2], paper Table 1 "A_max"
    collision_penalty: float = 300.0  # subtracted once on collision (> |worst step reward| / (1 - gamma))

    def __post_init__(self) -> None:
        require_range("env.dt", self.dt, 0.05, 2.0)
        require_range("env.lug_limit_rpm", self.lug_limit_rpm, 600.0, 1200.0)
        require_range("env.upshift_floor_rpm", self.upshift_floor_rpm, 600.0, 1400.0)
        require_interval("env.mass_range_kg", self.mass_range_kg, 3000.0, 60000.0)
        require_range("env.eval_mass_kg", self.eval_mass_kg, 3000.0, 60000.0)
        require_interval("env.headway_range_s", self.headway_range_s, 0.5, 10.0)
        require_interval("env.s0_range_m", self.s0_range_m, 0.5, 50.0)
        require(self.speed_noise_std >= 0, "env.speed_noise_std", self.speed_noise_std, "a number >= 0")
        require_range("env.frontal_area_m2", self.frontal_area_m2, 1.0, 20.0)
        require_range("env.drag_coefficient", self.drag_coefficient, 0.1, 2.0)
        require_range("env.rolling_coefficient", self.rolling_coefficient, 0.001, 0.05)
        require_range("env.wheel_radius_m", self.wheel_radius_m, 0.2, 1.0)
        require_range("env.final_drive_ratio", self.final_drive_ratio, 1.0, 8.0)
        require_range("env.driveline_efficiency", self.driveline_efficiency, 0.5, 1.0)
        require_range("env.max_wheel_torque_nm", self.max_wheel_torque_nm, 1000.0, 100000.0)
        require_range("env.air_density", self.air_density, 0.5, 1.5)
        require_range("env.idm_max_accel", self.idm_max_accel, 0.1, 5.0)
        require_range("env.idm_comfort_decel", self.idm_comfort_decel, 0.1, 10.0)
        require_range("env.idm_delta", self.idm_delta, 1.0, 10.0)
        require_range("env.idm_desired_speed_mps", self.idm_desired_speed_mps, 5.0, 45.0)
        require_positive("env.speed_noise_corr_s", self.speed_noise_corr_s)
        require_positive("env.max_accel_error", self.max_accel_error)
        require_range("env.shift_reversal_inhibit_s", self.shift_reversal_inhibit_s, 0.0, 30.0)
        require(self.collision_penalty >= 0, "env.collision_penalty", self.collision_penalty, "a number >= 0")
