"""Evaluation as the paper reports it (Section 5): reward per step, MPG, acceleration RMSE, shifts/km."""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from fleet_ray.env.config import EnvConfig
from fleet_ray.env.environment import PowertrainEnv, with_mass
from fleet_ray.routes.route import Route

DIESEL_KG_PER_L = 0.85  # about 7.1 lb per US gallon
LITRES_PER_US_GALLON = 3.785411784
KM_PER_MILE = 1.609344


def mpg(distance_km: float, fuel_g: float) -> float:
    """Miles per US gallon of diesel."""
    gallons = fuel_g / 1000.0 / DIESEL_KG_PER_L / LITRES_PER_US_GALLON
    return (distance_km / KM_PER_MILE) / gallons if gallons > 0 else 0.0


TRACE_KEYS = ("lead_speed_mps", "speed_mps", "accel_mps2", "accel_des_mps2", "gear", "wheel_torque_nm",
              "engine_speed_rpm", "engine_torque_nm", "fuel_rate_gps", "gap_m")


def evaluate(policy: Callable[[np.ndarray], Any], route: Route | np.ndarray, config: EnvConfig | None = None,
             mass_kg: float | None = None, trace: dict[str, list] | None = None) -> dict[str, float]:
    """Run `policy(obs) -> env action` once, deterministically (randomize=False), and summarise it.

    mass_kg overrides config.eval_mass_kg. A collision ends the run early (collisions = 1).
    With `trace` (a dict), each step's time, reward and TRACE_KEYS are appended to its lists.
    """
    env = PowertrainEnv(route, with_mass(config, mass_kg), randomize=False)
    obs, _ = env.reset(seed=0)
    gear = int(obs[3])
    total_reward = fuel = dist = sq_err = 0.0
    shifts = steps = collisions = 0
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        if trace is not None:
            for key, value in (("time_s", (steps + 1) * env.config.dt), ("reward", reward),
                               *((k, info[k]) for k in TRACE_KEYS)):
                trace.setdefault(key, []).append(float(value))
        total_reward += reward
        fuel += info["fuel_g"]
        dist += info["distance_m"]
        sq_err += info["accel_error"] ** 2
        shifts += info["gear"] != gear
        gear = info["gear"]
        collisions += int(info["collision"])
        steps += 1
        done = terminated or truncated
    distance_km = dist / 1000.0
    return {
        "reward_per_step": total_reward / steps,
        "mpg": mpg(distance_km, fuel),
        "accel_rmse": math.sqrt(sq_err / steps),
        "shifts_per_km": shifts / distance_km if distance_km > 0 else 0.0,
        "collisions": collisions,
        "fuel_g": fuel,
        "distance_km": distance_km,
        "steps": steps,
    }
