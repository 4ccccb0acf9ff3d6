"""The parts of a vehicle, assembled from the run's config (a builder in the manner of Acme's).

`build_vehicle_parts` makes what a `Vehicle` is made of: its scenario (training routes and the
evaluation route), its learner put at the run's common start, its own group learner where the scheme
distils from peers (algo=peer), and its random stream. `Vehicle` drives routes with these parts and
holds the run's state (routes done, the group policy it follows, checkpoints); it reaches its learner
only through `core.VehicleLearner`. A test or a benchmark that wants another learner builds the
parts itself and hands them to `Vehicle(..., parts=...)`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from fleet_ray.agents import MPOLearner
from fleet_ray.agents.bc import StartingPoint
from fleet_ray.core import VehicleLearner
from fleet_ray.env import PowertrainEnv
from fleet_ray.fleet.peer import PeerGroup
from fleet_ray.routes import build_scenario
from fleet_ray.schemes import scheme

if TYPE_CHECKING:
    from fleet_ray.config import RunConfig
    from fleet_ray.routes.scenarios import Scenario


def vehicle_seed(seed: int, vehicle_id: int) -> int:
    """The seed of vehicle `vehicle_id`'s learner and of its route stream in a run seeded `seed`."""
    return int(np.random.SeedSequence([seed, vehicle_id]).generate_state(1)[0])


@dataclass
class VehicleParts:
    """What a vehicle is made of (fleet_ray.fleet.vehicle.Vehicle)."""

    scenario: "Scenario"  # its training routes and the evaluation route
    learner: VehicleLearner  # at the run's start, its anchor the start's policy
    peer: PeerGroup | None  # algo=peer: its own group learner; None for every other scheme
    rng: np.random.Generator  # its routes, their resets and their randomised physics


def build_vehicle_parts(vehicle_id: int, cfg: "RunConfig",
                        start: StartingPoint | dict[str, torch.Tensor]) -> VehicleParts:
    """Vehicle `vehicle_id`'s parts for the run `cfg`. `start`: the common StartingPoint (policy,
    warmed-up critic, the clone's experience), or policy weights alone (a fresh critic and an empty
    buffer); either way the anchor trust region is measured from the start's policy."""
    scenario = build_scenario(cfg.scenario, cfg.fleet.size)
    spaces = PowertrainEnv(scenario.eval_route, cfg.env, randomize=False)
    learner = MPOLearner(spaces.observation_space, spaces.action_space, cfg.agent,
                         seed=vehicle_seed(cfg.seed, vehicle_id))
    if isinstance(start, StartingPoint):
        start.begin(learner)
    else:
        learner.load_policy_weights(start)
        learner.set_anchor(start)
    peer = None
    if scheme(cfg.algo).distils_from_peers:  # its group learner starts at the start's policy (its version 0)
        peer = PeerGroup(vehicle_id, cfg, getattr(start, "policy", start), spaces.observation_space,
                         spaces.action_space)
    return VehicleParts(scenario=scenario, learner=learner, peer=peer,
                        rng=np.random.default_rng(vehicle_seed(cfg.seed, vehicle_id)))
