"""Dataset builder: labels, shards, kill-and-resume, executors, bad input (real SUMO, tiny sizes)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from sumo_bev import channels
from sumo_bev.config import BEVConfig, to_dict
from sumo_bev.dataset import (DatasetConfig, DatasetError, EpisodeRunner, Recording, build, build_shard, inspect,
                              load_manifest)
from sumo_bev.geometry import Boxes

TINY = dict(scenarios=["intersection5"], episodes_per_shard=1, vehicles=20, episode_s=8.0, warmup_s=5.0, frame_every=4)


def _straight_recording(runner: EpisodeRunner, speed: float, steps: int, others=None) -> Recording:
    """Ego driving north at `speed` m/s from (0, -100); `others`: list of (x0, y0, vx, vy, present_from)."""
    rec = Recording("intersection5", 0, ["a0_in", "a2_out"])
    dt = runner.dt
    for t in range(steps):
        rec.ego.append(np.array([0.0, -100.0 + speed * dt * t, np.pi / 2]))
        rec.speed.append(speed)
        poses, ids = [], []
        for k, (x0, y0, vx, vy, start) in enumerate(others or []):
            if t >= start:
                poses.append([x0 + vx * dt * t, y0 + vy * dt * t, np.arctan2(vy, vx)])
                ids.append(k)
        n = len(poses)
        rec.others.append(Boxes(np.array(poses).reshape(-1, 3), np.full(n, 4.5), np.full(n, 1.8)))
        rec.ids.append(np.array(ids, dtype=np.int64))
        rec.tls.append({})
        rec.vehicles.append(n)
    return rec


@pytest.fixture(scope="module")
def runner():
    r = EpisodeRunner("intersection5", DatasetConfig(future_stride=1))
    yield r
    r.close()


def test_plan_mask_of_straight_drive_has_expected_length_and_place(runner):
    speed = 10.0
    rec = _straight_recording(runner, speed, 60)
    frames = list(runner.frames(rec))
    assert frames, "no frames from a 6 s recording"
    mpp = runner.cfg.bev.metres_per_pixel
    _, bev, rgb, route, plan, pred = frames[0]
    rows, cols = np.nonzero(plan)
    # future boxes from 0.1 s to 2.0 s ahead: centres 1 m .. 20 m ahead, +-2.25 m of box length
    ahead_far = 20.0 + 2.25
    ahead_near = 1.0 - 2.25
    ego_row = runner.cfg.bev.ahead_m / mpp
    assert abs(rows.min() - (ego_row - ahead_far / mpp)) <= 1.0
    assert abs((rows.max() + 1) - (ego_row - ahead_near / mpp)) <= 1.0
    centre_col = runner.cfg.bev.side_m / mpp
    assert abs(cols.mean() + 0.5 - centre_col) <= 0.6
    assert cols.max() - cols.min() + 1 <= int(np.ceil(1.8 / mpp)) + 1
    assert pred.max() == 0, "no other vehicles, so the pred mask must be empty"
    assert plan.dtype == np.uint8 and set(np.unique(plan)) <= {0, 255}
    assert rgb.shape == (3, 64, 64) and bev.shape == (len(channels.CHANNELS), 64, 64)
    np.testing.assert_array_equal(route, bev[channels.INDEX["route"]])


def test_pred_mask_covers_other_vehicles_futures_and_nothing_else(runner):
    # vehicle 0 drives east 15 m ahead of the ego; vehicle 1 appears only later (not in the frame): excluded
    others = [(-30.0, -100.0 + 15.0, 8.0, 0.0, 0), (-5.0, -100.0 + 30.0, 0.0, 0.0, 30)]
    rec = _straight_recording(runner, 0.0, 60, others)
    t, bev, rgb, route, plan, pred = next(runner.frames(rec))
    mpp = runner.cfg.bev.metres_per_pixel
    rows, cols = np.nonzero(pred)
    assert len(rows) > 0
    # vehicle 0 is 15 m ahead (row 48 - 19.2), moving right (increasing column)
    assert abs(rows.mean() + 0.5 - (48 - 15.0 / mpp)) <= 1.0
    x_now = -30.0 + 8.0 * 0.1 * t
    col_first = 32 + (x_now + 0.8 - 2.25) / mpp
    col_last = 32 + (x_now + 16.0 + 2.25) / mpp
    assert cols.min() >= col_first - 1.5 and cols.max() + 1 <= col_last + 1.5
    assert cols.max() + 1 >= col_last - 1.5
    # the late vehicle (at 30 m ahead, column 32 - 6.4) must not be in pred
    late_row, late_col = int(48 - 30.0 / mpp), int(32 - 5.0 / mpp)
    assert pred[late_row - 1:late_row + 2, late_col - 1:late_col + 2].max() == 0
    # the ego (stopped) is not in pred, and the vehicle is not in plan
    assert pred[46:50, 31:33].max() == 0
    assert plan[int(48 - 15.0 / mpp)].max() == 0


def _tiny_cfg(**kw) -> DatasetConfig:
    d = dict(TINY)
    d.update(kw)
    return DatasetConfig(**d)


@pytest.mark.timeout(240)
def test_kill_minus_9_and_resume_loses_nothing_and_duplicates_nothing(tmp_path):
    out = tmp_path / "ds"
    cfg = _tiny_cfg(frames=10_000)
    cfg_file = tmp_path / "cfg.yaml"
    from sumo_bev.config import write_yaml

    write_yaml(cfg, cfg_file)
    cmd = [sys.executable, "-m", "sumo_bev.dataset", "build", str(out), "--config", str(cfg_file), "--workers", "1"]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 180
        while time.time() < deadline:
            mp = out / "manifest.json"
            if mp.is_file() and len(json.loads(mp.read_text())["shards"]) >= 2:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the build wrote no shard in time")
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait()
    # the dataset left behind is valid
    man = load_manifest(out)
    killed_with = len(man["shards"])
    assert killed_with >= 2
    for s in man["shards"]:
        with h5py.File(out / s["file"], "r") as f:
            assert f.attrs["complete"] and f["bev"].shape[0] == s["frames"]
    # resume to a small target: adds shards after the existing ones, none twice
    target = man["frames"] + 1
    man2 = build(out, _tiny_cfg(frames=target), workers=1, progress=False)
    idx = [s["index"] for s in man2["shards"]]
    assert idx == list(range(len(idx))) and len(idx) > killed_with
    eps = [e["episode"] for s in man2["shards"] for e in s["episodes"]]
    assert len(eps) == len(set(eps))
    assert man2["frames"] == sum(s["frames"] for s in man2["shards"]) >= target
    assert not list(out.glob(".shard-*"))
    # a shard's content is a function of its index: rebuilding shard 1 elsewhere gives the same frames
    other = tmp_path / "again"
    other.mkdir()
    build_shard(to_dict(_tiny_cfg()), 1, str(other))
    with h5py.File(out / "shard-00001.h5", "r") as a, h5py.File(other / "shard-00001.h5", "r") as b:
        np.testing.assert_array_equal(a["bev"][:], b["bev"][:])
        np.testing.assert_array_equal(a["pred"][:], b["pred"][:])
        np.testing.assert_array_equal(a["seed"][:], b["seed"][:])
    # re-running the finished command does nothing
    man3 = build(out, _tiny_cfg(frames=target), workers=1, progress=False)
    assert [s["index"] for s in man3["shards"]] == idx


@pytest.mark.timeout(240)
def test_two_workers_and_metadata(tmp_path):
    out = tmp_path / "ds"
    man = build(out, _tiny_cfg(frames=1, scenarios=["roundabout", "intersection5"]), workers=2, progress=False, max_shards=2)
    assert len(man["shards"]) == 2
    assert {s["scenario"] for s in man["shards"]} == {"roundabout", "intersection5"}
    assert man["channel_spec"]["channels"] == list(channels.CHANNELS)
    with h5py.File(out / man["shards"][0]["file"], "r") as f:
        n = f.attrs["frames"]
        assert n > 0
        for k, shape in (("bev", (11, 64, 64)), ("rgb", (3, 64, 64)), ("route", (64, 64)), ("plan", (64, 64)),
                         ("pred", (64, 64)), ("pose", (3,))):
            assert f[k].shape == (n, *shape), k
        assert f["bev"].compression == "lzf" and f["bev"].chunks[0] >= 1
        steps = f["step"][:]
        assert np.all(np.diff(steps) == 4)  # frame_every
        assert (f["vehicles"][:] > 0).all() and (f["speed"][:] >= 0).all()
        assert f["plan"][:].max() == 255
    stats = inspect(out, png=str(tmp_path / "grid.png"))
    assert stats["frames"] == man["frames"] and (tmp_path / "grid.png").stat().st_size > 10_000
    assert set(stats["channel_mean"]) == set(channels.CHANNELS)
    assert (out / "config.yaml").is_file()


@pytest.mark.timeout(300)
def test_ray_executor_with_two_local_workers(tmp_path):
    pytest.importorskip("ray")
    man = build(tmp_path / "ds", _tiny_cfg(frames=1), workers=2, executor="ray", progress=False, max_shards=2)
    assert [s["index"] for s in man["shards"]] == [0, 1]
    assert man["frames"] == sum(s["frames"] for s in man["shards"]) > 0


def test_bad_input_gives_clear_errors(tmp_path):
    with pytest.raises(DatasetError, match="no dataset at"):
        load_manifest(tmp_path / "missing")
    # a corrupt shard listed in the manifest
    out = tmp_path / "ds"
    out.mkdir()
    (out / "shard-00000.h5").write_bytes(b"not an hdf5 file at all" * 10)
    man = {"format": "sumo-bev-dataset/1", "channel_spec": channels.spec(), "config": {},
           "shards": [{"file": "shard-00000.h5", "index": 0, "frames": 3, "scenario": "x", "episodes": []}], "frames": 3}
    (out / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(DatasetError, match="shard-00000.h5"):
        inspect(out)
    # wrong channel spec
    bad = dict(man, channel_spec={"channels": ["road", "vehicles"]})
    (out / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="channel spec"):
        load_manifest(out)
    # resuming with another config is refused, naming the field
    ds = tmp_path / "ds2"
    build(ds, _tiny_cfg(frames=1), workers=1, progress=False, max_shards=1)
    with pytest.raises(DatasetError, match="vehicles"):
        build(ds, _tiny_cfg(frames=1, vehicles=30), workers=1, progress=False)
    # bad config values
    from sumo_bev.config import ConfigError, from_dict

    with pytest.raises(ConfigError, match="aggressive"):
        from_dict(DatasetConfig, {"aggressive": 2.0})
    with pytest.raises(ConfigError, match="frame_evry"):
        from_dict(DatasetConfig, {"frame_evry": 2})
    with pytest.raises(ConfigError, match="bev.height"):
        from_dict(DatasetConfig, {"bev": {"height": "big"}})


def test_damaged_shard_bytes_are_caught_by_checksums(tmp_path):
    from training.data import BEVDataset

    out = tmp_path / "ds"
    man = build(out, _tiny_cfg(frames=1), workers=1, progress=False, max_shards=1)
    shard = out / man["shards"][0]["file"]
    with h5py.File(shard, "r") as f:
        offset = f["bev"].id.get_chunk_info(0).byte_offset  # first compressed chunk of the BEV data
    raw = bytearray(shard.read_bytes())
    raw[offset + 64:offset + 4096] = bytes(4096 - 64)  # zero a run of bytes inside it
    shard.write_bytes(bytes(raw))
    ds = BEVDataset(out, keys=("bev",))
    with pytest.raises(DatasetError, match=shard.name):
        ds.read(np.arange(ds.frames), ("bev",))
