"""One dataset format for both writers and every reader: 0-frame episodes, synthetic = built,
inspect checks what training checks, scenario identity on resume (real SUMO, real h5py, real torch)."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from sumo_bev import dataset_format as fmt
from sumo_bev.config import to_dict
from sumo_bev.dataset import DatasetConfig, build, build_shard, close_runners, inspect
from sumo_bev.dataset.__main__ import main
from sumo_bev.scenario import NETS_DIR
from training.data import BEVDataset
from training.synthetic import write_synthetic_dataset
from training.vae.config import make_config
from training.vae.train import train

pytestmark = pytest.mark.usefixtures("one_simulation")

TINY = dict(scenarios=["intersection5"], episodes_per_shard=1, vehicles=5, episode_s=8.0, warmup_s=2.0, frame_every=4)
TINY_VAE = dict(channels=4, latent_dim=4, batch_size=8, val_fraction=0.3, device="cpu", progress=False, sample_frames=2,
                val_max_frames=16, log_every=1, amp="fp32", channels_last="off", threads=1, max_steps=2)


def _entries_from_files(root: Path):
    return [fmt.read_shard_entry(root / s["file"]) for s in fmt.load_manifest(root)["shards"]]


def test_synthetic_dataset_is_the_builders_format_and_adoptable(tmp_path):
    root = write_synthetic_dataset(tmp_path / "syn", episodes=4, frames_per_episode=[6, 0, 5, 7], shards=2, chunk=4)
    man = fmt.load_manifest(root)
    assert [s["index"] for s in man["shards"]] == [0, 1] and man["frames"] == 18
    assert [e["frames"] for s in man["shards"] for e in s["episodes"]] == [6, 0, 5, 7]
    assert all(e["scenario"] == "synthetic" for s in man["shards"] for e in s["episodes"])
    # a resume adopts a shard file from its attributes alone: exactly the manifest's entry
    assert _entries_from_files(root) == man["shards"]
    with h5py.File(root / "shard-00000.h5") as f:
        assert f.attrs["shard"] == 0 and f["bev"].fletcher32 and f["bev"].chunks[0] == 4
        assert set(fmt.META_DTYPES) | set(fmt.IMAGE_KEYS) <= set(f)
    ds = BEVDataset(root)
    assert ds.frames == 18 and list(ds.episodes) == [0, 2, 3]
    stats = inspect(root, png=str(tmp_path / "s.png"))
    assert stats["frames"] == 18 and stats["episodes"] == 4 and stats["episodes_without_frames"] == 1
    assert (tmp_path / "s.png").is_file()


def test_a_dataset_with_a_0_frame_episode_trains(tmp_path):
    root = write_synthetic_dataset(tmp_path / "syn", episodes=6, frames_per_episode=[12, 0, 12, 12, 12, 12], shards=2)
    summary = train(make_config("cpu", data=str(root), **TINY_VAE), tmp_path / "vae")
    assert summary["steps"] == 2 and (tmp_path / "vae" / "vae.pt").is_file()


def test_builder_lists_an_episode_without_frames_and_reader_and_inspect_agree(tmp_path):
    out = tmp_path / "ds"
    # 1 s drives are shorter than history + 2 s labels: the episode is played but yields no frame
    short = DatasetConfig(**{**TINY, "episode_s": 2.1})
    man = build(out, short, workers=1, progress=False, max_shards=1)
    (ep,) = man["shards"][0]["episodes"]
    assert ep["frames"] == 0 and ep["scenario"] == "intersection5" and man["frames"] == 0
    assert _entries_from_files(out) == man["shards"]
    for check in (lambda: BEVDataset(out), lambda: inspect(out)):
        with pytest.raises(fmt.DatasetError, match="no frames in any shard"):
            check()
    # a shard with frames next to it: both read the dataset, and it trains
    try:
        man["shards"].append(build_shard(to_dict(DatasetConfig(**TINY)), 1, str(out)))
    finally:
        close_runners()
    fmt.write_manifest(out, man)
    ds = BEVDataset(out)
    assert ds.frames == man["frames"] > 0 and inspect(out)["episodes_without_frames"] == 1


def test_inspect_names_a_byte_flipped_shard_like_the_reader(tmp_path, capsys):
    root = write_synthetic_dataset(tmp_path / "syn", episodes=2, frames_per_episode=16, shards=1, chunk=8)
    shard = root / "shard-00000.h5"
    with h5py.File(shard) as f:
        info = f["rgb"].id.get_chunk_info(1)
    raw = bytearray(shard.read_bytes())
    raw[info.byte_offset + 8] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(fmt.DatasetError, match=r"shard-00000.h5: corrupt or unreadable shard: cannot read rgb"):
        inspect(root)
    assert main(["inspect", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "shard-00000.h5" in err and "Traceback" not in err


def test_scenario_spelling_does_not_matter_on_resume(tmp_path, monkeypatch):
    # a user's scenario: a copy of a shipped one, with its sources, in its own folder
    user = tmp_path / "mine"
    shutil.copytree(NETS_DIR / "intersection5", user / "intersection5")
    (user / "intersection5.yaml").write_text((NETS_DIR / "intersection5.yaml").read_text())
    out = tmp_path / "ds"
    monkeypatch.chdir(user)
    man = build(out, DatasetConfig(**{**TINY, "scenarios": ["intersection5.yaml"]}), workers=1, progress=False,
                max_shards=1)
    assert man["scenario_ids"][0]["name"] == "intersection5" and len(man["scenario_ids"][0]["sha"]) == 12
    monkeypatch.chdir(tmp_path)
    for spelling in ("mine/intersection5.yaml", str(user / "intersection5.yaml")):
        again = build(out, DatasetConfig(**{**TINY, "scenarios": [spelling], "frames": 1}), workers=1, progress=False)
        assert again["frames"] == man["frames"]
    # another scenario (same name, other sources) is refused, naming the field
    edg = user / "intersection5" / "intersection5.edg.xml"
    edg.write_text(edg.read_text().replace('speed="13.89"', 'speed="13.80"', 1))
    with pytest.raises(fmt.DatasetError, match="fields: scenarios"):
        build(out, DatasetConfig(**{**TINY, "scenarios": [str(user / "intersection5.yaml")]}), workers=1,
              progress=False)


@pytest.mark.parametrize("case", ["file", "nosuchplace", "workers0", "workers-2"])
def test_bad_build_input_is_refused_before_anything_is_written(tmp_path, capsys, case):
    out = tmp_path / "ds"
    args = ["build", str(out), "--frames", "1", "--max-shards", "1", "--workers", "1"]
    expect = {"file": "is not a directory", "nosuchplace": "unknown scenario 'nosuchplace'",
              "workers0": "workers must be >= 1", "workers-2": "workers must be >= 1"}[case]
    if case == "file":
        out.write_text("not a folder")
    elif case == "nosuchplace":
        args += ["--scenarios", "nosuchplace"]
    else:
        args[-1] = case[len("workers"):]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expect in err and err.count("\n") == 1
    assert (out.is_file() and out.read_text() == "not a folder") if case == "file" else not out.exists()
