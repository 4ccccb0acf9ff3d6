"""Group-policy distillation (advantage-weighted regression) and the IMPALA central learner.

Only the typed config is imported with the package: `fleet_ray.config` reads `SharingConfig` and must
not pull in torch. The learners are imported on first use (`from fleet_ray.sharing import
GroupPolicyLearner` works as before; PEP 562 module `__getattr__`, as in fleet_ray.agents).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from fleet_ray.lazy import lazy_members

from fleet_ray.sharing.config import SharingConfig

if TYPE_CHECKING:
    from fleet_ray.sharing.group_learner import GroupPolicyLearner
    from fleet_ray.sharing.impala import CentralLearner

_LAZY = {  # name -> the module that defines it (imports torch)
    "GroupPolicyLearner": "fleet_ray.sharing.group_learner",
    "CentralLearner": "fleet_ray.sharing.impala",
}

__all__ = ["CentralLearner", "GroupPolicyLearner", "SharingConfig"]

__getattr__, __dir__ = lazy_members(__name__, _LAZY, __all__)
