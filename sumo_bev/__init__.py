"""sumo-bev: a SUMO-backed testbed for learning driving policies from bird's-eye-view images.

    import sumo_bev
    env = sumo_bev.make("intersection5", vehicles=100, aggressive=0.2, control="full", seed=0)
    obs, info = env.reset()

or through gymnasium: ``gymnasium.make("sumo_bev/Intersection5-v0", vehicles=50)``.
Submodules are imported on first use, so ``python -m sumo_bev.<tool>`` stays clean.
"""
from gymnasium.envs.registration import register, registry

__all__ = ["CHANNELS", "ConfigError", "EnvConfig", "ScenarioError", "SumoBEVEnv", "make"]
__version__ = "0.1.0"

_LAZY = {"CHANNELS": "channels", "ConfigError": "config", "EnvConfig": "config", "ScenarioError": "scenario",
         "SumoBEVEnv": "env"}


def make(scenario="intersection5", vehicles: int = 100, aggressive: float = 0.2, control: str = "full",
         seed=None, render_mode=None, **overrides):
    """Create an environment; see :func:`sumo_bev.env.make`."""
    from .env import make as _make

    return _make(scenario, vehicles=vehicles, aggressive=aggressive, control=control, seed=seed,
                 render_mode=render_mode, **overrides)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'sumo_bev' has no attribute {name!r}")


for _env_id, _scenario in (("sumo_bev/Roundabout-v0", "roundabout"), ("sumo_bev/Intersection5-v0", "intersection5"),
                           ("sumo_bev/Intersection4-v0", "intersection4")):
    if _env_id not in registry:
        register(id=_env_id, entry_point="sumo_bev.env:SumoBEVEnv", kwargs={"scenario": _scenario})
