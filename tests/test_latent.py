"""The latent-space figure (paper Fig. 9) on a tiny synthetic dataset and an untrained VAE."""
import json

import pytest
import torch

from training.latent import make_figures
from training.synthetic import write_synthetic_dataset
from training.vae.checkpoint import write_untrained_checkpoint


def test_latent_figures_cover_every_dimension_and_head(tmp_path):
    torch.set_num_threads(1)
    data = write_synthetic_dataset(tmp_path / "ds", episodes=6, frames_per_episode=16, shards=1)
    ck = write_untrained_checkpoint(tmp_path / "vae" / "vae.pt", heads=("rec", "pred"), channels=8, latent_dim=6)
    stats = make_figures(ck, data, tmp_path / "fig", frames=64)
    assert len(stats["mu_std"]) == 6 and len(stats["kl_per_dim"]) == 6
    assert stats["heads"] == ["rec", "pred"] and 0 < stats["frames"] <= 64
    for key in ("violin", "traversal"):
        assert (tmp_path / "fig" / f"latent_{key}.png").stat().st_size > 5_000
    assert json.loads((tmp_path / "fig" / "latent_stats.json").read_text())["frames"] == stats["frames"]


def test_latent_figure_refuses_a_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError):
        make_figures(tmp_path / "nope.pt", tmp_path)
