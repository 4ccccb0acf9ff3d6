"""Hybrid MPO agents: networks, losses (mpo, retrace), replay buffer, learner, behaviour cloning."""
from fleet_ray.agents.bc import clone_oem_policy, clone_policy
from fleet_ray.agents.config import MPOConfig
from fleet_ray.agents.learner import MPOLearner
from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
from fleet_ray.agents.replay import ReplayBuffer

__all__ = ["ActionSpec", "CriticNet", "MPOConfig", "MPOLearner", "PolicyNet", "ReplayBuffer", "clone_oem_policy",
           "clone_policy"]
