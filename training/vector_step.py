"""Split vector steps: start one, work while the envs simulate, then wait for it (``TrainConfig.overlap``)."""
from __future__ import annotations


def start_step(envs, actions):
    """Start one vector step of ``envs`` and return the function that waits for it (it returns ``step``'s 5-tuple).

    Envs in other processes (training/vector.py's GuardedVectorEnv, Ray actors in training/ray_vector.py) simulate while
    the caller works, e.g. on a gradient update (``TrainConfig.overlap``); an in-process env steps when waited for.
    """
    if hasattr(envs, "step_async"):
        envs.step_async(actions)
        return envs.step_wait
    return lambda: envs.step(actions)
