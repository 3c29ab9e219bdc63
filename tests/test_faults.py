"""The fault battery of issue 31: damaged model files and disk faults are named errors, never silent.

* every model file kind (trainer ``checkpoint.pt``, ``policy.pt``, a VAE's ``checkpoint.pt`` / ``vae.pt``, the shipped
  ``models/``): a flipped byte or a truncated file is a :class:`sumo_bev.atomic.ModelFileError` naming the file, at
  load and at every command that reads it (exit 2, ``error: ...``); NaN / inf weights are never written;
* a full disk (a size-limited tmpfs, filled) and a read-only output (a tmpfs remounted read-only: tests run as
  root, for whom chmod does not stop a write) and a file where the output folder should be: one named error per
  command (dataset with 1 and 2 workers, VAE, trainer, evaluation), no traceback, no segfault, nothing half-written
  left, a failed start leaves no folder behind;
* resume says what it does; the episode in progress at a checkpoint gets its row on resume.

The tmpfs tests need ``mount`` (root with CAP_SYS_ADMIN, as in this project's containers); elsewhere they skip.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sumo_bev import atomic
from sumo_bev.atomic import ModelFileError, OutputError

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")
ROOT = Path(__file__).resolve().parents[1]
ENV = {"sim": {"warmup_s": 2.0, "episode_length_s": 6.0}, "decision_s": 0.1}
DATASET = ["--config", None, "--scenarios", "intersection5", "--episodes-per-shard", "1", "--vehicles", "10"]


# --------------------------------------------------------------------------------------
# helpers: damage, small filesystems
# --------------------------------------------------------------------------------------


def flip(path: Path, where: float = 0.5) -> None:
    """Flip every bit of one byte of ``path`` (at ``where`` of its length)."""
    data = bytearray(path.read_bytes())
    i = min(len(data) - 1, int(len(data) * where))
    data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


DAMAGES = {"flip_start": lambda p: flip(p, 0.0), "flip_middle": lambda p: flip(p, 0.5),
           "flip_end": lambda p: flip(p, 1.0), "truncate_half": truncate,
           "truncate_last_byte": lambda p: p.write_bytes(p.read_bytes()[:-1])}


class Mounts:
    """tmpfs mounts made by a test, unmounted when it ends."""

    def __init__(self, base: Path):
        self.base, self.made = base, []

    def tmpfs(self, name: str, size_kb: int = 64, read_only: bool = False) -> Path:
        d = self.base / name
        d.mkdir(parents=True)
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(d)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()[:80]}): no real full disk to test")
        self.made.append(d)
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(d)], check=True)
        return d

    def full(self, name: str, size_kb: int = 64) -> Path:
        """A tmpfs with no free block left (its filler file sits in a folder of its own)."""
        d = self.tmpfs(name, size_kb)
        with open(d / ".filler", "wb", buffering=0) as f, contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * 4096)
        return d

    def close(self):
        for d in reversed(self.made):
            subprocess.run(["umount", "-l", str(d)], capture_output=True)


@pytest.fixture
def mounts(tmp_path):
    m = Mounts(tmp_path / "mnt")
    yield m
    m.close()


def files_under(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and p.name != ".filler")


def named(err: str, *parts: str) -> None:
    """stderr of a command that failed as it should: one 'error: ...' line naming ``parts``, no traceback."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1, err
    print(lines[0], file=sys.__stderr__)  # shown with pytest -s
    for p in parts:
        assert p in lines[0], (p, lines[0])


# --------------------------------------------------------------------------------------
# artefacts: a tiny dataset, VAE, trained policy (once per module)
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    from sumo_bev import dataset as ds
    from training.loop import Stage, TrainConfig, train
    from training.vae.__main__ import main as vae_main

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("faults")
    try:
        (root / "ds.yaml").write_text("episode_s: 8.0\nwarmup_s: 5.0\nframe_every: 4\n")
        ds.build(root / "data", ds.DatasetConfig(scenarios=["intersection5"], episodes_per_shard=1, vehicles=10,
                                                 episode_s=8.0, warmup_s=5.0, frame_every=4, frames=1),
                 workers=1, progress=False, max_shards=2)
        assert vae_main(VAE_ARGS(root / "data", root / "vae")) == 0
        cfg = TrainConfig(scenario="intersection5", method="ours", encoder=str(root / "vae" / "vae.pt"), control="speed",
                          total_steps=120, num_envs=1, learning_starts=40, batch_size=16, buffer_size=500,
                          curriculum=[Stage(0, 0)], env=ENV, progress=False, device="cpu", checkpoint_every=60,
                          torch_threads=1)
        train(cfg, root / "run")
    finally:
        torch.set_num_threads(before)
    return {"root": root, "data": root / "data", "vae": root / "vae" / "vae.pt", "vae_run": root / "vae",
            "run": root / "run", "policy": root / "run" / "policy.pt", "ds_yaml": root / "ds.yaml"}


def VAE_ARGS(data, out, steps=4):
    return ["--data", str(data), "--out", str(out), "--profile", "cpu", "--max-steps", str(steps), "--channels", "8",
            "--batch-size", "8", "--no-progress", "--set", "threads=1"]


def TRAIN_ARGS(art, out, steps=120, encoder=None):
    return ["--out", str(out), "--method", "ours", "--encoder", str(encoder or art["vae"]), "--control", "speed",
            "--steps", str(steps), "--num-envs", "1", "--set", "learning_starts=40", "--set", "batch_size=16",
            "--set", "buffer_size=500", "--set", "curriculum=[{vehicles: 0, steps: 0}]", "--set", f"env={ENV}",
            "--set", "progress=false", "--set", "device=cpu", "--set", "checkpoint_every=60", "--set",
            "torch_threads=1"]


def EVAL_ARGS(art, out, policy=None, encoder=None):
    args = ["--policy", str(policy or art["policy"]), "--scenario", "intersection5", "--vehicles", "0", "--runs", "1",
            "--episodes", "1", "--workers", "1", "--references", "none", "--no-progress", "--out", str(out),
            "--set", "sim.episode_length_s=4", "--set", "sim.warmup_s=1"]
    return args + (["--encoder", str(encoder)] if encoder else [])


def copy_model(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
    if atomic.checksum_path(src).is_file():
        shutil.copyfile(atomic.checksum_path(src), atomic.checksum_path(dst))
    return dst


# --------------------------------------------------------------------------------------
# 1. model files: checksums, damage, NaN
# --------------------------------------------------------------------------------------


def test_every_model_file_is_written_with_a_checksum_that_sha256sum_accepts(art):
    for p in (art["policy"], art["run"] / "checkpoint.pt", art["vae"], art["vae_run"] / "checkpoint.pt"):
        side = atomic.checksum_path(p)
        digest, name = side.read_text().split()
        assert name == p.name and digest == hashlib.sha256(p.read_bytes()).hexdigest()
        assert subprocess.run(["sha256sum", "-c", side.name], cwd=p.parent, capture_output=True).returncode == 0


def test_the_shipped_models_carry_checksums_that_verify():
    shipped = sorted((ROOT / "models").rglob("*.pt"))
    assert len(shipped) >= 19
    for p in shipped:
        assert atomic.checksum_path(p).is_file(), f"{p}: no checksum sidecar"
        atomic.verify(p)  # raises on a mismatch


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("kind", ["policy", "train_checkpoint", "vae", "vae_checkpoint", "shipped_policy",
                                  "shipped_vae"])
def test_a_damaged_model_file_is_a_named_error(art, tmp_path, kind, damage):
    from training.policy_file import read_policy_file
    from training.vae.checkpoint import load_checkpoint

    src, load = {"policy": (art["policy"], read_policy_file),
                 "train_checkpoint": (art["run"] / "checkpoint.pt", read_policy_file),
                 "vae": (art["vae"], load_checkpoint),
                 "vae_checkpoint": (art["vae_run"] / "checkpoint.pt", load_checkpoint),
                 "shipped_policy": (ROOT / "models/intersection5/ours/seed0/policy.pt", read_policy_file),
                 "shipped_vae": (ROOT / "models/vae/rec/vae.pt", load_checkpoint)}[kind]
    p = copy_model(src, tmp_path / kind / src.name)
    load(p)  # intact: loads
    DAMAGES[damage](p)
    with pytest.raises(ModelFileError) as e:
        load(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: damaged ") and "SHA-256 does not match" in msg and "weights_only" not in msg
    assert "re-export" in msg or "run the training command again" in msg or "move it away" in msg


def test_nan_weights_are_refused_at_save_and_the_good_file_stays(tmp_path):
    from training.policy_file import read_policy_file, write_policy

    p = tmp_path / "policy.pt"
    good = {"q": {"w": torch.ones(3)}, "method": "ours", "state_dim": 3, "n_actions": 3, "encoder": ""}
    write_policy(good, p)
    before = p.read_bytes(), atomic.checksum_path(p).read_text()
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ModelFileError, match=r"policy.pt: refusing to write a policy file with non-finite values "
                                                 r"\(q.w \(1 of 3 values\)"):
            write_policy({**good, "q": {"w": torch.tensor([1.0, bad, 2.0])}}, p)
    assert (p.read_bytes(), atomic.checksum_path(p).read_text()) == before
    assert read_policy_file(p)["q"]["w"].sum() == 3
    assert not [q.name for q in tmp_path.iterdir() if q.name not in ("policy.pt", "policy.pt.sha256")]


def test_an_old_file_without_checksum_loads_with_one_warning_line_and_nan_in_it_is_refused(tmp_path, capsys):
    from training.policy_file import read_policy_file

    p = tmp_path / "old.pt"
    torch.save({"q": {"w": torch.ones(3)}, "method": "ours", "state_dim": 3, "n_actions": 3, "encoder": ""}, p)
    read_policy_file(p)
    read_policy_file(p)
    err = capsys.readouterr().err
    assert err == f"warning: {p}: no checksum (old.pt.sha256 missing, a file from before checksums): loaded unverified\n"
    torch.save({"q": {"w": torch.tensor([float("nan")])}, "method": "ours", "state_dim": 3, "n_actions": 3,
                "encoder": ""}, p)
    with pytest.raises(ModelFileError, match="holds non-finite values"):
        read_policy_file(p)


@pytest.mark.parametrize("killed_at", ["data_rename", "sidecar_rename"])
def test_a_kill_between_the_two_renames_leaves_a_file_that_verifies(tmp_path, monkeypatch, killed_at):
    p = tmp_path / "checkpoint.pt"
    atomic.torch_save({"w": torch.zeros(4)}, p)
    real = os.replace
    seen = []

    def replace(src, dst):
        seen.append(Path(dst).name)
        target = "checkpoint.pt" if killed_at == "data_rename" else "checkpoint.pt.sha256"
        if Path(dst).name == target and seen.count(target) == (1 if killed_at == "data_rename" else 2):
            raise KeyboardInterrupt  # as a kill would stop it here
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        atomic.torch_save({"w": torch.ones(4)}, p)
    monkeypatch.setattr(atomic.os, "replace", real)
    expect = 0.0 if killed_at == "data_rename" else 4.0
    assert float(atomic.torch_load(p)["w"].sum()) == expect


def test_ENOSPC_at_the_write_call_is_a_named_error_and_the_old_file_stays(tmp_path, monkeypatch):
    """Where no tmpfs can be mounted: the full disk simulated at the file's write call."""
    import builtins
    import errno

    p = tmp_path / "vae.pt"
    atomic.torch_save({"w": torch.zeros(4)}, p, "VAE checkpoint")
    real_open = builtins.open

    class Full:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(bytes(data[:100]))
            self.f.flush()  # what reached the disk before it filled
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, k):
            return getattr(self.f, k)

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.f.close()

    monkeypatch.setattr(builtins, "open", lambda f, mode="r", *a, **k: Full(real_open(f, mode, *a, **k))
                        if "w" in mode and ".tmp" in str(f) else real_open(f, mode, *a, **k))
    with pytest.raises(OutputError, match=r"vae.pt: cannot write it: no space left on the device; 100 bytes of it "
                                          r"were written and removed; free space and"):
        atomic.torch_save({"w": torch.ones(4)}, p, "VAE checkpoint")
    monkeypatch.undo()
    assert float(atomic.torch_load(p)["w"].sum()) == 0 and sorted(q.name for q in tmp_path.iterdir()) == \
        ["vae.pt", "vae.pt.sha256"]


# --------------------------------------------------------------------------------------
# the commands: damaged inputs
# --------------------------------------------------------------------------------------


def test_trainer_resume_from_a_damaged_checkpoint_is_named_and_writes_nothing(art, tmp_path, capsys):
    from training.train import main as train_main

    for damage in ("flip_middle", "truncate_half"):
        run = tmp_path / damage
        shutil.copytree(art["run"], run)
        (run / "policy.pt").unlink()
        atomic.checksum_path(run / "policy.pt").unlink()
        DAMAGES[damage](run / "checkpoint.pt")
        assert train_main(TRAIN_ARGS(art, run, steps=240)) == 2
        named(capsys.readouterr().err, f"{run / 'checkpoint.pt'}: damaged training checkpoint", "move it away")
        assert not (run / "policy.pt").exists()


def test_training_with_a_damaged_encoder_is_named(art, tmp_path, capsys):
    from training.train import main as train_main

    enc = copy_model(art["vae"], tmp_path / "enc" / "vae.pt")
    flip(enc)
    assert train_main(TRAIN_ARGS(art, tmp_path / "run", encoder=enc)) == 2
    named(capsys.readouterr().err, f"{enc}: damaged VAE checkpoint")
    assert not (tmp_path / "run").exists()  # a failed start leaves nothing behind


def test_vae_resume_from_a_damaged_checkpoint_is_named(art, tmp_path, capsys):
    from training.vae.__main__ import main as vae_main

    run = tmp_path / "vae"
    shutil.copytree(art["vae_run"], run)
    flip(run / "checkpoint.pt")
    assert vae_main(VAE_ARGS(art["data"], run, steps=8)) == 2
    named(capsys.readouterr().err, f"{run / 'checkpoint.pt'}: damaged VAE checkpoint")


@pytest.mark.parametrize("which", ["policy", "encoder"])
def test_evaluation_with_a_damaged_policy_or_vae_is_named(art, tmp_path, capsys, which):
    from evaluation.evaluate import main as evaluate_main

    pol = copy_model(art["policy"], tmp_path / "p" / "policy.pt")
    enc = copy_model(art["vae"], tmp_path / "p" / "vae.pt")
    flip(pol if which == "policy" else enc)
    assert evaluate_main(EVAL_ARGS(art, tmp_path / "eval", policy=pol, encoder=enc)) == 2
    named(capsys.readouterr().err, f"{pol if which == 'policy' else enc}: damaged")
    assert not (tmp_path / "eval").exists()


# --------------------------------------------------------------------------------------
# 2. disk faults: full, read-only, a file in the way
# --------------------------------------------------------------------------------------


def _dataset_cli(art, out, workers):
    args = list(DATASET)
    args[1] = str(art["ds_yaml"])
    return subprocess.run([sys.executable, "-m", "sumo_bev.dataset", "build", str(out), *args, "--frames", "5000",
                           "--workers", str(workers)], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.timeout(300)
@pytest.mark.parametrize("workers", [1, 2])
def test_dataset_build_on_a_full_disk_is_named_not_a_segfault(art, mounts, workers):
    d = mounts.tmpfs(f"ds{workers}", size_kb=300)
    r = _dataset_cli(art, d / "data", workers)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    err = r.stderr.replace("\r", "\n")
    named(err, "shard-", ".h5: cannot write it: no space left on the device", "bytes of it were written and removed",
          "run the same command again: it resumes")
    assert not [f for f in files_under(d) if ".tmp" in f]  # nothing half-written left


@pytest.mark.timeout(120)
def test_trainer_on_a_full_disk_is_named_at_its_first_checkpoint_and_keeps_nothing_half_written(art, mounts, capsys):
    from training.train import main as train_main

    d = mounts.tmpfs("train", size_kb=64)
    assert train_main(TRAIN_ARGS(art, d / "run")) == 2
    named(capsys.readouterr().err, "checkpoint.pt: cannot write it: no space left on the device",
          "free space and run the same command again")
    left = files_under(d)
    assert "run/checkpoint.pt" not in left and not [f for f in left if ".tmp" in f], left


@pytest.mark.timeout(120)
def test_vae_on_a_full_disk_is_named(art, mounts, capsys):
    from training.vae.__main__ import main as vae_main

    d = mounts.tmpfs("vae", size_kb=256)
    assert vae_main(VAE_ARGS(art["data"], d / "vae")) == 2
    named(capsys.readouterr().err, "cannot write it: no space left on the device", "run the same command again")
    assert not [f for f in files_under(d) if ".tmp" in f]


@pytest.mark.timeout(120)
def test_evaluation_on_a_full_disk_is_named(art, mounts, capsys):
    from evaluation.evaluate import main as evaluate_main

    d = mounts.full("eval")
    assert evaluate_main(EVAL_ARGS(art, d / "eval")) == 2
    named(capsys.readouterr().err, "cannot write it: no space left on the device", "run the same command again")
    assert not [f for f in files_under(d) if ".tmp" in f]


def _run_command(art, command, out, capsys):
    if command == "dataset":
        r = _dataset_cli(art, out, 1)
        return r.returncode, r.stderr
    from evaluation.evaluate import main as evaluate_main
    from training.train import main as train_main
    from training.vae.__main__ import main as vae_main

    rc = {"train": lambda: train_main(TRAIN_ARGS(art, out)), "vae": lambda: vae_main(VAE_ARGS(art["data"], out)),
          "evaluate": lambda: evaluate_main(EVAL_ARGS(art, out))}[command]()
    return rc, capsys.readouterr().err


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", ["dataset", "vae", "train", "evaluate"])
def test_a_read_only_output_is_named_before_any_work(art, mounts, capsys, command):
    d = mounts.tmpfs(f"ro_{command}", read_only=True)
    rc, err = _run_command(art, command, d / "out", capsys)
    assert rc == 2
    named(err, f"{d / 'out'}: the ", "folder is not writable (read-only filesystem)")
    assert files_under(d) == []


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", ["dataset", "vae", "train", "evaluate"])
def test_a_file_where_the_output_folder_should_be_is_named(art, tmp_path, capsys, command):
    out = tmp_path / "out"
    out.write_text("x")
    rc, err = _run_command(art, command, out, capsys)
    assert rc == 2
    named(err, f"{out}: the ", "path exists and is not a directory")
    assert out.read_text() == "x"


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", ["vae", "train", "evaluate"])
def test_a_failed_start_leaves_no_folder(art, tmp_path, capsys, command):
    from evaluation.evaluate import main as evaluate_main
    from training.train import main as train_main
    from training.vae.__main__ import main as vae_main

    out = tmp_path / "new" / "out"
    rc = {"train": lambda: train_main(TRAIN_ARGS(art, out, encoder=tmp_path / "missing.pt")),
          "vae": lambda: vae_main(VAE_ARGS(tmp_path / "no_data", out)),
          "evaluate": lambda: evaluate_main(EVAL_ARGS(art, out, policy=tmp_path / "missing.pt"))}[command]()
    assert rc == 2
    named(capsys.readouterr().err)
    assert not out.exists()


# --------------------------------------------------------------------------------------
# 3. resume says what it does; 4. the vector env's start-up death
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(120)
def test_resume_is_announced_and_the_episode_in_progress_gets_its_row(art, tmp_path, capsys):
    from training.loop import train
    from training.train import make_config

    cfg = make_config(scenario="intersection5", method="ours", encoder=str(art["vae"]), control="speed",
                      total_steps=200, num_envs=1, learning_starts=40, batch_size=16, buffer_size=500,
                      curriculum=[{"vehicles": 0, "steps": 0}], env=ENV, progress=False, device="cpu",
                      checkpoint_every=50, torch_threads=1)
    out = tmp_path / "run"
    train(cfg, out, _stop_at_step=75)  # 75 decisions: a checkpoint at 75, mid-episode (episodes are 60 decisions)
    assert "no checkpoint in" in capsys.readouterr().err
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["step"] == 75 and len(ck["in_progress"]) == 1
    train(cfg, out, _stop_at_step=75)  # resumed, nothing to do: the cut episode is logged once
    train(cfg, out)
    err = capsys.readouterr().err
    assert "resuming" in err and "at step 75 of 200" in err and "logged as interrupted" in err
    with open(out / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cut = [r for r in rows if r["interrupted"] == "1"]
    assert len(cut) == 1 and cut[0]["step"] == "75" and int(cut[0]["length"]) == ck["in_progress"][0]["length"]
    assert [int(r["episode"]) for r in rows] == list(range(len(rows)))  # numbered in order, no duplicate


def test_a_checkpoint_comes_after_checkpoint_every_s_of_wall_time(art, tmp_path, monkeypatch):
    from training.loop import train
    from training.train import make_config

    cfg = make_config(scenario="intersection5", method="ours", encoder=str(art["vae"]), control="speed",
                      total_steps=5000, num_envs=1, learning_starts=40, batch_size=16, buffer_size=500,
                      curriculum=[{"vehicles": 0, "steps": 0}], env=ENV, progress=False, device="cpu",
                      checkpoint_every=5000, checkpoint_every_s=1e-6, torch_threads=1)
    saved = []
    real = atomic.torch_save
    monkeypatch.setattr("training.loop.save_atomic", lambda obj, path, *a, **k: (saved.append(obj["step"]),
                                                                                 real(obj, path, *a, **k)))
    train(cfg, tmp_path / "run", _stop_at_step=5)
    assert saved[:3] == [1, 2, 3]  # every step here: by wall time, not the 5000-decision interval


@pytest.mark.timeout(120)
def test_a_worker_that_dies_while_the_vector_env_starts_is_named():
    import signal

    from training.vector import WorkerDied, _make_env, _StartGuardedAsyncVectorEnv

    parent = os.getpid()
    ok = _make_env({"scenario": "intersection4", "vehicles": 0, "control": "speed"}, parent)

    def dies():
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        return ok()

    with pytest.raises(WorkerDied, match=r"while the envs were starting .*: env 1 \(worker pid \d+, exit code -9, "
                                         r"episode seed None\)"):
        _StartGuardedAsyncVectorEnv([ok, dies], context="spawn")


@pytest.mark.timeout(180)
def test_trainer_disk_full_at_a_later_checkpoint_keeps_the_last_one_and_resumes_from_it(art, mounts, capsys):
    from training.train import main as train_main

    d = mounts.tmpfs("later", size_kb=300)  # one checkpoint (~200 kB) fits, a second beside it does not
    out = d / "run"
    assert train_main(TRAIN_ARGS(art, out, steps=240)) == 2
    named(capsys.readouterr().err, "checkpoint.pt: cannot write it: no space left on the device",
          "run the same command again: it resumes from the checkpoint of step 60")
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 60
    atomic.verify(out / "checkpoint.pt")  # the good one, untouched
    subprocess.run(["mount", "-o", "remount,size=8m", str(d)], check=True)  # space freed
    assert train_main(TRAIN_ARGS(art, out, steps=240)) == 0
    err = capsys.readouterr().err
    assert "resuming" in err and "at step 60 of 240" in err
    assert atomic.torch_load(out / "policy.pt", "policy")["step"] == 240


@pytest.mark.timeout(120)
def test_a_run_whose_weights_turn_nan_stops_named_and_keeps_its_last_good_checkpoint(art, tmp_path, monkeypatch,
                                                                                    capsys):
    from training.train import main as train_main

    real = atomic.torch_save
    calls = []

    def save(obj, path, *a, **k):  # the networks diverge after the first checkpoint
        calls.append(obj["step"])
        if len(calls) > 1:
            obj = {**obj, "agent": {**obj["agent"], "q": {kk: torch.full_like(v, float("nan")) if v.is_floating_point()
                                                          else v for kk, v in obj["agent"]["q"].items()}}}
        return real(obj, path, *a, **k)

    monkeypatch.setattr("training.loop.save_atomic", save)
    out = tmp_path / "run"
    assert train_main(TRAIN_ARGS(art, out)) == 2
    named(capsys.readouterr().err, f"{out / 'checkpoint.pt'}: refusing to write a training checkpoint with non-finite "
                                   f"values (agent.q.", "the file on disk is left as it was")
    ck = atomic.torch_load(out / "checkpoint.pt")
    assert ck["step"] == 60 and atomic.nonfinite(ck) is None and not (out / "policy.pt").exists()
