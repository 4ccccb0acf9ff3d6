"""Hybrid MPO agents: networks, losses (mpo, retrace), replay buffer, learner, behaviour cloning.

Only the typed config is imported with the package: `fleet_ray.config` reads `MPOConfig` and must not
pull in torch or gymnasium. The rest is imported on first use (`from fleet_ray.agents import
MPOLearner` works as before; PEP 562 module `__getattr__`).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from fleet_ray.lazy import lazy_members

from fleet_ray.agents.config import MPOConfig

if TYPE_CHECKING:
    from fleet_ray.agents.bc import clone_oem_policy, clone_policy
    from fleet_ray.agents.learner import MPOLearner
    from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
    from fleet_ray.agents.replay import ReplayBuffer

_LAZY = {  # name -> the module that defines it (imports torch)
    "clone_oem_policy": "fleet_ray.agents.bc",
    "clone_policy": "fleet_ray.agents.bc",
    "MPOLearner": "fleet_ray.agents.learner",
    "ActionSpec": "fleet_ray.agents.networks",
    "CriticNet": "fleet_ray.agents.networks",
    "PolicyNet": "fleet_ray.agents.networks",
    "ReplayBuffer": "fleet_ray.agents.replay",
}

__all__ = ["ActionSpec", "CriticNet", "MPOConfig", "MPOLearner", "PolicyNet", "ReplayBuffer", "clone_oem_policy",
           "clone_policy"]

__getattr__, __dir__ = lazy_members(__name__, _LAZY, __all__)
