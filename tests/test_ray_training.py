"""Training rollouts on Ray actors (training/ray_vector.py): the same vector interface as the local vector env,
the same episodes and weights under executor local and ray, and a killed actor named after a checkpoint (real
SUMO, real Ray on this machine)."""
from __future__ import annotations

import csv
import dataclasses
import os
import signal
import threading
import time

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray")

from sumo_bev.distributed import ray_session  # noqa: E402
from conftest import process_alive  # noqa: E402
from training.loop import Stage, TrainConfig, train  # noqa: E402
from training.vae.checkpoint import write_untrained_checkpoint  # noqa: E402
from training.vector import WorkerDied, make_vector_env  # noqa: E402

KW = dict(scenario="intersection4", vehicles=0, control="speed", sim={"warmup_s": 0.5, "episode_length_s": 2.0})


def _gone(pids, within_s: float = 15.0) -> bool:
    deadline = time.time() + within_s
    while time.time() < deadline and any(process_alive(p) for p in pids):
        time.sleep(0.1)
    return not any(process_alive(p) for p in pids)


@pytest.mark.timeout(120)
def test_the_ray_vector_env_steps_like_the_local_one():
    local, remote = make_vector_env(KW, 2), make_vector_env(KW, 2, "ray")
    try:
        assert remote.num_envs == 2
        assert remote.single_observation_space == local.single_observation_space
        assert remote.single_action_space == local.single_action_space
        (o1, i1), (o2, i2) = local.reset(seed=10), remote.reset(seed=10)
        np.testing.assert_array_equal(o1, o2)
        assert list(i2["episode_seed"]) == [10, 11] and remote.seeds == [10, 11]
        assert set(i1) == set(i2)
        ended = None
        for t in range(6):  # 2 s episodes at 0.5 s decisions: ends at step 4, the 5th step only resets
            a = np.array([t % 3, 2])
            r1, r2 = local.step(a), remote.step(a)
            for x, y in zip(r1[:4], r2[:4]):
                np.testing.assert_array_equal(x, y)
                assert x.dtype == y.dtype
            assert set(r1[4]) == set(r2[4])
            for k in ("time_s", "_time_s", "episode_seed", "_episode_seed"):
                np.testing.assert_array_equal(r1[4][k], r2[4][k])
            assert set(r1[4]["events"]) == set(r2[4]["events"])
            for k in r1[4]["events"]:
                np.testing.assert_array_equal(r1[4]["events"][k], r2[4]["events"][k])
            if ended is not None and t == ended + 1:  # NEXT_STEP autoreset: a fresh episode, reward 0, new seed
                assert list(r2[1]) == [0.0, 0.0] and not r2[2].any() and not r2[3].any()
                assert list(r2[4]["time_s"]) == [0.0, 0.0] and remote.seeds != [10, 11]
            if ended is None and (r2[2] | r2[3]).all():
                ended = t
        assert ended is not None, "the 2 s episodes did not end"
        assert remote.call("set_traffic", vehicles=3) == (True, True)
        assert [tc.vehicles for tc in remote.call("base_traffic")] == [3, 3]  # reached every actor
    finally:
        local.close()
        t0 = time.time()
        remote.close()
        assert time.time() - t0 < 15
    assert _gone(remote.pids)


def _cfg(vae, **kw) -> TrainConfig:
    base = dict(scenario="intersection4", method="ours", vae_dir=str(vae), control="speed", total_steps=120,
                num_envs=2, learning_starts=40, buffer_size=2000, batch_size=16, curriculum=[Stage(0, 0)],
                episode_length_s=5.0, env={"sim": {"warmup_s": 0.5}}, progress=False, log_every=20,
                checkpoint_every=10**5, seed=3)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def vae(tmp_path_factory):
    d = tmp_path_factory.mktemp("vae")
    write_untrained_checkpoint(d / "rec_plan_pred" / "vae.pt", heads=("rec", "plan", "pred"), profile="cpu", channels=8)
    return d


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.timeout(180)
def test_a_short_run_gives_the_same_episodes_and_weights_under_local_and_ray(vae, tmp_path):
    s_local = train(_cfg(vae), tmp_path / "local")
    s_ray = train(_cfg(vae, executor="ray"), tmp_path / "ray")
    assert not ray.is_initialized()  # the run's Ray session ended with it
    assert s_local["steps"] == s_ray["steps"] >= 120 and s_local["episodes"] == s_ray["episodes"] >= 2
    assert s_local["gradient_steps"] == s_ray["gradient_steps"] > 0
    rows_l, rows_r = _rows(tmp_path / "local" / "episodes.csv"), _rows(tmp_path / "ray" / "episodes.csv")
    assert len(rows_l) >= 2 and rows_l == rows_r  # reward, length, success, seed ... value for value
    a = torch.load(tmp_path / "local" / "checkpoint.pt", weights_only=True)["agent"]
    b = torch.load(tmp_path / "ray" / "checkpoint.pt", weights_only=True)["agent"]
    for net in ("q", "target"):
        assert a[net].keys() == b[net].keys()
        for k in a[net]:
            assert torch.equal(a[net][k], b[net][k]), f"{net}.{k} differs"


@pytest.mark.timeout(180)
def test_a_killed_actor_is_named_after_a_checkpoint_and_leaves_no_process(vae, tmp_path):
    out = tmp_path / "run"
    seen = {}

    def kill_when_logging(envs):
        seen["pids"] = list(envs.pids)

        def watch():
            log = out / "train.csv"
            while not (log.is_file() and len(log.read_text().splitlines()) >= 3):
                time.sleep(0.05)
            seen["seed"] = envs.seeds[1]
            os.kill(envs.pids[1], signal.SIGKILL)
        threading.Thread(target=watch, daemon=True).start()

    cfg = _cfg(vae, executor="ray", total_steps=10**6, learning_starts=20)
    t0 = time.time()
    with pytest.raises(WorkerDied, match=r"env 1 \(ray actor \w+, pid \d+, node [\d.]+ .*episode seed \d+\).*"
                                         r"checkpoint saved at step \d+") as e:
        train(cfg, out, instrument=kill_when_logging)
    assert f"pid {seen['pids'][1]}," in str(e.value) and f"episode seed {seen['seed']})" in str(e.value)
    assert time.time() - t0 < 120
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["step"] >= 40
    assert not ray.is_initialized()
    assert _gone(seen["pids"]), "an actor (its SUMO) outlived the run"
    # the same run resumes from that checkpoint, here under the other executor
    summary = train(dataclasses.replace(cfg, executor="local", total_steps=ck["step"] + 20), out)
    assert summary["starts"] == 2 and summary["steps"] >= ck["step"] + 20


@pytest.mark.timeout(60)
def test_executor_and_address_may_change_on_resume_and_are_checked(vae):
    from training.loop import changed_settings
    from sumo_bev.config import ConfigError

    a, b = _cfg(vae), _cfg(vae, executor="ray", ray_address="10.0.0.1:6379")
    a.validate(), b.validate()
    assert changed_settings(a, b) == []
    with pytest.raises(ConfigError, match="executor"):
        _cfg(vae, executor="dask").validate()


@pytest.mark.timeout(60)
def test_a_session_already_open_is_joined_and_kept():
    with ray_session(num_cpus=2):
        envs = make_vector_env(KW, 1, "ray")
        envs.reset(seed=0)
        envs.close()
        assert ray.is_initialized()
    assert not ray.is_initialized()


TRAIN_UNTIL_KILLED = """
import sys
from training.loop import Stage, TrainConfig, train
cfg = TrainConfig(scenario="intersection4", method="ours", vae_dir=sys.argv[1], control="speed", total_steps=10**6,
                  num_envs=2, learning_starts=20, buffer_size=2000, batch_size=16, curriculum=[Stage(0, 0)],
                  episode_length_s=5.0, env={"sim": {"warmup_s": 0.5}}, progress=False, checkpoint_every=10**5,
                  executor="ray")
train(cfg, sys.argv[2], instrument=lambda envs: open(sys.argv[3], "w").write(" ".join(map(str, envs.pids))))
"""


@pytest.mark.timeout(120)
def test_a_killed_trainer_leaves_no_actor_and_no_ray_process(vae, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    pids_file = tmp_path / "pids"
    p = subprocess.Popen([sys.executable, "-c", TRAIN_UNTIL_KILLED, str(vae), str(tmp_path / "run"), str(pids_file)],
                         cwd=Path(__file__).parents[1], stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not (pids_file.is_file() and pids_file.read_text()):
            time.sleep(0.2)
        assert pids_file.is_file(), "the trainer did not start its actors"
        time.sleep(2)
        actors = [int(x) for x in pids_file.read_text().split()]
        r = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True)
        ray_procs = [int(x) for x in r.stdout.split()]  # the local Ray's gcs, raylet, ... started by the trainer
        assert len(actors) == 2 and ray_procs
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait()
    assert _gone(actors + ray_procs, 20), "an actor or a Ray process outlived the killed trainer"


def test_the_local_executor_imports_no_ray():
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys, training.train, training.loop, training.vector\n"
            "from training.vector import make_vector_env\n"
            "assert 'ray' not in sys.modules, 'ray imported'\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parents[1], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.timeout(120)
def test_actors_that_encode_send_the_states_of_the_trainers_encoder(vae, tmp_path):
    from training.latent_env import FrozenRepresentation

    path = vae / "rec_plan_pred" / "vae.pt"
    enc = {"method": "ours", "path": str(path), "hazard_scale": None, "env": {}, "affordances": ["free"]}
    rep = FrozenRepresentation(path, use_hazard=True)
    local, remote = make_vector_env(KW, 2), make_vector_env(KW, 2, "ray", encode=enc)
    try:
        assert remote.encodes and remote.single_observation_space.shape == (rep.state_dim,)
        (bev, _), (states, info) = local.reset(seed=4), remote.reset(seed=4)
        np.testing.assert_allclose(states, rep(bev), rtol=0, atol=1e-5)
        for _ in range(5):
            bev, *_ = local.step(np.array([1, 2]))
            states, *_ = remote.step(np.array([1, 2]))
            np.testing.assert_allclose(states, rep(bev), rtol=0, atol=1e-5)
    finally:
        local.close()
        remote.close()
    s = train(_cfg(vae, executor="ray", ray_encode=True, total_steps=60), tmp_path / "run")
    assert s["steps"] >= 60 and s["gradient_steps"] > 0
    with pytest.raises(Exception, match="ray_encode"):
        _cfg(vae, ray_encode=True).validate()
