"""Ecosystem check: Stable-Baselines3 PPO (CnnPolicy) on ``sumo_bev/Intersection5-v0`` through
examples/sb3_ppo.py (real SUMO + torch; skipped when stable-baselines3 is not installed)."""
from __future__ import annotations

import csv
import importlib.util
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.logger import configure  # noqa: E402
from stable_baselines3.common.torch_layers import NatureCNN  # noqa: E402
from stable_baselines3.common.vec_env import VecTransposeImage, is_vecenv_wrapped  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")

_spec = importlib.util.spec_from_file_location("sb3_ppo", Path(__file__).resolve().parents[1] / "examples" / "sb3_ppo.py")
ex = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ex)

TINY = dict(vehicles=2, aggressive=0.0, control="speed", episode_s=15.0, warmup_s=2.0)  # <= 30 decisions an episode


@pytest.mark.timeout(120)
def test_sb3_check_env_passes_without_image_warnings():
    env = ex.make_env(**TINY, seed=0)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, warn=True)
    finally:
        env.close()
    # SB3 warns about images with a wrong dtype, bounds or too small a size: none may apply to the BEV
    sb3_image = [str(w.message) for w in caught if "image" in str(w.message).lower()]
    assert not sb3_image, sb3_image


@pytest.mark.timeout(180)
def test_ppo_cnn_learns_saves_and_loads(tmp_path):
    env = ex.make_env(**TINY, reward_scale=0.01, seed=0)
    try:
        model = ex.make_model(env, seed=0, device="cpu", n_steps=128, batch_size=32, n_epochs=2, verbose=0)
        # the 11-channel uint8 BEV is a channel-first image to SB3: no transpose, NatureCNN over 11 channels, /255
        assert not is_vecenv_wrapped(model.get_env(), VecTransposeImage)
        assert model.observation_space.shape == (11, 64, 64)
        assert isinstance(model.policy.features_extractor, NatureCNN) and model.policy.normalize_images
        assert model.policy.features_extractor.cnn[0].in_channels == 11
        model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
        model.learn(total_timesteps=256)
        obs = model.rollout_buffer.observations.reshape(-1, 11, 64, 64)[:32].astype(np.uint8)
    finally:
        env.close()
    assert model.num_timesteps >= 256
    with (tmp_path / "log" / "progress.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("train/loss")]
    assert rows, "no PPO update was logged"
    for key in ("train/loss", "train/value_loss", "train/policy_gradient_loss", "train/entropy_loss"):
        assert math.isfinite(float(rows[-1][key])), (key, rows[-1][key])
    assert obs.std() > 0  # real BEV frames, not zeros

    model.save(tmp_path / "ppo.zip")
    loaded = PPO.load(tmp_path / "ppo.zip", device="cpu")
    a0, _ = model.predict(obs, deterministic=True)
    a1, _ = loaded.predict(obs, deterministic=True)
    assert a0.shape == (32,) and np.array_equal(a0, a1)
    for (k, v0), v1 in zip(model.policy.state_dict().items(), loaded.policy.state_dict().values()):
        assert np.array_equal(v0.cpu().numpy(), v1.cpu().numpy()), k


@pytest.mark.timeout(180)
def test_example_script_end_to_end(tmp_path, capsys):
    summary = ex.main(["--steps", "64", "--n-steps", "64", "--batch-size", "32", "--vehicles", "1",
                       "--episode-s", "10", "--eval-episodes", "1", "--device", "cpu", "--out", str(tmp_path)])
    assert summary["steps"] >= 64 and (tmp_path / "ppo_cnn.zip").is_file() and (tmp_path / "summary.json").is_file()
    assert summary["episodes"][0]["outcome"] in {"success", "crash", "off_road", "timeout"}
    assert "greedy episodes" in capsys.readouterr().out
