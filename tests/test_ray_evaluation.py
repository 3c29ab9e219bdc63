"""Evaluation on Ray actors (``--executor ray``): the same files as the local executor, byte for byte; a killed
actor is named with its unit and episode seed, what finished is kept and the next run resumes; nothing is left
running. The local executor never imports Ray.

Real SUMO, real Ray (a local instance with 2 CPUs per evaluation), real (tiny) trained policy: the ``tiny``
fixture of test_evaluation (a 5-step VAE and a 200-step DQN).
"""
from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import process_alive
from evaluation.episodes import evaluate
from evaluation.protocol import PROTOCOL_KEYS, eval_seed
from sumo_bev.procs import WorkerDied
from test_evaluation import tiny  # noqa: F401 - the session fixture (tiny VAE + DQN policy)

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")
ROOT = Path(__file__).resolve().parents[1]
FILES = ("episodes.csv", "results.csv", "summary.csv", "tables.md", "config.json")


@pytest.fixture
def ray():
    return pytest.importorskip("ray")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _descendants(pid: int) -> dict[int, str]:
    """pid -> cmdline of every live process below `pid`."""
    children: dict[int, list[int]] = {}
    cmd: dict[int, str] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            cmd[int(d)] = Path(f"/proc/{d}/cmdline").read_text(errors="replace").replace("\0", " ").strip()
        except OSError:
            continue
        children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(d))
    out, todo = {}, list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out[p] = cmd.get(p, "")
        todo += children.get(p, [])
    return out


def _actor_pids() -> list[int]:
    return sorted(p for p, c in _descendants(os.getpid()).items() if c.startswith("ray::EvaluationActor"))


class Watch:
    """Records every Ray process started below this one (raylet, GCS, workers, actors) while it runs."""

    def __init__(self):
        self.seen: dict[int, str] = {}
        self.actors: set[int] = set()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)

    def _loop(self):
        while not self._stop.is_set():
            for p, c in _descendants(os.getpid()).items():
                if "ray" in c:
                    self.seen.setdefault(p, c)
                if c.startswith("ray::EvaluationActor"):
                    self.actors.add(p)
            time.sleep(0.1)

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()

    def left_behind(self, within_s: float = 10.0) -> dict[int, str]:
        deadline = time.time() + within_s
        while True:
            left = {p: c for p, c in self.seen.items() if process_alive(p)}
            if not left or time.time() > deadline:
                return left
            time.sleep(0.2)


# --------------------------------------------------------------------------------------
# the switch
# --------------------------------------------------------------------------------------


def test_every_evaluating_command_takes_the_executor_flags_and_it_is_no_protocol_key(capsys):
    from evaluation.evaluate import build_parser
    from evaluation.select import main as select_main

    a = build_parser("x", "", "intersection5").parse_args(["--out", "o", "--executor", "ray", "--ray-address", "h:6379"])
    assert (a.executor, a.ray_address) == ("ray", "h:6379")
    a = build_parser("x", "", "intersection4").parse_args(["--out", "o"])  # generalise's parser
    assert (a.executor, a.ray_address) == ("local", None)
    with pytest.raises(SystemExit):
        select_main(["--help"])
    assert "--executor {local,ray}" in capsys.readouterr().out
    assert "executor" not in PROTOCOL_KEYS and "workers" not in PROTOCOL_KEYS
    with pytest.raises(ValueError, match="--executor must be one of local, ray"):
        evaluate(["always_brake"], "unused", executor="slurm", progress=False)
    with pytest.raises(ValueError, match="--ray-address h:1 is for --executor ray"):
        evaluate(["always_brake"], "unused", ray_address="h:1", progress=False)


@pytest.mark.timeout(120)
def test_the_local_executor_runs_without_ray(tmp_path):
    """With `import ray` failing, local evaluations (in-process and worker processes) run, and --executor ray says
    how to install Ray."""
    code = f"""
import sys
sys.modules["ray"] = None          # import ray raises ImportError
from evaluation.evaluate import main
common = ["--policy", "always_brake", "--references", "none", "--vehicles", "0", "--runs", "2", "--episodes", "1",
          "--set", "sim.episode_length_s=3", "--set", "sim.warmup_s=1", "--no-progress"]
assert main(common + ["--out", {str(tmp_path / 'one')!r}]) == 0
assert main(common + ["--out", {str(tmp_path / 'two')!r}, "--workers", "2"]) == 0
assert main(common + ["--out", {str(tmp_path / 'ray')!r}, "--executor", "ray", "--runs", "3"]) == 2
assert "ray" not in sys.modules or sys.modules["ray"] is None
"""
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=110,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == 0, p.stderr[-3000:]
    assert "error: executor 'ray' needs Ray: pip install 'sumo-bev[ray]'" in p.stderr
    assert len(_rows(tmp_path / "one" / "results.csv")) == len(_rows(tmp_path / "two" / "results.csv")) == 2


# --------------------------------------------------------------------------------------
# same seeds, same files
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(240)
def test_local_and_ray_give_byte_identical_files_and_resume_each_other(ray, tiny, tmp_path):  # noqa: F811
    policies = [str(tiny["policy"]), "rule", "always_brake"]
    kw = dict(vehicles="3", episodes=2, aggressive=0.0, env={"sim": {"episode_length_s": 5.0, "warmup_s": 2.0}},
              progress=False, threads=1, record=1, record_every=5)
    from sumo_bev.distributed import ray_session

    loc = evaluate(policies, tmp_path / "local", runs=2, **kw)          # in this process, the policies preloaded
    part = tmp_path / "mixed"
    with Watch() as w:
        with ray_session(None, num_cpus=2):                              # one Ray for both (evaluate nests in it)
            on_ray = evaluate(policies, tmp_path / "ray", runs=2, workers=2, executor="ray", **kw)
            assert evaluate(policies, part, runs=1, workers=2, executor="ray", **kw)["units_run"] == 3
    assert loc["units_run"] == on_ray["units_run"] == 6 and len(w.actors) == 4
    for f in FILES:
        assert (tmp_path / "ray" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f
    gifs = sorted(p.name for p in (tmp_path / "local" / "gifs").iterdir())
    assert len(gifs) == 3 and sorted(p.name for p in (tmp_path / "ray" / "gifs").iterdir()) == gifs
    for g in gifs:                                                       # written by the actors, the same frames
        assert (tmp_path / "ray" / "gifs" / g).read_bytes() == (tmp_path / "local" / "gifs" / g).read_bytes(), g
    eps = _rows(tmp_path / "ray" / "episodes.csv")
    assert len(eps) == 12 and {e["method"] for e in eps} == {"ours", "rule", "always_brake"}
    assert len({e["reward"] for e in eps}) > 2                           # not every row standing still
    assert w.left_behind() == {}, "Ray processes left after the evaluation"
    # a folder started on Ray resumes locally (the executor is no protocol key) and ends as the local one
    assert evaluate(policies, part, runs=2, **kw)["units_run"] == 3
    assert "executor" not in json.loads((part / "config.json").read_text())
    for f in FILES:
        assert (part / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f


# --------------------------------------------------------------------------------------
# a dead actor
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(240)
def test_a_killed_actor_is_named_what_finished_is_kept_and_the_next_run_resumes(ray, tmp_path):
    killed = {}
    kw = dict(scenario="intersection4", vehicles=[0], runs=4, episodes=4, aggressive=0.0,
              env={"sim": {"episode_length_s": 12.0, "warmup_s": 1.0}}, workers=2, progress=False, threads=1,
              executor="ray")

    def kill_an_actor_after_the_first_result():
        while not (tmp_path / "results.csv").is_file():
            time.sleep(0.05)
        pids = _actor_pids()
        killed["pid"], killed["t"] = pids[0], time.time()
        os.kill(pids[0], signal.SIGKILL)

    threading.Thread(target=kill_an_actor_after_the_first_result, daemon=True).start()
    with Watch() as w:
        with pytest.raises(WorkerDied) as err:
            evaluate(["always_brake"], tmp_path, **kw)
    assert time.time() - killed["t"] < 10
    m = re.match(rf"evaluation actor \(pid {killed['pid']} on [\d.]+\) died running always_brake on intersection4, "
                 r"0 vehicles, run (\d), episode (\d) \(seed (\d+)\): ", str(err.value))
    assert m, str(err.value)
    run, episode, seed = map(int, m.groups())
    assert seed == eval_seed(run, episode)
    finished = _rows(tmp_path / "results.csv")
    done = {int(r["run"]) for r in finished}
    assert done and run not in done                 # its unit is not reported as finished; the others are kept
    eps = _rows(tmp_path / "episodes.csv")
    assert {int(e["run"]) for e in eps} == done and len(eps) == 4 * len(done)
    assert w.left_behind() == {}, "Ray processes left after the dead actor"
    # the same command again: only the missing units run, no row twice
    again = evaluate(["always_brake"], tmp_path, **kw)
    assert again["units_run"] == 4 - len(done)
    results, eps = _rows(tmp_path / "results.csv"), _rows(tmp_path / "episodes.csv")
    assert sorted(int(r["run"]) for r in results) == [0, 1, 2, 3]
    assert [r for r in results if int(r["run"]) in done] == finished
    keys = [(e["run"], e["episode"]) for e in eps]
    assert len(keys) == len(set(keys)) == 16
    assert sorted(int(e["seed"]) for e in eps) == sorted(eval_seed(r, k) for r in range(4) for k in range(4))
