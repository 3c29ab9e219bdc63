"""The simulator's named error, in a module of its own so that every module that talks to SUMO can raise it."""


class SimulationError(RuntimeError):
    """SUMO refused a command; the message says which and why."""
