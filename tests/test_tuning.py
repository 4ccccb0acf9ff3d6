"""Reward-weight tuning helpers: a controller's reward under any weights from one unit-weight rollout."""
from __future__ import annotations

import pytest

from fleet_ray.env import EnvConfig, OEMController, evaluate
from fleet_ray.env.config import RewardWeights
from fleet_ray.env.oem import SHIPPED, TUNED
from fleet_ray.env.tuning import calibration_grid, term_means, tune_calibration, weighted_reward
from fleet_ray.routes import load_cycle
from fleet_ray.routes.route import cut_route


@pytest.mark.parametrize("weights", [RewardWeights(), RewardWeights(1.0, 0.5, 0.1, 0.05, 0.1)])
def test_weighted_terms_equal_the_environment_reward(weights):
    route = cut_route(load_cycle("truck_regional_delivery_18t"), 600)
    cfg = EnvConfig(reward=weights)
    terms = term_means(SHIPPED, [route], [16000.0], cfg)
    direct = evaluate(OEMController(cfg, SHIPPED), route, cfg, mass_kg=16000.0)
    assert weighted_reward(terms, weights) == pytest.approx(direct["reward_per_step"], rel=1e-9)
    assert terms["mpg"] == pytest.approx(direct["mpg"], rel=1e-9)


def test_grid_skips_inconsistent_corners_and_the_search_returns_the_best():
    grid = calibration_grid([900, 1250], [300], [800, 1000], [0.1])
    assert all(c.downshift_rpm[0] < c.upshift_rpm[0] for c in grid) and len(grid) == 3  # (900, 1000) dropped
    route = cut_route(load_cycle("truck_regional_delivery_18t"), 600)
    best, rows = tune_calibration(grid + [TUNED], [route], [16000.0])
    assert rows[[r["reward_per_step"] for r in rows].index(max(r["reward_per_step"] for r in rows))]["upshift_rpm"] \
        == list(best.upshift_rpm)
