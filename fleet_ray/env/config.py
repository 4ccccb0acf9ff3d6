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
    fuel_rate: float = 0.5  # W_fr
    shift: float = 0.1  # W_g
    torque: float = 0.05  # W_Tt
    power_reserve: float = 0.1  # W_pr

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

    def __post_init__(self) -> None:
        require_range("env.dt", self.dt, 0.05, 2.0)
        require_interval("env.mass_range_kg", self.mass_range_kg, 3000.0, 60000.0)
        require_range("env.eval_mass_kg", self.eval_mass_kg, 3000.0, 60000.0)
        require_interval("env.headway_range_s", self.headway_range_s, 0.5, 10.0)
        require_interval("env.s0_range_m", self.s0_range_m, 0.5, 50.0)
        require(self.speed_noise_std >= 0, "env.speed_noise_std", self.speed_noise_std, "a number >= 0")
        require_positive("env.dt", self.dt)
