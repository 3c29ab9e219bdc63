"""The VAE objective: the paper preset is eq. 7 exactly, the default lets a sparse plan mask learn early."""
from __future__ import annotations

import csv

import pytest
import torch

from sumo_bev.config import ConfigError
from training.vae.model import vae_loss
from training.synthetic import write_synthetic_dataset
from training.vae.config import LOSS_PRESETS, make_config, stored_config
from training.vae.train import _pos_weights, _weights, train


def fixed_batch():
    """Seeded logits and targets: sparse plan (1 %) and pred (5 %) masks, soft RGB targets."""
    g = torch.Generator().manual_seed(1234)
    out = {"rec": torch.randn(4, 3, 64, 64, generator=g) * 2, "plan": torch.randn(4, 1, 64, 64, generator=g) * 3 - 3,
           "pred": torch.randn(4, 1, 64, 64, generator=g) * 3 - 2, "mu": torch.randn(4, 20, generator=g),
           "logvar": torch.randn(4, 20, generator=g) * 0.5}
    tg = {"rec": torch.rand(4, 3, 64, 64, generator=g), "plan": (torch.rand(4, 1, 64, 64, generator=g) < 0.01).float(),
          "pred": (torch.rand(4, 1, 64, 64, generator=g) < 0.05).float()}
    return out, tg


def loss_of(cfg, out, tg, step=0):
    return vae_loss(out, tg, _weights(cfg), cfg.rec_likelihood, cfg.reduction, pos_weight=_pos_weights(cfg, step))


def test_paper_preset_reproduces_eq7_numerically():
    # 163618.234375 is what the loss gave on this batch before presets existed (paper weights 1/1/50/50, sums)
    cfg = make_config("cpu", loss="paper")
    assert (cfg.w_rec, cfg.w_plan, cfg.w_pred, cfg.w_kl, cfg.plan_pos_weight, cfg.pred_pos_weight) == (1, 1, 50, 50, 1, 1)
    total, terms = loss_of(cfg, *fixed_batch())
    assert float(total) == pytest.approx(163618.234375, rel=1e-6)
    assert float(terms["plan"]) == pytest.approx(1689.1690673828125, rel=1e-6)


def test_balanced_preset_weights_positive_pixels_and_reports_plain_nll():
    out, tg = fixed_batch()
    bal = make_config("cpu")
    paper = make_config("cpu", loss="paper", w_kl=bal.w_kl)   # the same weights but plain NLL
    assert bal.loss == "balanced" and bal.plan_pos_weight > 1
    t_paper, terms_paper = loss_of(paper, out, tg)
    t_bal, terms_bal = loss_of(bal, out, tg)
    for k in terms_paper:                                   # the logged terms stay the plain NLL
        assert float(terms_bal[k]) == pytest.approx(float(terms_paper[k]), rel=1e-6)
    # extra = (w - 1) * sum over positive pixels of -log sigmoid(logit), per image, batch mean
    extra = sum((getattr(bal, f"{h}_pos_weight") - 1) * bal_w * (tg[h] * torch.nn.functional.softplus(-out[h])).sum() / 4
                for h, bal_w in (("plan", bal.w_plan), ("pred", bal.w_pred)))
    assert float(t_bal - t_paper) == pytest.approx(float(extra), rel=1e-5)


def test_positive_pixel_weights_decay_to_the_plain_nll():
    cfg = make_config("cpu")                                # 4x / 2x, decaying over the first 2 steps
    assert _pos_weights(cfg, 0) == {"plan": 4.0, "pred": 2.0}
    assert _pos_weights(cfg, 1) == {"plan": 2.5, "pred": 1.5}
    assert _pos_weights(cfg, 2) == _pos_weights(cfg, 10_000) == _pos_weights(cfg) == {"plan": 1.0, "pred": 1.0}
    slow = make_config("cpu", pos_weight_decay_steps=200)
    assert _pos_weights(slow, 100) == {"plan": 2.5, "pred": 1.5}
    const = make_config("cpu", pos_weight_decay_steps=0)
    assert _pos_weights(const, 10_000) == _pos_weights(const) == {"plan": 4.0, "pred": 2.0}
    out, tg = fixed_batch()
    late, _ = loss_of(cfg, out, tg, step=2)
    paper, _ = loss_of(make_config("cpu", loss="paper", w_kl=cfg.w_kl), out, tg)
    assert float(late) == pytest.approx(float(paper), rel=1e-6)


def test_preset_fields_override_and_bad_values_are_named():
    cfg = make_config("cpu", loss="paper", w_plan=3.0)
    assert cfg.w_plan == 3.0 and cfg.plan_pos_weight == 1.0
    with pytest.raises(ConfigError, match="loss: unknown preset 'nope'"):
        make_config("cpu", loss="nope")
    with pytest.raises(ConfigError, match="plan_pos_weight"):
        make_config("cpu", plan_pos_weight=0.0)
    with pytest.raises(ConfigError, match="pred_pos_weight"):
        make_config("cpu", pred_pos_weight=float("nan"))
    with pytest.raises(ConfigError, match="pos_weight_decay_steps"):
        make_config("cpu", pos_weight_decay_steps=-1)


def test_checkpoint_config_from_before_presets_reads_as_paper():
    old = {k: v for k, v in LOSS_PRESETS["paper"].items() if not k.endswith("pos_weight")}
    assert stored_config(old)["loss"] == "paper" and stored_config(old)["plan_pos_weight"] == 1.0
    assert stored_config({"loss": "balanced", "plan_pos_weight": 4.0})["plan_pos_weight"] == 4.0


def test_default_loss_learns_a_sparse_plan_mask_within_a_few_hundred_frames(tmp_path, capsys):
    # synthetic frames: the plan is a 2-px-wide strip, ~1 % of the pixels. With the paper loss this
    # run (seed 0) still predicts an empty plan after 84 steps; the default predicts it from the first epoch.
    torch.set_num_threads(1)
    data = write_synthetic_dataset(tmp_path / "ds", episodes=8, frames_per_episode=48, shards=1)
    kw = dict(data=str(data), channels=8, latent_dim=8, batch_size=16, lr=3e-3, val_fraction=0.25, device="cpu",
              progress=False, sample_frames=2, val_max_frames=96, log_every=10, amp="fp32", channels_last="off",
              threads=1, epochs=4, seed=0)
    train(make_config("cpu", **kw), tmp_path / "balanced")
    with open(tmp_path / "balanced" / "val.csv", newline="") as f:
        iou = [float(r["plan_iou"]) for r in csv.DictReader(f)]
    assert len(iou) == 4 and min(iou) > 0.3, iou
    assert (tmp_path / "balanced" / "val_curves.png").stat().st_size > 1000
    capsys.readouterr()
    train(make_config("cpu", loss="paper", max_steps=21, **kw), tmp_path / "paper")
    err = capsys.readouterr().err
    assert "plan head validation IoU 0.000 after epoch 1" in err, err


def test_signal_weight_weighs_the_lit_signal_pixels_of_the_colour_reconstruction():
    from sumo_bev import channels
    from training.vae.train import _rec_pixel_weight

    out, tg = fixed_batch()
    cfg = make_config("cpu")
    assert cfg.signal_weight == 1.0 and _rec_pixel_weight(cfg, torch.zeros(1, 11, 64, 64)) is None
    x = torch.zeros(4, 11, 64, 64)
    x[:, channels.INDEX["tl_red"], 10:12, 20:30] = 1.0  # 20 lit pixels per image
    x[:, channels.INDEX["tl_green"], 40, 5:10] = 1.0    # 5 more
    heavy = make_config("cpu", signal_weight=5.0)
    w = _rec_pixel_weight(heavy, x)
    assert w.shape == (4, 1, 64, 64) and int((w == 5.0).sum()) == 4 * 25 and int((w == 1.0).sum()) == 4 * (4096 - 25)
    plain, t_plain = vae_loss(out, tg, _weights(heavy), pos_weight=_pos_weights(heavy))
    weighted, t_w = vae_loss(out, tg, _weights(heavy), pos_weight=_pos_weights(heavy), rec_pixel_weight=w)
    per = torch.nn.functional.binary_cross_entropy_with_logits(out["rec"], tg["rec"], reduction="none")
    extra = (per * (w - 1.0)).flatten(1).sum(1).mean()
    assert float(weighted - plain) == pytest.approx(float(extra), rel=1e-4) and float(extra) > 0
    assert float(t_w["rec"]) == pytest.approx(float(t_plain["rec"]))  # reported terms stay the plain NLL
    with pytest.raises(ConfigError, match="signal_weight"):
        make_config("cpu", signal_weight=0.5)
