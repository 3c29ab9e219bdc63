"""The executor switch of every long job: ``local`` (this machine's processes, the default; Ray is not imported)
or ``ray`` (Ray actors and tasks, on a cluster when an address is given).

:func:`ray_session` is the one place that starts Ray: with an address it joins that cluster (``ray start
--head`` / ``ray start --address``, or ``auto``); without one it starts Ray on this machine with ``num_cpus``
CPUs and no dashboard. It shuts Ray down again only if it started it, so callers nest.
"""
from __future__ import annotations

from contextlib import contextmanager

EXECUTORS = ("local", "ray")


class ExecutorError(RuntimeError):
    """An executor that cannot be used here (unknown name, Ray missing, cluster unreachable)."""


def check_executor(executor: str, where: str = "executor") -> str:
    if executor not in EXECUTORS:
        raise ExecutorError(f"{where} must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    return executor


def add_executor_args(ap, local: str, ray: str, default_cluster: str, aliases: tuple[str, ...] = ()) -> None:
    """``--executor local|ray`` and ``--ray-address ADDR`` on an argparse parser (``dest`` executor / ray_address),
    the same for every long job; ``local`` / ``ray``: what each executor runs for this command, ``default_cluster``:
    what happens without an address; ``aliases``: older names of ``--ray-address``."""
    ap.add_argument("--executor", choices=EXECUTORS, default="local",
                    help=f"local: {local} (the default; Ray is not imported); ray: {ray}")
    ap.add_argument("--ray-address", *aliases, dest="ray_address", default=None, metavar="ADDR",
                    help="with --executor ray: the cluster to join (HOST:PORT of `ray start --head`, or auto); "
                         f"default: {default_cluster}")


def import_ray():
    """Ray, or an ExecutorError that says how to install it."""
    try:
        import ray
    except ImportError:
        raise ExecutorError("executor 'ray' needs Ray: pip install 'sumo-bev[ray]'") from None
    return ray


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None, num_gpus: int | None = None):
    """Yield the ``ray`` module with Ray initialised (see the module docstring); shut it down after, if started here."""
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                # address "local": a new instance here, even when a `ray start` cluster runs on this machine
                # (ray.init() without an address would join the latest one, RAY_ADDRESS included)
                ray.init(address="local", num_cpus=num_cpus, num_gpus=num_gpus, log_to_driver=False,
                         include_dashboard=False)
        except ConnectionError as e:
            raise ExecutorError(f"cannot reach the Ray cluster at {address!r}: {e}") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()
