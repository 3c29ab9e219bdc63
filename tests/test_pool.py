"""evaluation.pool: a worker that dies between units is named, not a BrokenPipeError."""
import os
import threading
import time

import pytest

from evaluation.pool import run_units
from sumo_bev.procs import WorkerDied


def _init():
    pass


def _run_then_exit_soon(task, on_episode):
    """Report the unit, then end the process 0.1 s later (before the parent sends the next unit)."""
    on_episode({})
    threading.Timer(0.1, os._exit, (3,)).start()
    return task


@pytest.mark.timeout(60)
def test_a_worker_that_dies_after_its_result_is_named_with_the_next_unit():
    results = []

    def slow_on_result(r):
        results.append(r)
        time.sleep(0.6)              # the worker is gone by the time the next unit is sent

    with pytest.raises(WorkerDied) as err:
        run_units(["a", "b", "c"], 1, _run_then_exit_soon, _init, (), lambda t, k: f"unit {t}, episode {k}",
                  slow_on_result)
    assert results == ["a"]
    assert "exit code 3" in str(err.value) and "died running unit b, episode 0" in str(err.value)
