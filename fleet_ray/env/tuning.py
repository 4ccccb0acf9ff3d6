"""Controller-family figures for tuning the reward weights and the rule-based anchor (docs/simulator.md).

The reward of Eq. (rewards) is linear in its five weights, and a rule-based controller does not
depend on them, so one deterministic rollout per (calibration, route, mass) gives the mean of every
*unweighted, normalised* reward term; any weight vector's reward is then a dot product. Everything
here runs on *training* routes only (never the evaluation route).
"""
from __future__ import annotations

import dataclasses
import itertools
from typing import Iterable, Sequence

import numpy as np

from fleet_ray.env.config import EnvConfig, RewardWeights
from fleet_ray.env.environment import PowertrainEnv, with_mass
from fleet_ray.env.metrics import mpg
from fleet_ray.env.oem import Calibration, OEMController
from fleet_ray.routes.route import Route
from fleet_ray.validation import ConfigError

TERMS = ("accel_error", "fuel_rate", "shift", "torque", "power_reserve")


def term_means(calibration: Calibration, routes: Sequence[Route], masses: Sequence[float],
               config: EnvConfig | None = None) -> dict[str, float]:
    """Per-step means of each reward term at unit weight (sign included), MPG and accel RMSE,
    pooled over routes x masses (deterministic driver, no lead-speed noise)."""
    base = config if config is not None else EnvConfig()
    unit = dataclasses.replace(base, reward=RewardWeights(1.0, 1.0, 1.0, 1.0, 1.0))
    sums = dict.fromkeys(TERMS, 0.0)
    steps = 0
    fuel = dist = sq = 0.0
    for route in routes:
        for mass in masses:
            cfg = with_mass(unit, mass)
            ctrl = OEMController(cfg, calibration)
            env = PowertrainEnv(route, cfg, randomize=False)
            obs, _ = env.reset(seed=0)
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(ctrl.act(obs))
                for t in TERMS:
                    sums[t] += info[f"reward_{t}"]
                fuel += info["fuel_g"]
                dist += info["distance_m"]
                sq += info["accel_error"] ** 2
                steps += 1
                done = terminated or truncated
    out = {t: sums[t] / steps for t in TERMS}
    out.update(mpg=mpg(dist / 1000.0, fuel), accel_rmse=float(np.sqrt(sq / steps)))
    return out


def weighted_reward(terms: dict[str, float], weights: RewardWeights) -> float:
    """Mean reward per step of a controller (collision penalty aside) under `weights`."""
    return float(sum(getattr(weights, t) * terms[t] for t in TERMS))


def calibration_grid(up_lo: Iterable[float], up_span: Iterable[float], down_lo: Iterable[float],
                     gains: Iterable[float], down_span: float = 200.0) -> list[Calibration]:
    """Calibrations over upshift speed at demand 0 (and its rise to demand 1), downshift speed and gain."""
    out = []
    for ul, us, dl, g in itertools.product(up_lo, up_span, down_lo, gains):
        try:
            out.append(Calibration((ul, min(ul + us, 2100.0)), (dl, dl + down_span), g))
        except ConfigError:  # an inconsistent corner of the grid (downshift above upshift)
            continue
    return out


def tune_calibration(grid: Sequence[Calibration], routes: Sequence[Route], masses: Sequence[float],
                     config: EnvConfig | None = None) -> tuple[Calibration, list[dict[str, float]]]:
    """Grid search: the calibration with the best mean reward under config's weights on `routes`
    (training routes) x `masses`; returns it and every calibration's figures."""
    weights = (config if config is not None else EnvConfig()).reward
    rows = []
    for cal in grid:
        terms = term_means(cal, routes, masses, config)
        rows.append({"upshift_rpm": list(cal.upshift_rpm), "downshift_rpm": list(cal.downshift_rpm),
                     "feedback_gain": cal.feedback_gain, "reward_per_step": weighted_reward(terms, weights), **terms})
    best = max(range(len(grid)), key=lambda i: rows[i]["reward_per_step"])
    return grid[best], rows
