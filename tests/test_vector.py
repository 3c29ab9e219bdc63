"""Vector envs and worker processes: a dead worker is named, close never hangs, the trainer keeps
its checkpoint, and workers exit when their parent is killed (real SUMO in real processes)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from conftest import process_alive
from training.loop import Stage, TrainConfig, train
from training.vae.checkpoint import write_untrained_checkpoint
from training.vector import GuardedVectorEnv, WorkerDied, make_vector_env

KW = dict(scenario="intersection4", vehicles=0, control="speed", sim={"warmup_s": 0.5})


@pytest.mark.timeout(120)
def test_dead_worker_is_named_with_its_seed_and_close_returns():
    envs = make_vector_env(KW, 2)
    assert isinstance(envs, GuardedVectorEnv)
    try:
        envs.reset(seed=10)
        envs.step([1, 1])
        assert envs.seeds == [10, 11]
        victim = envs.env.processes[1]
        os.kill(victim.pid, signal.SIGKILL)
        victim.join(10)
        t0 = time.time()
        with pytest.raises(WorkerDied, match=rf"during step: env 1 \(worker pid {victim.pid}, exit code -9, episode seed 11\)"):
            envs.step([1, 1])
        assert time.time() - t0 < 10
    finally:
        t0 = time.time()
        envs.close()
        assert time.time() - t0 < 10


@pytest.mark.timeout(120)
def test_close_returns_after_a_worker_died_mid_step():
    envs = make_vector_env(KW, 2)
    envs.reset(seed=0)
    envs.env.step_async([1, 1])
    os.kill(envs.env.processes[0].pid, signal.SIGKILL)
    t0 = time.time()
    envs.close()
    assert time.time() - t0 < 10
    assert not any(p.is_alive() for p in envs.env.processes)


@pytest.mark.timeout(240)
def test_trainer_saves_a_checkpoint_when_a_worker_dies(tmp_path):
    vae = tmp_path / "vae"
    write_untrained_checkpoint(vae / "rec_plan_pred" / "vae.pt", heads=("rec", "plan", "pred"), profile="cpu", channels=8)
    cfg = TrainConfig(scenario="intersection4", method="ours", vae_dir=str(vae), control="speed", total_steps=10**6,
                      num_envs=2, learning_starts=50, buffer_size=2000, batch_size=16, curriculum=[Stage(0, 0)],
                      episode_length_s=5.0, env={"sim": {"warmup_s": 0.5}}, progress=False, log_every=20,
                      checkpoint_every=10**5, seed=0)
    out = tmp_path / "run"

    def kill_when_logging(envs):
        def watch():
            log = out / "train.csv"
            while not (log.is_file() and len(log.read_text().splitlines()) >= 3):
                time.sleep(0.05)
            os.kill(envs.env.processes[1].pid, signal.SIGKILL)
        threading.Thread(target=watch, daemon=True).start()

    with pytest.raises(WorkerDied, match=r"env 1 \(worker pid \d+, exit code -9.*checkpoint saved at step \d+"):
        train(cfg, out, instrument=kill_when_logging)
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["step"] >= 40


DATASET_BUILD = """
import sys
from sumo_bev.dataset import DatasetConfig, build
cfg = DatasetConfig(scenarios=["intersection4"], vehicles=0, episode_s=600.0, warmup_s=0.5, episodes_per_shard=50)
build(sys.argv[1], cfg, workers=2, progress=False, max_shards=2)
"""


@pytest.mark.timeout(120)
def test_dataset_workers_exit_when_their_parent_is_killed(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", DATASET_BUILD, str(tmp_path / "ds")], cwd=Path(__file__).parents[1])
    try:
        deadline, kids = time.time() + 60, []
        while time.time() < deadline and len(kids) < 2:
            time.sleep(0.2)
            r = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True)
            kids = [int(x) for x in r.stdout.split()]
            kids = [k for k in kids if "spawn_main" in Path(f"/proc/{k}/cmdline").read_text(errors="replace")]
        assert len(kids) == 2, "the builder did not start its two workers"
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(process_alive(k) for k in kids):
        time.sleep(0.1)
    assert not any(process_alive(k) for k in kids), "pool workers outlived their killed parent"
