"""Multi-head VAE: training, resume, heads, errors, split (real torch, tiny sizes)."""
from __future__ import annotations

import csv
from collections import Counter
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from sumo_bev import channels as ch
from sumo_bev.config import ConfigError
from training.data import (BEVDataset, DatasetError, MemoryLoader, StreamLoader, keys_for_heads, split_episodes)
from training.vae.model import ALLOWED_HEADS, MultiHeadVAE, for_inference, vae_loss
from training.synthetic import write_synthetic_dataset
from training.vae.__main__ import main
from benchmarks.vae import bench
from training.vae.checkpoint import encode, load_encoder
from training.vae.config import make_config
from training.vae.train import train

TINY = dict(channels=4, latent_dim=4, batch_size=16, lr=3e-3, val_fraction=0.2, device="cpu", progress=False,
            sample_frames=2, val_max_frames=32, log_every=2, amp="fp32", channels_last="off", threads=1)
# one thread: tiny models gain nothing from two, and OpenMP threads spin badly on a busy machine


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    # 8 episodes x 24 frames, 3 shards, chunks of 16 frames (so blocks straddle episodes)
    return write_synthetic_dataset(tmp_path_factory.mktemp("ds") / "d", episodes=8, frames_per_episode=24,
                                   shards=3, chunk=16)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(dataset, **kw):
    return make_config("cpu", data=str(dataset), **{**TINY, **kw})


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tiny_vae_trains_and_loss_falls(dataset, tmp_path):
    out = tmp_path / "run"
    summary = train(tiny(dataset, epochs=4, lr_schedule="constant"), out)
    rows = _rows(out / "train.csv")
    first, last = float(rows[0]["loss"]), float(rows[-1]["loss"])
    assert last < 0.85 * first, (first, last)
    val = _rows(out / "val.csv")
    assert float(val[-1]["loss"]) < 0.85 * float(val[0]["loss"])
    assert len(val) == 4 and {"rec", "plan", "pred", "kl", "plan_iou", "pred_iou"} <= set(val[0])
    for name in ("checkpoint.pt", "vae.pt", "config.yaml", "run.yaml", "summary.json", "samples/epoch_004.png"):
        assert (out / name).is_file(), name
    assert list((out / "tb").iterdir())
    assert int(rows[-1]["step"]) == summary["steps"]
    # the frozen encoder is the trained one
    enc, cfg, spec = load_encoder(out / "vae.pt", "cpu")
    assert not enc.training and cfg.latent_dim == 4 and spec == ch.spec()
    assert all(not p.requires_grad for p in enc.parameters())
    ds = BEVDataset(dataset)
    bev = ds.read(np.arange(3), ["bev"])["bev"]
    mu = encode(enc, bev)
    assert mu.shape == (3, 4) and torch.isfinite(mu).all()
    assert torch.allclose(encode(enc, bev[0]), mu[:1], atol=1e-5)


@pytest.mark.parametrize("loader", ["memory", "stream"])
def test_resume_equals_uninterrupted(dataset, tmp_path, loader):
    # 8 episodes -> 6-7 training episodes, 16-frame batches: ~9-10 steps per epoch; 14 steps cross an epoch
    cfg = tiny(dataset, epochs=3, max_steps=14, checkpoint_every=4, loader=loader, buffer_blocks=2)
    train(cfg, tmp_path / "a")
    assert train(cfg, tmp_path / "b", _kill_at_step=7) == {"killed_at_step": 7}    # last checkpoint: step 4
    ck = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert ck["step"] == 4
    train(cfg, tmp_path / "b")                                                      # auto-resume
    a = torch.load(tmp_path / "a" / "vae.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "vae.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), rtol=1e-5, atol=1e-6), k
    steps = [int(r["step"]) for r in _rows(tmp_path / "b" / "train.csv")]
    assert steps == sorted(set(steps)) and steps == [int(r["step"]) for r in _rows(tmp_path / "a" / "train.csv")]
    # changing a training-defining field on resume is refused
    with pytest.raises(ConfigError, match="lr"):
        train(tiny(dataset, epochs=3, max_steps=14, loader=loader, lr=1e-2), tmp_path / "b")


@pytest.mark.parametrize("heads", [sorted(h) for h in ALLOWED_HEADS])
def test_heads_variants_have_only_their_terms(heads):
    m = MultiHeadVAE(heads, channels=4, latent_dim=3)
    assert set(m.decoders) == set(heads)
    x = torch.rand(2, 11, 64, 64)
    out = m(x)
    targets = {"rec": torch.rand(2, 3, 64, 64), "plan": torch.zeros(2, 1, 64, 64), "pred": torch.ones(2, 1, 64, 64)}
    w = {"rec": 1.0, "plan": 1.0, "pred": 50.0, "kl": 50.0}
    total, terms = vae_loss(out, targets, w)
    assert set(terms) == set(heads) | {"kl"}
    assert torch.allclose(total, sum(w[k] * v for k, v in terms.items()))
    total.backward()
    assert keys_for_heads(heads) == ("bev",) + tuple({"rec": "rgb", "plan": "plan", "pred": "pred"}[h]
                                                     for h in ("rec", "plan", "pred") if h in heads)


def test_loss_normalisation_and_sizes():
    m = MultiHeadVAE(["rec", "plan"], channels=4, latent_dim=3, height=128, width=128)
    out = m(torch.rand(2, 11, 128, 128), sample=False)
    assert out["rec"].shape == (2, 3, 128, 128) and out["plan"].shape == (2, 1, 128, 128)
    tg = {"rec": torch.rand(2, 3, 128, 128), "plan": torch.zeros(2, 1, 128, 128)}
    w = {"rec": 1.0, "plan": 1.0, "pred": 1.0, "kl": 1.0}
    _, s = vae_loss(out, tg, w, reduction="sum")
    _, mn = vae_loss(out, tg, w, reduction="mean")
    assert torch.allclose(s["rec"], mn["rec"] * 3 * 128 * 128, rtol=1e-4)
    assert torch.allclose(s["plan"], mn["plan"] * 128 * 128, rtol=1e-4)
    assert torch.allclose(s["kl"], mn["kl"])
    with pytest.raises(ValueError, match="multiples of 32"):
        MultiHeadVAE(channels=4, height=60, width=64)


def test_bad_heads_and_config():
    for bad in (["plan"], ["rec", "foo"], []):
        with pytest.raises(ConfigError, match="heads"):
            make_config("cpu", heads=bad)
    with pytest.raises(ConfigError, match="unknown field 'nope'"):
        make_config("cpu", nope=1)
    with pytest.raises(ConfigError, match="fraction"):
        make_config("cpu", fraction=0.0)
    with pytest.raises(ConfigError, match="pool"):
        make_config("cpu", pool="max")
    with pytest.raises(ConfigError, match="decoder_start"):
        make_config("cpu", decoder_start=4)
    with pytest.raises(ConfigError, match="decoder"):
        make_config("cpu", decoder="mlp")


@pytest.mark.parametrize("size", [64, 128])
def test_encoder_pool_and_decoder_start_shapes(size):
    x = torch.rand(2, 11, size, size)
    for pool in ("avg", "flatten"):
        for start in (32, 16, 8):
            m = MultiHeadVAE(["rec", "plan"], channels=4, latent_dim=3, height=size, width=size, pool=pool,
                             decoder_start=start)
            out = m(x, sample=False)
            assert out["mu"].shape == (2, 3) and out["rec"].shape == (2, 3, size, size)
            assert m.encoder.feature_dim == 32 * (1 if pool == "avg" else (size // 32) ** 2)
            assert m.decoders["rec"].fc.out_features == 32 * (size // start) ** 2


@pytest.mark.parametrize("size", [64, 128])
def test_broadcast_decoder_reads_position_from_its_grid(size):
    torch.manual_seed(0)
    m = MultiHeadVAE(["rec", "pred"], channels=4, latent_dim=3, height=size, width=size, decoder="broadcast")
    out = m(torch.rand(2, 11, size, size), sample=False)
    assert out["rec"].shape == (2, 3, size, size) and out["pred"].shape == (2, 1, size, size)
    dec = m.decoders["pred"].eval()
    # one z everywhere: any variation across the image comes from the coordinate channels
    with torch.no_grad():
        y = dec(torch.zeros(1, 3) + 0.5)
    assert tuple(dec.grid.shape) == (1, 2, size // 8, size // 8) and float(y.std()) > 0
    assert "grid" not in dec.state_dict()          # rebuilt from the size, not stored


def test_broadcast_checkpoint_round_trip(tmp_path):
    from training.vae.checkpoint import load_vae, write_untrained_checkpoint
    path = write_untrained_checkpoint(tmp_path / "vae.pt", channels=4, latent_dim=3, decoder="broadcast")
    model, cfg, _ = load_vae(path)
    assert cfg.decoder == "broadcast" and type(model.decoders["rec"]).__name__ == "BroadcastDecoder"


def test_checkpoint_from_before_pool_and_decoder_start_loads_as_the_mirror(tmp_path):
    from sumo_bev.atomic import torch_save
    from training.vae.checkpoint import load_vae, write_untrained_checkpoint
    path = write_untrained_checkpoint(tmp_path / "vae.pt", channels=4, latent_dim=3)
    ck = torch.load(path, weights_only=True)
    del ck["config"]["pool"], ck["config"]["decoder_start"]
    torch_save(ck, path)  # rewritten with its checksum (a plain torch.save here would now fail its sidecar)
    model, cfg, _ = load_vae(path)
    assert (cfg.pool, cfg.decoder_start) == ("avg", 32) and model.encoder.pool == "avg"


def test_split_by_episode_has_no_overlap(dataset):
    eps = np.arange(200) * 7 + 3
    tr, va = split_episodes(eps, 0.1, seed=0)
    assert len(np.intersect1d(tr, va)) == 0 and len(tr) + len(va) == 200
    assert 5 <= len(va) <= 40
    assert np.array_equal(split_episodes(eps, 0.1, seed=0)[1], va)        # deterministic
    half, _ = split_episodes(eps, 0.1, seed=0, fraction=0.5)
    quarter, va4 = split_episodes(eps, 0.1, seed=0, fraction=0.25)
    assert np.array_equal(va4, va)                                         # same validation set
    assert set(quarter) <= set(half) <= set(tr)
    assert len(half) == int(np.ceil(0.5 * len(tr))) and len(quarter) == int(np.ceil(0.25 * len(tr)))
    # adding episodes does not move existing ones between train and validation
    tr2, va2 = split_episodes(np.concatenate([eps, eps + 10_000]), 0.1, seed=0)
    assert set(va) <= set(va2) and set(tr) <= set(tr2)
    # on a dataset: no frame of a validation episode among the training frames
    ds = BEVDataset(dataset)
    tr, va = split_episodes(ds.episodes, 0.2, seed=0)
    assert len(va) >= 1 and len(tr) >= 1
    ti, vi = ds.frame_indices(tr), ds.frame_indices(va)
    assert len(np.intersect1d(ti, vi)) == 0 and len(ti) + len(vi) == ds.frames
    assert not set(ds.episode[ti]) & set(ds.episode[vi])


def test_loaders_cover_each_frame_once_and_skip_exactly(dataset):
    ds = BEVDataset(dataset)
    tr, _ = split_episodes(ds.episodes, 0.2, seed=0)
    idx = ds.frame_indices(tr)
    frames = ds.read(idx, ["bev"])["bev"]
    available = Counter(f.tobytes() for f in frames)       # (synthetic frames can repeat)
    for loader in (MemoryLoader(ds, idx, ["bev", "plan"], 16, seed=1),
                   StreamLoader(ds, idx, ["bev", "plan"], 16, seed=1, buffer_blocks=2)):
        full = list(loader.epoch(0))
        assert len(full) == loader.steps_per_epoch == len(idx) // 16
        seen = Counter(b.tobytes() for batch in full for b in batch["bev"])
        assert sum(seen.values()) == 16 * len(full) and not seen - available   # no frame twice, none foreign
        assert all(batch["bev"].dtype == np.uint8 and batch["plan"].shape == (16, 64, 64) for batch in full)
        part = list(loader.epoch(0, start_batch=3))
        assert len(part) == len(full) - 3
        for p, f in zip(part, full[3:]):
            assert np.array_equal(p["bev"], f["bev"])
        other = list(loader.epoch(1))
        assert not np.array_equal(other[0]["bev"], full[0]["bev"])        # reshuffled per epoch


def test_missing_and_wrong_spec_dataset_errors(dataset, tmp_path):
    with pytest.raises(DatasetError, match="dataset directory not found: .*nowhere"):
        BEVDataset(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="manifest.json"):
        BEVDataset(tmp_path / "empty")
    bad = dict(ch.spec(), channels=list(reversed(ch.CHANNELS)))
    d = write_synthetic_dataset(tmp_path / "spec", episodes=2, frames_per_episode=8, shards=1, channel_spec=bad)
    with pytest.raises(DatasetError, match=r"manifest.json: channel spec"):
        BEVDataset(d)
    # manifest right, shard attribute wrong
    d2 = tmp_path / "attr"
    shutil.copytree(dataset, d2)
    with h5py.File(d2 / "shard-00001.h5", "a") as f:
        f.attrs["channel_spec"] = json.dumps(bad)
    with pytest.raises(DatasetError, match=r"shard-00001.h5: channel spec"):
        BEVDataset(d2)
    # the CLI reports it as a clear error, exit status 2
    assert main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"), "--no-progress"]) == 2


@pytest.mark.parametrize("damage", ["garbage", "truncated", "bad_chunk"])
def test_corrupt_shard_errors_name_the_file(dataset, tmp_path, damage):
    d = tmp_path / "c"
    shutil.copytree(dataset, d)
    shard = d / "shard-00002.h5"
    raw = bytearray(shard.read_bytes())
    if damage == "garbage":
        shard.write_bytes(np.random.default_rng(0).integers(0, 256, len(raw), dtype=np.uint8).tobytes())
    elif damage == "truncated":
        shard.write_bytes(bytes(raw[: len(raw) // 2]))
    else:
        with h5py.File(shard, "r") as f:                 # overwrite the bytes of one compressed bev chunk
            info = f["bev"].id.get_chunk_info(1)
        raw[info.byte_offset: info.byte_offset + info.size] = np.random.default_rng(1).integers(
            0, 256, info.size, dtype=np.uint8).tobytes()
        shard.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"shard-00002.h5: corrupt or unreadable shard"):
        ds = BEVDataset(d)
        ds.read(np.arange(ds.frames), ["bev"])


def test_checkpoint_with_wrong_channel_spec_is_refused(dataset, tmp_path):
    out = tmp_path / "run"
    train(tiny(dataset, max_steps=2), out)
    ck = torch.load(out / "vae.pt", weights_only=True)
    ck["channel_spec"] = dict(ck["channel_spec"], channels=ck["channel_spec"]["channels"][:-1])
    torch.save(ck, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad.pt: channel spec"):
        load_encoder(tmp_path / "bad.pt", "cpu")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt: unreadable VAE checkpoint"):
        load_encoder(tmp_path / "junk.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_encoder(tmp_path / "missing.pt")


def test_cli_run_and_bench(dataset, tmp_path):
    out = tmp_path / "cli"
    rc = main(["--data", str(dataset), "--out", str(out), "--heads", "rec,pred", "--fraction", "0.5", "--max-steps", "3",
               "--no-progress"] + [f"--set={k}={v}" for k, v in TINY.items() if k not in ("progress",)])
    assert rc == 0
    cfg = make_config("cpu", file=out / "config.yaml")
    assert cfg.heads == ["rec", "pred"] and cfg.fraction == 0.5 and cfg.channels == 4
    assert "plan" not in _rows(out / "train.csv")[0]
    b = bench(dataset, steps=4, block=2, config=tiny(dataset), encoder_reps=3)
    for k in ("train_img_per_s_loader", "train_img_per_s_memory", "loader_over_compute", "encoder_ms_b1", "encoder_ms_b16",
              "inference_encoder_ms_b1", "eager_over_inference_b16"):
        assert b[k] > 0, k


@pytest.mark.parametrize("pool,start", [("avg", 32), ("flatten", 16), ("flatten", 8)])
def test_for_inference_folds_every_batchnorm_and_keeps_the_outputs(pool, start):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = MultiHeadVAE(heads=("rec", "pred"), channels=8, latent_dim=6, pool=pool, decoder_start=start)
    model.train()
    for m in model.modules():          # non-trivial BN statistics and affine parameters
        if isinstance(m, torch.nn.BatchNorm2d):
            torch.nn.init.uniform_(m.weight, 0.5, 1.5)
            torch.nn.init.uniform_(m.bias, -0.2, 0.2)
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(8, 11, 64, 64))
    model.eval()
    x = torch.rand(4, 11, 64, 64)
    enc, dec = for_inference(model.encoder), for_inference(model.decoders["pred"])
    for fast in (enc, dec):
        assert not any(p.requires_grad for p in fast.parameters())
    # the ones left are the decoder's BN after its fully connected layer (no convolution to fold into)
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules()) == 0
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in dec.modules()) == 1
    with torch.no_grad():
        mu, logvar = model.encoder(x)
        mu_f, logvar_f = enc(x.contiguous(memory_format=torch.channels_last))
        torch.testing.assert_close(mu_f, mu, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(logvar_f, logvar, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(dec(mu), model.decoders["pred"](mu), atol=1e-4, rtol=1e-4)
    assert all(p.requires_grad for p in model.parameters())   # the original is untouched
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.encoder.modules())
