"""The validated rollback (fleet.validation_every): a vehicle keeps its best validated policy and
reloads it when its policy validates worse by more than the tolerance."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from fleet_config import tiny_config


def drive(v) -> dict:
    v.start_route()
    while not v.run_segment().route_done:
        pass
    return v.finish_route()


def vehicle(bc_cache, algo="individual", tolerance=0.01, restores="policy"):
    from fleet_ray.fleet.run import initial_policy
    from fleet_ray.fleet.vehicle import Vehicle

    cfg = tiny_config(algo, bc_cache, short_eval=True, num_routes=3)
    cfg = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, validation_every=1, rollback_tolerance=tolerance,
                                                             rollback_restores=restores))
    return Vehicle(0, cfg, initial_policy(cfg), None)


def test_the_best_policy_is_kept_and_reloaded_when_the_policy_validates_worse(bc_cache, monkeypatch):
    v = vehicle(bc_cache)
    scores = iter([-0.30, -0.25, -0.40, -0.255])  # the start, after routes 0, 1 and 2
    monkeypatch.setattr(v, "validation_score", lambda: next(scores))
    rows, policies = [], []
    for _ in range(3):
        rows.append(drive(v))
        policies.append(v.learner.policy_weights())
    assert [r["validation_reward_per_step"] for r in rows] == [-0.25, -0.40, -0.255]
    assert [r["rolled_back"] for r in rows] == [0, 1, 0] and v.rollbacks == 1
    # after route 1 the policy of route 0 is back (it learnt on route 1, and that was undone) ...
    assert all(torch.equal(policies[1][k], policies[0][k]) for k in policies[0])
    # ... and route 2's, within the tolerance of the best, is kept though it is not the best
    assert v.best[0] == -0.25 and any(not torch.equal(policies[2][k], policies[0][k]) for k in policies[0])
    assert all(torch.equal(v.best[1][k], policies[0][k]) for k in policies[0])
    # the best and the count travel in the checkpoint
    w = vehicle(bc_cache)
    w.load_state_dict(v.state_dict())
    assert w.best[0] == -0.25 and w.rollbacks == 1 and all(torch.equal(w.best[1][k], v.best[1][k]) for k in v.best[1])


def test_the_validation_route_is_the_vehicles_own_and_its_score_deterministic(bc_cache):
    v = vehicle(bc_cache)
    first = v.validation_score()
    assert v.validation_score() == first and np.isfinite(first)
    assert v._validation_route.name != v.scenario.eval_route.name
    row = drive(v)  # a real validation: the start's score is the first best
    assert np.isfinite(row["validation_reward_per_step"]) and row["rolled_back"] in (0, 1)


def test_off_by_default_and_never_for_vehicles_that_take_the_central_policy(bc_cache):
    from fleet_ray.config import FleetConfig
    from fleet_ray.logging.writers import METRIC_COLUMNS
    from fleet_ray.fleet.vehicle import VALIDATION_METRICS
    from fleet_ray.validation import ConfigError

    assert FleetConfig().validation_every == 0
    assert set(VALIDATION_METRICS) <= set(METRIC_COLUMNS)
    assert not vehicle(bc_cache, "modified_impala").validates and vehicle(bc_cache, "shared").validates
    with pytest.raises(ConfigError, match="fleet.rollback_tolerance"):
        FleetConfig(rollback_tolerance=-0.1)


def test_a_rollback_that_restores_the_learner_puts_back_its_critics_duals_and_optimisers(bc_cache, monkeypatch):
    """fleet.rollback_restores=learner: after a route that validates worse, the critic, target critic,
    duals and optimiser state are those of the best route too, not only the policy; the counters and
    the buffer go on. With the default (policy) the critic keeps what the undone route taught it."""
    def learner_parts(v):
        s = v.learner.learning_state()
        return {k: s[k] for k in ("policy", "critic", "target_critic", "duals")}, s["critic_opt"]["state"]

    def same(a, b):
        return all(torch.equal(a[part][k], b[part][k]) for part in a for k in a[part])

    runs = {}
    for restores in ("learner", "policy"):
        v = vehicle(bc_cache, restores=restores)
        scores = iter([-0.30, -0.25, -0.40])  # the start, after route 0 (the best), after route 1 (undone)
        monkeypatch.setattr(v, "validation_score", lambda: next(scores))
        drive(v)
        after_best, opt_best = learner_parts(v)
        steps, added = v.learner.counters["policy_steps"], v.learner.transitions_added
        row = drive(v)
        assert row["rolled_back"] == 1
        after_undone, opt_undone = learner_parts(v)
        assert v.learner.counters["policy_steps"] > steps and v.learner.transitions_added > added
        runs[restores] = (same(after_best, after_undone),
                          all(torch.equal(opt_best[i]["exp_avg"], opt_undone[i]["exp_avg"]) for i in opt_best))
        if restores == "learner":  # the best travels in the checkpoint whole
            w = vehicle(bc_cache, restores=restores)
            w.load_state_dict(v.state_dict())
            assert set(w.best[1]) == set(v.learner.LEARNING_STATE)
    assert runs["learner"] == (True, True)
    assert runs["policy"] == (False, False)  # only the policy went back: the critic and duals did not


def test_rollback_restores_is_checked():
    from fleet_ray.config import FleetConfig
    from fleet_ray.validation import ConfigError

    assert FleetConfig().rollback_restores == "policy"
    with pytest.raises(ConfigError, match=r"fleet\.rollback_restores='critic'.*one of policy, learner"):
        FleetConfig(rollback_restores="critic")
