"""Stable-Baselines3 PPO (CnnPolicy) trained directly on a sumo-bev gymnasium env.

An ecosystem check: the env is used exactly as any gymnasium image env would be, through
``gymnasium.make("sumo_bev/Intersection5-v0", ...)``, by an off-the-shelf library. It is not
one of the paper's methods (those are the VAE + DQN pipeline under ``training/``).

    pip install -e '.[sb3]'
    python examples/sb3_ppo.py --steps 20000 --vehicles 10 --out runs/sb3_ppo

How the observation reaches the CNN (checked by ``check_observation`` below, SB3 2.x):

* The observation space is ``Box(0, 255, (11, 64, 64), uint8)``. SB3's ``is_image_space``
  accepts it: uint8, bounds exactly [0, 255], 3 dimensions. Its channel-count test (1, 3 or 4
  channels) only runs with ``check_channels=True``, which neither ``NatureCNN`` nor the policy
  uses, so 11 channels are fine; ``NatureCNN`` reads ``n_input_channels = shape[0] = 11``.
* SB3 decides channel order by the smallest dimension (``is_image_space_channels_first``):
  11 < 64, so the space is channel-first, which it is. SB3 therefore does *not* wrap the env in
  ``VecTransposeImage`` (it only does so for channel-last images), and we must not add one:
  it would move a 64-pixel axis into the channel slot.
* ``normalize_images=True`` (SB3's default, passed explicitly here) divides by 255 inside the
  policy. That is right for every channel: all are 0-255 intensities (masks at 255, history
  channels dimmer for older frames), none is a count or an index.
* NatureCNN at 64x64: 8x8/4 -> 15x15, 4x4/2 -> 6x6, 3x3/1 -> 4x4, so 64x4x4 = 1024 features
  into its 512-unit layer; 64 px is above SB3's 36x36 minimum, no custom extractor needed.

Rewards are in physical units (a crash is -400, a metre driven +1), so they are scaled by
``--reward-scale`` (default 0.01) before PPO sees them; evaluation reports unscaled returns.
libsumo runs one simulation per process, so training uses one env (SB3's DummyVecEnv) and the
training env is closed before the evaluation env opens.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import sumo_bev  # noqa: F401  (registers the sumo_bev/ env ids)


def make_env(scenario: str = "sumo_bev/Intersection5-v0", vehicles: int = 10, aggressive: float = 0.2,
             control: str = "speed", episode_s: float | None = None, warmup_s: float | None = None,
             reward_scale: float = 1.0, seed: int | None = None) -> gym.Env:
    """``gymnasium.make`` of a sumo_bev env id; ``episode_s``/``warmup_s`` None keep the scenario's own."""
    sim = {k: v for k, v in (("episode_length_s", episode_s), ("warmup_s", warmup_s)) if v is not None}
    env = gym.make(scenario, vehicles=vehicles, aggressive=aggressive, control=control, seed=seed,
                   **({"sim": sim} if sim else {}))
    if reward_scale != 1.0:
        env = gym.wrappers.TransformReward(env, lambda r: float(r) * reward_scale)
    return env


def check_observation(space) -> None:
    """Fail loudly if SB3 would not treat the BEV as a channel-first uint8 image (see module docstring)."""
    from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first

    assert is_image_space(space), f"SB3 does not see {space} as an image (uint8, bounds [0, 255])"
    assert is_image_space_channels_first(space), f"SB3 would treat {space} as channel-last and transpose it"


def make_model(env, seed: int = 0, device: str = "auto", n_steps: int = 256, batch_size: int = 64,
               n_epochs: int = 4, lr: float = 3e-4, verbose: int = 1):
    from stable_baselines3 import PPO

    check_observation(env.observation_space)
    return PPO("CnnPolicy", env, n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs, learning_rate=lr,
               gamma=0.99, ent_coef=0.01, seed=seed, device=device, verbose=verbose,
               policy_kwargs=dict(normalize_images=True))


def evaluate(model, env, episodes: int, seed: int = 10_000) -> list[dict]:
    """Greedy (deterministic) episodes; outcome and unscaled return per episode."""
    rows = []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        done, ret, steps = False, 0.0, 0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            ret += sum(info["reward_terms"].values())  # unscaled, whatever wrapper scales the reward
            steps += 1
            done = terminated or truncated
        ev = info["events"]
        outcome = ("crash" if ev["collision"] else "success" if ev["goal_reached"] else
                   "off_road" if ev["off_road"] else "timeout")
        rows.append({"episode": ep, "seed": seed + ep, "outcome": outcome, "return": round(ret, 2),
                     "decisions": steps, "progress_m": round(float(ev["progress"]), 1),
                     "red_lights": info["episode_stats"]["red_lights"]})
    return rows


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="sumo_bev/Intersection5-v0", help="a sumo_bev/ gymnasium env id")
    p.add_argument("--steps", type=int, default=20_000, help="PPO environment steps (decisions)")
    p.add_argument("--vehicles", type=int, default=10, help="background vehicles")
    p.add_argument("--aggressive", type=float, default=0.2)
    p.add_argument("--control", choices=("speed", "full"), default="speed")
    p.add_argument("--episode-s", type=float, default=None, help="episode length in simulated seconds "
                   "(default: the scenario's)")
    p.add_argument("--reward-scale", type=float, default=0.01)
    p.add_argument("--n-steps", type=int, default=256, help="PPO rollout length")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--out", default="runs/sb3_ppo")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    common = dict(scenario=a.scenario, vehicles=a.vehicles, aggressive=a.aggressive, control=a.control,
                  episode_s=a.episode_s)

    import torch
    from stable_baselines3 import PPO

    if a.threads:
        torch.set_num_threads(a.threads)
    env = make_env(**common, reward_scale=a.reward_scale, seed=a.seed)
    model = make_model(env, seed=a.seed, device=a.device, n_steps=a.n_steps, batch_size=a.batch_size)
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.steps)
    train_s = time.perf_counter() - t0
    env.close()  # libsumo: one simulation per process
    model.save(out / "ppo_cnn.zip")
    print(f"trained {model.num_timesteps} steps in {train_s:.0f} s ({model.num_timesteps / train_s:.1f} steps/s); "
          f"saved {out / 'ppo_cnn.zip'}")

    model = PPO.load(out / "ppo_cnn.zip", device=a.device)
    env = make_env(**common, seed=a.seed + 1)
    try:
        rows = evaluate(model, env, a.eval_episodes)
    finally:
        env.close()
    for r in rows:
        print(f"episode {r['episode']} (seed {r['seed']}): {r['outcome']}, return {r['return']}, "
              f"{r['decisions']} decisions, at route position {r['progress_m']} m, {r['red_lights']} red lights")
    summary = {"scenario": a.scenario, "vehicles": a.vehicles, "steps": int(model.num_timesteps),
               "train_s": round(train_s, 1), "steps_per_s": round(model.num_timesteps / train_s, 1),
               "success": sum(r["outcome"] == "success" for r in rows) / len(rows),
               "crash": sum(r["outcome"] == "crash" for r in rows) / len(rows), "episodes": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"success {summary['success']:.0%}, crash {summary['crash']:.0%} over {len(rows)} greedy episodes")
    return summary


if __name__ == "__main__":
    main()
