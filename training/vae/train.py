"""Train the multi-head VAE (paper §IV-B, §V-B) on a sumo-bev dataset (the command line: training/vae/__main__.py).

A run writes into ``OUT``: ``checkpoint.pt`` (latest; resumable), ``vae.pt`` (final weights),
``config.yaml``, ``run.yaml`` (resolved device/precision/loader/split), ``train.csv`` (loss
terms every ``log_every`` steps), ``val.csv`` (per-head validation loss per epoch),
``val_curves.png`` (those per-head curves; a warning is printed after an epoch whose plan or
pred IoU is still ~0), ``tb/`` (TensorBoard), ``samples/epoch_XXX.png`` (validation frames vs
head outputs) and
``summary.json``. Training again with an existing ``checkpoint.pt`` resumes it (the result
equals an uninterrupted run); ``epochs`` may be raised to extend.

Model and loss: :mod:`training.vae.model`. Settings: :mod:`training.vae.config`. Checkpoint format:
:mod:`training.vae.checkpoint`. Data, split and loaders: :mod:`training.data`.
"""
from __future__ import annotations

import contextlib
import json
import math
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sumo_bev import channels as ch
from sumo_bev.atomic import check_output_dir, output_error, remove_if_empty, replacing, torch_save, write_text
from sumo_bev.config import ConfigError, to_dict, write_yaml
from sumo_bev.csvio import CSVLog

from ..data import BEVDataset, DatasetError, evenly_spaced, keys_for_heads, make_loader, split_episodes, to_tensors
from ..device import resolve_device
from .checkpoint import build_model, checkpoint_payload, load_checkpoint
from .config import VAEConfig, stored_config
from .model import check_heads, count_parameters, vae_loss


def resolve_precision(cfg: VAEConfig, device: torch.device) -> tuple[bool, bool]:
    """(use bf16 autocast, use channels_last) for this config on this device."""
    if cfg.amp == "auto":
        if device.type == "cuda":
            bf16 = torch.cuda.is_bf16_supported()
        else:
            bf16 = _cpu_has_bf16()
    else:
        bf16 = cfg.amp == "bf16"
    cl = True if cfg.channels_last == "auto" else cfg.channels_last == "on"
    return bf16, cl


def _cpu_has_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def _autocast(device: torch.device, bf16: bool):
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _weights(cfg: VAEConfig) -> dict:
    return {"rec": cfg.w_rec, "plan": cfg.w_plan, "pred": cfg.w_pred, "kl": cfg.w_kl}


def _pos_weights(cfg: VAEConfig, step: int | None = None) -> dict:
    """Positive-pixel weights at optimisation `step` (None = after any decay)."""
    decay = cfg.pos_weight_decay_steps
    left = 1.0 if decay <= 0 else 0.0 if step is None else max(0.0, 1.0 - step / decay)
    return {"plan": 1.0 + (cfg.plan_pos_weight - 1.0) * left, "pred": 1.0 + (cfg.pred_pos_weight - 1.0) * left}


SIGNAL_CHANNELS = [ch.INDEX[c] for c in ("tl_green", "tl_yellow", "tl_red")]


def _rec_pixel_weight(cfg: VAEConfig, x):
    """(N, 1, H, W) weights of the colour reconstruction's pixels: ``signal_weight`` where a signal channel of the
    input x (float, [0, 1]) is on, 1 elsewhere; None when signal_weight is 1."""
    if cfg.signal_weight == 1.0:
        return None
    lit = (x[:, SIGNAL_CHANNELS].amax(dim=1, keepdim=True) > 0.5).float()
    return 1.0 + (cfg.signal_weight - 1.0) * lit


def _lr_at(cfg: VAEConfig, step: int, total_steps: int) -> float:
    if cfg.lr_schedule == "constant" or total_steps <= 1:
        return cfg.lr
    lo = cfg.lr * cfg.lr_min_ratio
    return lo + 0.5 * (cfg.lr - lo) * (1.0 + math.cos(math.pi * min(1.0, step / (total_steps - 1))))


def _kl_scale(cfg: VAEConfig, step: int) -> float:
    return 1.0 if cfg.kl_warmup_steps <= 0 else min(1.0, step / cfg.kl_warmup_steps)


# --------------------------------------------------------------------------------------
# Resumable training state
# --------------------------------------------------------------------------------------


def _rng_state() -> dict:
    st = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "numpy": [st[0], torch.from_numpy(st[1].astype(np.int64)), int(st[2]), int(st[3]), float(st[4])],
            "python": random.getstate()}


def _set_rng_state(st: dict):
    torch.set_rng_state(st["torch"])
    if st.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])
    n = st["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    py = st["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


EMPTY_HEAD_IOU = 0.01   # a mask head below this validation IoU predicts (almost) nothing: warned after each epoch


# --------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------


class Run:
    """Model, optimiser and one training step, shared by train() and the benchmark (benchmarks/vae.py)."""

    def __init__(self, cfg: VAEConfig, in_channels: int, height: int, width: int, device: torch.device):
        self.cfg, self.device = cfg, device
        self.bf16, self.channels_last = resolve_precision(cfg, device)
        self.model = build_model(cfg, in_channels, height, width).to(device)
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.weights = _weights(cfg)
        self.total_steps = 0          # set by the caller (cosine schedule)

    def tensors(self, batch):
        return to_tensors(batch, self.device, self.channels_last)

    def step(self, x, targets, step: int):
        self.model.train()
        lr = _lr_at(self.cfg, step, self.total_steps)
        for g in self.opt.param_groups:
            g["lr"] = lr
        with _autocast(self.device, self.bf16):
            out = self.model(x)
        loss, terms = vae_loss(out, targets, self.weights, self.cfg.rec_likelihood, self.cfg.reduction,
                               _kl_scale(self.cfg, step), _pos_weights(self.cfg, step), _rec_pixel_weight(self.cfg, x))
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.opt.step()
        return loss, terms

    @torch.no_grad()
    def evaluate(self, arrays: dict, batch_size: int) -> dict:
        """Validation metrics with z = mu: per-head NLL, KL, weighted loss (positive-pixel weights after their
        decay, so epochs compare), IoU of masks, active units."""
        self.model.eval()
        n = len(arrays["bev"])
        sums, mus = {}, []
        inter = {h: 0.0 for h in ("plan", "pred")}
        union = {h: 0.0 for h in ("plan", "pred")}
        for a in range(0, n, batch_size):
            batch = {k: v[a:a + batch_size] for k, v in arrays.items() if k in ("bev", "rgb", "plan", "pred")}
            x, targets = self.tensors(batch)
            with _autocast(self.device, self.bf16):
                out = self.model(x, sample=False)
            loss, terms = vae_loss(out, targets, self.weights, self.cfg.rec_likelihood, self.cfg.reduction,
                                   pos_weight=_pos_weights(self.cfg), rec_pixel_weight=_rec_pixel_weight(self.cfg, x))
            m = len(x)
            sums["loss"] = sums.get("loss", 0.0) + float(loss) * m
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v) * m
            for h in inter:
                if h in out:
                    p = out[h].float() > 0
                    t = targets[h] > 0.5
                    inter[h] += float((p & t).sum())
                    union[h] += float((p | t).sum())
            mus.append(out["mu"].float().cpu())
        res = {k: v / n for k, v in sums.items()}
        for h in inter:
            if h in self.model.heads:
                res[f"{h}_iou"] = inter[h] / union[h] if union[h] > 0 else float("nan")
        mu = torch.cat(mus)
        res["active_units"] = int((mu.var(0) > 0.01).sum()) if len(mu) > 1 else 0
        return res


# Fields that may differ between a checkpoint and the command that resumes it.
RESUMABLE_CHANGES = {"data", "epochs", "max_steps", "device", "amp", "channels_last", "threads", "val_max_frames",
                     "sample_frames", "log_every", "checkpoint_every", "checkpoint_minutes", "progress",
                     "memory_limit_gb", "loader", "block_frames", "buffer_blocks"}


def _check_resume_config(ck_cfg: dict, cfg: VAEConfig, path: Path):
    ck_cfg = stored_config(ck_cfg)
    new = to_dict(cfg)
    defaults = to_dict(VAEConfig())          # a field newer than the checkpoint counts as its default
    diff = [k for k in new if k not in RESUMABLE_CHANGES and ck_cfg.get(k, defaults[k]) != new[k]]
    if diff:
        detail = ", ".join(f"{k}: checkpoint {ck_cfg.get(k)!r} vs now {new[k]!r}" for k in diff)
        raise ConfigError(f"{path}: cannot resume with a different configuration ({detail}); "
                          f"use the same settings or a new --out directory")


def train(cfg: VAEConfig, out_dir, resume: bool | None = None, _kill_at_step: int | None = None) -> dict:
    """Train; returns a summary dict. ``resume``: None = resume if OUT/checkpoint.pt exists,
    True = require it, False = refuse to overwrite an existing checkpoint.

    ``_kill_at_step`` (tests) stops abruptly after that step, writing nothing more, as a kill would.
    """
    out = Path(out_dir)
    ck_path = out / "checkpoint.pt"
    ck = None
    if ck_path.is_file():
        if resume is False:
            raise ConfigError(f"{ck_path} exists: choose a new --out directory or resume it")
        ck = load_checkpoint(ck_path)
        _check_resume_config(ck["config"], cfg, ck_path)
    elif resume:
        raise ConfigError(f"--resume: no checkpoint in {out}")
    if not cfg.data:
        raise ConfigError("data: no dataset directory given (--data DIR)")
    created = check_output_dir(out, "VAE run")  # before any work; a start that fails removes the folder it made
    device = resolve_device(cfg.device)
    threads_before = torch.get_num_threads()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    if ck is None:
        print(f"[vae] no checkpoint in {out}: starting from step 0", file=sys.stderr, flush=True)
    else:
        print(f"[vae] resuming {ck_path} at step {int(ck['step'])}", file=sys.stderr, flush=True)
    try:
        return _train(cfg, out, ck, ck_path, device, _kill_at_step)
    except OSError as e:  # a full disk, a read-only folder: named, with how to resume
        resume = "run the same command again: it resumes from " + (
            f"{ck_path}" if ck_path.is_file() else "step 0 (no checkpoint was written)")
        raise output_error(e, getattr(e, "filename", None) or out, resume=resume) from None
    finally:
        torch.set_num_threads(threads_before)
        if created:
            remove_if_empty(out)


def _train(cfg: VAEConfig, out: Path, ck, ck_path: Path, device: torch.device, _kill_at_step) -> dict:
    random.seed(cfg.seed)
    np.random.seed(cfg.seed % 2 ** 32)
    torch.manual_seed(cfg.seed)

    heads = check_heads(cfg.heads)
    keys = keys_for_heads(heads)
    ds = BEVDataset(cfg.data, keys=keys + ("route",))
    train_eps, val_eps = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
    if len(train_eps) == 0:
        raise DatasetError(f"{ds.root}: no training episodes after the split")
    if ck is not None and ck.get("split", {}).get("val_episodes") is not None:
        if [int(e) for e in ck["split"]["val_episodes"]] != [int(e) for e in val_eps] or \
                int(ck["split"]["train_frames"]) != len(ds.frame_indices(train_eps)):
            raise DatasetError(f"{ds.root}: its episodes differ from those {ck_path} was trained on")
    train_idx = ds.frame_indices(train_eps)
    val_idx = ds.frame_indices(val_eps)
    if ck is not None:
        spe0 = len(train_idx) // cfg.batch_size
        total0 = cfg.epochs * spe0 if cfg.max_steps <= 0 else min(cfg.max_steps, cfg.epochs * spe0)
        if int(ck["step"]) >= total0 and (out / "vae.pt").is_file() and (out / "summary.json").is_file():
            print(f"{out}: already trained for {ck['step']} steps (raise --epochs to continue)", file=sys.stderr)
            return json.loads((out / "summary.json").read_text())
    loader_kind = cfg.loader
    if ck is not None and cfg.loader == "auto":
        loader_kind = ck.get("loader", "auto")
    loader = make_loader(ds, train_idx, keys, cfg.batch_size, cfg.seed, loader_kind, cfg.memory_limit_gb,
                         cfg.block_frames, cfg.buffer_blocks)
    val_sel = evenly_spaced(val_idx, cfg.val_max_frames)
    val = ds.read(val_sel, keys) if len(val_sel) else None
    sample_src = val_idx if len(val_idx) else train_idx
    sample_sel = evenly_spaced(sample_src, cfg.sample_frames) if cfg.sample_frames > 0 else sample_src[:0]
    samples = ds.read(sample_sel, keys + ("route",)) if len(sample_sel) else None

    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    run = Run(cfg, len(ch.CHANNELS), ds.height, ds.width, device)
    spe = loader.steps_per_epoch
    total_steps = cfg.epochs * spe if cfg.max_steps <= 0 else min(cfg.max_steps, cfg.epochs * spe)
    run.total_steps = total_steps
    step, history = 0, {}
    if ck is not None:
        run.model.load_state_dict(ck["model"])
        run.opt.load_state_dict(ck["optimizer"])
        _set_rng_state(ck["rng"])
        step = int(ck["step"])
        history = dict(ck.get("history", {}))
        if int(ck.get("steps_per_epoch", spe)) != spe:
            raise DatasetError(f"{ds.root}: {spe} steps per epoch, but {ck_path} has {ck['steps_per_epoch']}")
    split_info = {"train_episodes": int(len(train_eps)), "val_episodes": [int(e) for e in val_eps],
                  "train_frames": int(len(train_idx)), "val_frames": int(len(val_idx))}
    write_yaml(cfg, out / "config.yaml")
    write_yaml({"device": str(device), "bf16": run.bf16, "channels_last": run.channels_last, "loader": loader.kind,
                "torch": str(torch.__version__), "threads": torch.get_num_threads(), "dataset": str(ds.root),
                "dataset_frames": int(ds.frames), "input_shape": [len(ch.CHANNELS), ds.height, ds.width],
                "steps_per_epoch": spe, "total_steps": total_steps, "parameters": count_parameters(run.model),
                "encoder_parameters": count_parameters(run.model.encoder),
                "train_episodes": split_info["train_episodes"], "val_episodes": len(val_eps),
                "train_frames": split_info["train_frames"], "val_frames": split_info["val_frames"],
                "resumed_from_step": step if ck is not None else None}, out / "run.yaml")

    def checkpoint(path=ck_path, final=False):
        obj = checkpoint_payload(run.model, cfg, [len(ch.CHANNELS), ds.height, ds.width], step, spe)
        if not final:
            obj.update({"optimizer": run.opt.state_dict(), "rng": _rng_state(), "loader": loader.kind,
                        "split": split_info, "history": history})
        torch_save(obj, path, "VAE checkpoint", resume=f"run the same command again: it resumes from {ck_path}"
                   if ck_path.is_file() else "run the same command again (no checkpoint yet: it starts from step 0)")

    term_names = list(heads) + ["kl"]
    train_csv = CSVLog(out / "train.csv", ["step", "epoch", "loss"] + term_names + ["kl_scale", "lr", "img_per_s"],
                       step if ck is not None else None, float_format=".6g")
    val_cols = ["epoch", "step", "loss"] + term_names + [f"{h}_iou" for h in ("plan", "pred") if h in heads] + ["active_units"]
    val_csv = CSVLog(out / "val.csv", val_cols, step if ck is not None else None, float_format=".6g")
    from torch.utils.tensorboard import SummaryWriter
    tb = SummaryWriter(str(out / "tb"), purge_step=step if ck is not None else None)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None

    t_last_ck = time.time()
    acc, acc_n, t_log, n_log = {}, 0, time.time(), 0
    t_start, step0 = time.time(), step
    try:
        while step < total_steps:
            epoch, start_batch = divmod(step, spe)
            bar = None
            if cfg.progress and tqdm is not None:
                bar = tqdm(total=min(spe, total_steps - epoch * spe), initial=start_batch,
                           desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False, dynamic_ncols=True)
            for batch in loader.epoch(epoch, start_batch):
                x, targets = run.tensors(batch)
                loss, terms = run.step(x, targets, step)
                step += 1
                for k, v in terms.items():           # accumulate on the device: no sync per step
                    acc[k] = acc.get(k, 0.0) + v.detach()
                acc["loss"] = acc.get("loss", 0.0) + loss.detach()
                acc_n += 1
                n_log += len(x)
                if bar is not None:
                    bar.update(1)
                    if step % 5 == 0:
                        bar.set_postfix(loss=f"{loss.item():.4g}")
                if step % cfg.log_every == 0 or step == total_steps:
                    dt = time.time() - t_log
                    row = {k: float(v) / acc_n for k, v in acc.items()}
                    row.update(step=step, epoch=epoch, kl_scale=_kl_scale(cfg, step - 1), lr=_lr_at(cfg, step - 1, total_steps),
                               img_per_s=n_log / dt if dt > 0 else float("nan"))
                    train_csv.write(row)
                    for k in ["loss"] + term_names:
                        tb.add_scalar(f"train/{k}", row[k], step)
                    tb.add_scalar("train/img_per_s", row["img_per_s"], step)
                    acc, acc_n, t_log, n_log = {}, 0, time.time(), 0
                if _kill_at_step is not None and step >= _kill_at_step:
                    return {"killed_at_step": step}
                epoch_end = step % spe == 0
                if not epoch_end and step < total_steps and (
                        step % cfg.checkpoint_every == 0 or time.time() - t_last_ck > 60 * cfg.checkpoint_minutes):
                    checkpoint()
                    t_last_ck = time.time()
                if step >= total_steps:
                    break
            if bar is not None:
                bar.close()
            done_epoch = (step - 1) // spe
            if val is not None:
                res = run.evaluate(val, cfg.batch_size)
                res.update(epoch=done_epoch, step=step)
                val_csv.write(res)
                for k, v in res.items():
                    if k not in ("epoch", "step"):
                        tb.add_scalar(f"val/{k}", v, step)
                history[str(done_epoch)] = {k: float(v) for k, v in res.items()}
                for h in ("plan", "pred"):
                    if res.get(f"{h}_iou", 1.0) < EMPTY_HEAD_IOU:
                        print(f"warning: {out}: {h} head validation IoU {res[f'{h}_iou']:.3f} after epoch {done_epoch + 1}: "
                              f"it still predicts an (almost) empty mask", file=sys.stderr, flush=True)
                save_val_curves(history, heads, out / "val_curves.png")
                if cfg.progress:
                    print(f"epoch {done_epoch + 1}: val " + " ".join(
                        f"{k}={res[k]:.4g}" for k in ["loss"] + term_names + [c for c in val_cols if c.endswith("_iou")]
                        + ["active_units"]), file=sys.stderr, flush=True)
            if samples is not None:
                save_samples(run, samples, out / "samples" / f"epoch_{done_epoch + 1:03d}.png",
                             title=f"epoch {done_epoch + 1}, step {step}")
            tb.flush()
            checkpoint()
            t_last_ck = time.time()
    finally:
        loader.close()
        tb.close()
    checkpoint(out / "vae.pt", final=True)
    elapsed = time.time() - t_start
    last_val = history.get(str((step - 1) // spe)) if history else None
    summary = {"steps": step, "epochs": step / spe, "seconds": elapsed,
               "img_per_s": (step - step0) * cfg.batch_size / elapsed if elapsed > 0 and step > step0 else None,
               "val": last_val, "out": str(out)}
    write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def save_val_curves(history: dict, heads, path: Path):
    """PNG of the validation curves per epoch: each head's NLL (nats per image) and the plan/pred IoU."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    epochs = sorted(int(e) for e in history)
    rows = [history[str(e)] for e in epochs]
    x = [e + 1 for e in epochs]
    masks = [h for h in ("plan", "pred") if h in heads]
    fig, axes = plt.subplots(1, 2 if masks else 1, figsize=(10 if masks else 5, 3.6), squeeze=False)
    ax = axes[0, 0]
    for k in list(heads) + ["kl"]:
        ax.plot(x, [r[k] for r in rows], marker="o", label=k)
    ax.set(xlabel="epoch", ylabel="validation NLL / KL (nats per image)", yscale="log", title="loss terms")
    ax.legend()
    if masks:
        ax = axes[0, 1]
        for h in masks:
            ax.plot(x, [r[f"{h}_iou"] for r in rows], marker="o", label=f"{h} IoU")
        ax.set(xlabel="epoch", ylabel="validation IoU (logit > 0)", ylim=(0, 1), title="mask heads")
        ax.legend()
    for a in axes[0]:
        a.grid(alpha=0.3)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def save_samples(run: Run, samples: dict, path: Path, title: str = ""):
    """PNG grid: per frame the input colour view, RGB target vs reconstruction, route, plan/pred targets vs outputs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run.model.eval()
    with torch.no_grad():
        x, _ = run.tensors({"bev": samples["bev"]})
        with _autocast(run.device, run.bf16):
            out = run.model(x, sample=False)
    cols = [("rgb target", None)]
    if "rec" in out:
        cols.append(("rgb reconstruction", None))
    cols.append(("route", None))
    for h in ("plan", "pred"):
        if h in out:
            cols += [(f"{h} target", None), (f"{h} output", None)]
    n = len(samples["bev"])
    fig, axes = plt.subplots(n, len(cols), figsize=(1.7 * len(cols), 1.8 * n), squeeze=False)
    for i in range(n):
        imgs = [samples["rgb"][i].transpose(1, 2, 0) if "rgb" in samples else ch.to_rgb(samples["bev"][i])]
        if "rec" in out:
            imgs.append((torch.sigmoid(out["rec"][i].float()).cpu().numpy().transpose(1, 2, 0) * 255).astype(np.uint8))
        imgs.append(samples["route"][i])
        for h in ("plan", "pred"):
            if h in out:
                imgs += [samples[h][i], (torch.sigmoid(out[h][i, 0].float()).cpu().numpy() * 255).astype(np.uint8)]
        for j, (name, _) in enumerate(cols):
            ax = axes[i, j]
            img = imgs[j]
            if img is not None:
                ax.imshow(img, cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=255, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(name, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)
