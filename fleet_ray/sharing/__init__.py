"""Group-policy distillation (advantage-weighted regression) and the IMPALA central learner."""
from fleet_ray.sharing.config import SharingConfig
from fleet_ray.sharing.group_learner import GroupPolicyLearner
from fleet_ray.sharing.impala import CentralLearner

__all__ = ["CentralLearner", "GroupPolicyLearner", "SharingConfig"]
