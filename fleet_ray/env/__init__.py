"""The truck environment: physics, IDM driver, gymnasium env `fleet_ray/Powertrain-v0`, OEM controller, metrics."""
import gymnasium as gym

from fleet_ray.env.config import EnvConfig, RewardWeights
from fleet_ray.env.environment import PowertrainEnv, make_env
from fleet_ray.env.metrics import evaluate, mpg
from fleet_ray.env.oem import OEMController

ENV_ID = "fleet_ray/Powertrain-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="fleet_ray.env.environment:PowertrainEnv")

__all__ = ["ENV_ID", "EnvConfig", "RewardWeights", "PowertrainEnv", "make_env", "evaluate", "mpg", "OEMController"]
