"""Speed figures of the VAE: training img/s with the real loader vs tensors in memory, frozen-encoder latency.

``python -m benchmarks --only vae [--data DIR]`` prints them (``make bench``: with every other section).
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sumo_bev import channels as ch

from training.data import BEVDataset, keys_for_heads, make_loader, split_episodes
from training.device import resolve_device
from training.vae.config import VAEConfig, make_config
from training.vae.model import Encoder, count_parameters, for_inference
from training.vae.train import Run


def bench(data_dir=None, steps: int = 60, profile: str = "cpu", block: int = 10, device: str = "cpu",
          config: VAEConfig | None = None, encoder_reps: int = 40) -> dict:
    """Speed figures of the VAE (cpu profile by default), medians over repeated blocks.

    train_img_per_s_loader: optimisation steps fed by the real loader (read, gather, uint8->float);
    train_img_per_s_memory: the same steps on one batch already on the device as float tensors
    (blocks of the two are interleaved, so machine load hits both alike); loader_over_compute:
    median of the per-pair ratios; encoder_ms_b1 / _b16: frozen encoder forward (eval, no grad,
    fp32 input from uint8) at batch 1 and 16; inference_encoder_ms_*: the same encoder as
    :func:`training.vae.model.for_inference` makes it (what the DQN's frozen representation runs),
    timed interleaved with it; eager_over_inference_*: median of the per-pair ratios. ``data_dir`` None: a temporary synthetic dataset.
    """
    cfg = config or make_config(profile, device=device, progress=False)
    tmp = None
    threads_before = torch.get_num_threads()
    if data_dir is None:
        from training.synthetic import write_synthetic_dataset

        tmp = tempfile.TemporaryDirectory(prefix="vae-bench-")
        data_dir = write_synthetic_dataset(Path(tmp.name) / "ds", episodes=16, frames_per_episode=64, shards=2)
    try:
        dev = resolve_device(cfg.device)
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        keys = keys_for_heads(cfg.heads)
        ds = BEVDataset(data_dir, keys=keys)
        train_eps, _ = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
        loader = make_loader(ds, ds.frame_indices(train_eps), keys, cfg.batch_size, cfg.seed, cfg.loader,
                             cfg.memory_limit_gb, cfg.block_frames, cfg.buffer_blocks)
        run = Run(cfg, len(ch.CHANNELS), ds.height, ds.width, dev)

        def batches():
            e = 0
            while True:
                yield from loader.epoch(e)
                e += 1

        it = batches()
        first = next(it)
        xm, tm = run.tensors(first)

        def sync():
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)

        for _ in range(3):                 # warm-up (allocator, oneDNN primitive cache)
            run.step(xm, tm, 0)
        rates_l, rates_m, ratios = [], [], []
        nblocks = max(1, steps // (2 * block))
        for _ in range(nblocks):
            sync()
            t0 = time.perf_counter()
            for _ in range(block):
                x, t = run.tensors(next(it))
                loss, _ = run.step(x, t, 0)
            loss.item()
            sync()
            rl = block * cfg.batch_size / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            for _ in range(block):
                loss, _ = run.step(xm, tm, 0)
            loss.item()
            sync()
            rm = block * cfg.batch_size / (time.perf_counter() - t0)
            rates_l.append(rl)
            rates_m.append(rm)
            ratios.append(rl / rm)
        loader.close()
        # the encoder as load_encoder() returns it: fp32, default memory format, eval, no grad
        enc = Encoder(len(ch.CHANNELS), cfg.latent_dim, cfg.channels, ds.height, ds.width, pool=cfg.pool).to(dev)
        enc.load_state_dict({k: v.contiguous() for k, v in run.model.encoder.state_dict().items()})
        enc.eval().requires_grad_(False)
        fast = for_inference(enc)   # what FrozenRepresentation runs: BN folded, channels-last
        ms, ms_fast, speedup = {}, {}, {}

        def forward(net, channels_last: bool):
            x = xb.to(dev).float().mul_(1 / 255)
            net(x.contiguous(memory_format=torch.channels_last) if channels_last else x)

        with torch.no_grad():
            for b in (1, 16):
                xb = torch.from_numpy(np.ascontiguousarray(first["bev"][:b]))
                for _ in range(5):
                    forward(enc, False)
                    forward(fast, True)
                times, times_fast = [], []
                for _ in range(encoder_reps):   # interleaved: machine load hits both alike
                    for net, cl, out in ((enc, False, times), (fast, True, times_fast)):
                        sync()
                        t0 = time.perf_counter()
                        forward(net, cl)
                        sync()
                        out.append((time.perf_counter() - t0) * 1000)
                ms[b], ms_fast[b] = statistics.median(times), statistics.median(times_fast)
                speedup[b] = statistics.median([a / f for a, f in zip(times, times_fast)])
        return {"profile": cfg.profile, "channels": cfg.channels, "batch_size": cfg.batch_size,
                "device": str(dev), "bf16": run.bf16, "channels_last": run.channels_last, "loader": loader.kind,
                "threads": torch.get_num_threads(), "parameters": count_parameters(run.model),
                "dataset": "synthetic" if tmp is not None else str(data_dir),
                "train_img_per_s_loader": statistics.median(rates_l),
                "train_img_per_s_memory": statistics.median(rates_m),
                "loader_over_compute": statistics.median(ratios),
                "encoder_ms_b1": ms[1], "encoder_ms_b16": ms[16],
                "inference_encoder_ms_b1": ms_fast[1], "inference_encoder_ms_b16": ms_fast[16],
                "eager_over_inference_b1": speedup[1], "eager_over_inference_b16": speedup[16], "blocks": nblocks, "block_steps": block}
    finally:
        torch.set_num_threads(threads_before)
        if tmp is not None:
            tmp.cleanup()
