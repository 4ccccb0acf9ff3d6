"""fleet_ray.fleet.builder: a vehicle's parts from the run's config, and a Vehicle driving with parts
built elsewhere (it reaches its learner only through core.VehicleLearner)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from fleet_config import tiny_config
from fleet_ray.fleet.builder import build_vehicle_parts, vehicle_seed
from fleet_ray.fleet.run import initial_policy
from fleet_ray.fleet.vehicle import Vehicle


def test_parts_follow_the_config_and_the_vehicle_seed(bc_cache):
    cfg = tiny_config("shared", bc_cache)
    start = initial_policy(cfg)
    a, b = build_vehicle_parts(1, cfg, start), build_vehicle_parts(1, cfg, start)
    assert a.peer is None  # only algo=peer distils its own group policy
    assert a.scenario.eval_route.name == b.scenario.eval_route.name
    # the route stream is the vehicle's own seed, the same in two builds and not vehicle 0's
    assert a.rng.integers(1 << 30) == b.rng.integers(1 << 30)
    assert np.random.default_rng(vehicle_seed(cfg.seed, 1)).integers(1 << 30) == \
        build_vehicle_parts(1, cfg, start).rng.integers(1 << 30)
    assert vehicle_seed(cfg.seed, 0) != vehicle_seed(cfg.seed, 1)
    # the learner is at the start, its anchor the start's policy
    for name, w in start.policy.items():
        torch.testing.assert_close(a.learner.policy_weights()[name], w)
        torch.testing.assert_close(a.learner.start_policy.state_dict()[name], w)
    peer = build_vehicle_parts(1, dataclasses.replace(cfg, algo="peer"), start)
    assert peer.peer is not None and peer.peer.vehicle_id == 1


class CountingLearner:
    """A VehicleLearner that passes every call to an MPO learner and counts the updates."""

    def __init__(self, inner):
        self._inner, self.updates = inner, 0

    def update(self, *args, **kwargs):
        self.updates += 1
        return self._inner.update(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._inner, name)


def test_a_vehicle_drives_and_learns_with_parts_built_elsewhere(bc_cache):
    cfg = tiny_config("individual", bc_cache)
    built = build_vehicle_parts(0, cfg, initial_policy(cfg))
    learner = CountingLearner(built.learner)
    v = Vehicle(0, cfg, None, None, parts=dataclasses.replace(built, learner=learner))
    assert v.learner is learner
    v.start_route()
    while not v.run_segment().route_done:
        pass
    assert learner.updates == v.updates > 0


def test_a_vehicle_needs_a_start_or_its_parts(bc_cache):
    with pytest.raises(ValueError, match="give a start or its parts"):
        Vehicle(0, tiny_config("individual", bc_cache), None, None)
