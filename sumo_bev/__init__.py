"""sumo-bev: a SUMO-backed testbed for learning driving policies from bird's-eye-view images.

    import sumo_bev
    env = sumo_bev.make("intersection5", vehicles=100, aggressive=0.2, control="full", seed=0)
    obs, info = env.reset()

or through gymnasium: ``gymnasium.make("sumo_bev/Intersection5-v0", vehicles=50)``.
"""
from gymnasium.envs.registration import register, registry

from .channels import CHANNELS
from .config import ConfigError, EnvConfig
from .env import SumoBEVEnv, make
from .scenario import ScenarioError

__all__ = ["CHANNELS", "ConfigError", "EnvConfig", "ScenarioError", "SumoBEVEnv", "make"]
__version__ = "0.1.0"

for _env_id, _scenario in (("sumo_bev/Roundabout-v0", "roundabout"), ("sumo_bev/Intersection5-v0", "intersection5"),
                           ("sumo_bev/Intersection4-v0", "intersection4")):
    if _env_id not in registry:
        register(id=_env_id, entry_point="sumo_bev.env:SumoBEVEnv", kwargs={"scenario": _scenario}, disable_env_checker=True)
