"""dqn_cnn_e2e and what it stands on: the agent interface, the method registry, the pixel replay (real SUMO + torch)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from sumo_bev.config import ConfigError, from_dict
from training.agents.base import Agent
from training.agents.dqn import DQNAgent
from training.agents.pixel_dqn import CNNConfig, PixelDQNAgent
from training.loop import Stage, TrainConfig, train
from training.methods import METHODS, get
from training.replay import PixelReplay, ReplayBuffer
from training.train import make_config

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")
ENV = {"sim": {"warmup_s": 2.0, "lateral_resolution": 0.0, "random_signal_offset": False}, "decision_s": 0.1}
SMALL_CNN = CNNConfig(channels=[16, 32, 32], features=64)


def _pixel_cfg(**kw) -> TrainConfig:
    base = dict(scenario="intersection5", method="dqn_cnn_e2e", control="speed", total_steps=1500, num_envs=1,
                learning_starts=200, buffer_size=3000, batch_size=32, lr=1e-3, target_update=200, eps_fraction=0.4,
                curriculum=[Stage(0, 0)], episode_length_s=15.0, env=ENV, reward_scale=0.1, cnn=SMALL_CNN,
                progress=False, log_every=100, checkpoint_every=10**9, seed=0, device="cpu")
    base.update(kw)
    return make_config(**base)  # the agent's settings (lr, target_update, eps_fraction, cnn) given flat


# --------------------------------------------------------------------------------------
# interface and registry
# --------------------------------------------------------------------------------------


def test_every_registered_agent_fits_the_agent_protocol():
    latent = DQNAgent(21, 3)
    pixel = PixelDQNAgent((11, 64, 64), 3, cnn=SMALL_CNN)
    assert isinstance(latent, Agent) and isinstance(pixel, Agent)
    assert not isinstance(ReplayBuffer(4, 2), Agent)  # the check is not vacuous
    cfg = _pixel_cfg()
    for m in METHODS.values():  # every registered agent, built as the trainer builds it
        shape = (21,) if m.representation.kind == "frozen_vae" else (11, 64, 64)
        agent_cfg = m.parse_agent(cfg.agent if m.name == cfg.method else {})
        size = 1 if m.continuous else 3  # the action's size (Box) or the action count (Discrete), as the loop gives
        agent = m.agent.from_config(shape, size, agent_cfg, cfg.loop_settings(), "cpu")
        assert isinstance(agent, Agent) and agent.n_actions == (0 if m.continuous else 3), m.name
        assert not m.continuous or agent.action_dim == 1, m.name
        assert hasattr(m.agent, "greedy_network") and m.agent_config is m.agent.config_class
        assert m.representation.kind in ("frozen_vae", "pixels") and m.summary
    assert {"ours", "dqn_cnn_e2e", "sac_ae", "curl"} <= set(METHODS)
    assert get("dqn_cnn_e2e").replay is PixelReplay and get("ours").replay is ReplayBuffer
    assert get("ours").representation.heads == ("rec", "plan", "pred") and get("ours").representation.hazard
    with pytest.raises(ValueError, match="unknown method 'sac_magic'"):
        get("sac_magic")


def test_pixel_agent_save_load_gives_the_same_greedy_actions_and_it_learns():
    rng = np.random.default_rng(0)
    a = PixelDQNAgent((11, 64, 64), 3, cnn=SMALL_CNN, lr=1e-3, gamma=0.0, batch_size=8, target_every=2)
    replay = PixelReplay(64, (11, 64, 64))
    obs = rng.integers(0, 256, (1, 11, 64, 64), dtype=np.uint8)
    for t in range(40):  # a bandit (gamma 0): action 2 pays 1, the others 0, so Q(., 2) must rise above the rest
        nxt = rng.integers(0, 256, (1, 11, 64, 64), dtype=np.uint8)
        act = np.array([t % 3])
        replay.add(obs, act, (act == 2).astype(np.float32), nxt, np.array([False]), env=[0], ended=[t % 10 == 9])
        obs = nxt
    before = a.q.encoder.conv[0].weight.detach().clone()
    losses = [a.update(replay, rng)["td_loss"] for _ in range(150)]
    assert not torch.equal(before, a.q.encoder.conv[0].weight)  # the TD loss trains the encoder
    assert np.mean(losses[-20:]) < np.mean(losses[:20])
    test = rng.integers(0, 256, (5, 11, 64, 64), dtype=np.uint8)
    assert (a.act(test) == 2).all()
    b = PixelDQNAgent((11, 64, 64), 3, cnn=SMALL_CNN, lr=1e-3, batch_size=8, target_every=2)
    b.load_state_dict(a.state_dict())
    assert np.array_equal(a.act(test), b.act(test)) and b.updates == a.updates == 150
    assert all(torch.equal(x, y) for x, y in zip(a.target.state_dict().values(), b.target.state_dict().values()))
    q = PixelDQNAgent.greedy_network(a.export(), 0, 3)  # what evaluation loads
    assert torch.allclose(q(torch.as_tensor(test)), a.q(torch.as_tensor(test)))


# --------------------------------------------------------------------------------------
# pixel replay
# --------------------------------------------------------------------------------------


def _frame(uid: int) -> np.ndarray:
    """A small frame that carries its id in its pixels."""
    f = np.zeros((2, 4, 4), np.uint8)
    f.reshape(-1)[:3] = (uid % 251, (uid // 251) % 251, uid // 63001)
    return f


def _uid(f) -> int:
    v = f.reshape(-1)[:3].astype(int)
    return int(v[0] + 251 * v[1] + 63001 * v[2])


def _fill(replay: PixelReplay, steps: int, seed: int, uid0: int = 1):
    """Two envs with episodes of random lengths, some truncated; returns the transitions as (obs, next, a, r, term)
    ids and the next unused id."""
    rng = np.random.default_rng(seed)
    uid = uid0
    cur = [uid, uid + 1]
    uid += 2
    truth = []
    for _ in range(steps):
        envs = np.nonzero(rng.random(2) < 0.8)[0]  # an env that just ended skips its autoreset step
        if len(envs) == 0:
            continue
        nxt = np.arange(uid, uid + len(envs))
        uid += len(envs)
        term = rng.random(len(envs)) < 0.1
        ended = term | (rng.random(len(envs)) < 0.1)
        act = rng.integers(0, 3, len(envs))
        rew = rng.random(len(envs)).astype(np.float32)
        replay.add(np.stack([_frame(cur[i]) for i in envs]), act, rew, np.stack([_frame(u) for u in nxt]), term,
                   env=envs, ended=ended)
        for k, i in enumerate(envs):
            truth.append((cur[i], int(nxt[k]), int(act[k]), float(rew[k]), bool(term[k])))
            cur[i] = int(nxt[k])
            if ended[k]:  # the next episode starts from a new observation
                cur[i] = uid
                uid += 1
    return truth, uid


def _stored(replay: PixelReplay) -> set:
    e, c = np.nonzero(replay.linked)
    return {(_uid(replay.frames[i, k]), _uid(replay.frames[i, (k + 1) % replay.slots]), int(replay.action[i, k]),
             float(replay.reward[i, k]), bool(replay.terminated[i, k])) for i, k in zip(e, c)}


def test_pixel_replay_gives_the_observed_next_frames_across_episodes_wraps_and_resumes(tmp_path):
    big = PixelReplay(2000, (2, 4, 4), num_envs=2)
    truth, _ = _fill(big, 300, seed=1)
    assert _stored(big) == set(truth) and big.size == len(truth)  # next frames by index are the observed ones
    seen = {t[0] for t in truth} | {t[1] for t in truth}
    assert int(big.filled.sum()) == len(seen) < 2 * len(truth)  # each observed frame once: L + 1 per episode
    batch = big.sample(64, np.random.default_rng(0))
    assert batch["state"].dtype == np.uint8 and batch["state"].shape == (64, 2, 4, 4)
    for s, s2, a in zip(batch["state"], batch["next_state"], batch["action"]):
        assert any(t[0] == _uid(s) and t[1] == _uid(s2) and t[2] == a for t in truth)
    # a small ring: only recent transitions survive, and every one that does is a true one
    small = PixelReplay(60, (2, 4, 4), num_envs=2)
    truth, uid = _fill(small, 300, seed=2)
    assert 0 < small.size < len(truth) and _stored(small) <= set(truth)
    # resume: save -> load -> the same contents; new episodes continue without linking to the old last frames
    path = tmp_path / "replay.npz"
    np.savez(path, **{k: np.asarray(v) for k, v in small.state_dict().items()})
    again = PixelReplay(60, (2, 4, 4), num_envs=2)
    with np.load(path, allow_pickle=False) as z:
        again.load_state_dict({k: z[k] for k in z.files})
    assert _stored(again) == _stored(small) and again.size == small.size
    more, _ = _fill(again, 20, seed=3, uid0=uid)
    assert set(more) <= _stored(again) | set(more) and _stored(again) <= set(truth) | set(more)
    assert {t for t in _stored(again) if t[0] < uid <= t[1]} == set()  # no transition bridges the resume
    with pytest.raises(ValueError, match="not the next observation"):
        again.add(_frame(10**6)[None], np.array([0]), np.array([0.0]), _frame(10**6 + 1)[None], np.array([False]),
                  env=[0], ended=[False])
        again.add(_frame(10**6 + 5)[None], np.array([0]), np.array([0.0]), _frame(10**6 + 6)[None], np.array([False]),
                  env=[0], ended=[False])
    with pytest.raises(ValueError, match="do not fit"):
        PixelReplay(60, (2, 4, 5), num_envs=2).load_state_dict(small.state_dict())


def test_replay_memory_is_bounded_by_config(tmp_path):
    assert PixelReplay.nbytes_for(100_000, (11, 64, 64)) == 100_000 * 45_070  # 4.2 GiB, stated in the README
    with pytest.raises(ConfigError, match=r"buffer_size: a PixelReplay of 1000000 needs 41.97 GiB.*replay_memory_gb=8"):
        train(_pixel_cfg(buffer_size=1_000_000), tmp_path / "a")
    assert not (tmp_path / "a" / "checkpoint.pt").exists()
    with pytest.raises(ConfigError, match="replay_memory_gb"):
        from_dict(TrainConfig, {"method": "dqn_cnn_e2e", "replay_memory_gb": 0})


# --------------------------------------------------------------------------------------
# training and evaluation (real SUMO)
# --------------------------------------------------------------------------------------


def _mean_return(act, episodes: int) -> float:
    import sumo_bev

    env = sumo_bev.make("intersection5", vehicles=0, control="speed", seed=123, sim={**ENV["sim"], "episode_length_s": 15.0})
    rets = []
    try:
        for ep in range(episodes):
            obs, info = env.reset(seed=2**30 + ep)
            done, ret = False, 0.0
            while not done:
                obs, r, term, trunc, info = env.step(act(obs))
                ret += r
                done = term or trunc
            rets.append(ret)
    finally:
        env.close()
    return float(np.mean(rets))


@pytest.mark.timeout(400)
def test_dqn_cnn_e2e_trains_resumes_and_beats_random_on_an_empty_road(tmp_path):
    from evaluation.policies import LearnedPolicy, load_policy

    out = tmp_path / "run"
    cfg = _pixel_cfg(save_replay=True, checkpoint_every=700)
    part = train(cfg, out, _stop_at_step=700)  # stops with a checkpoint and its replay: the same call resumes
    assert part["steps"] < cfg.total_steps and (out / "replay.npz").is_file() and not (out / "policy.pt").exists()
    with np.load(out / "replay.npz", allow_pickle=False) as z:
        saved = int(z["linked"].sum())
    assert saved > 600
    summary = train(cfg, out)
    assert summary["steps"] >= cfg.total_steps and summary["gradient_steps"] > 1000
    with np.load(out / "replay.npz", allow_pickle=False) as z:
        assert int(z["linked"].sum()) > saved + 600 and z["frames"].dtype == np.uint8
    pi = load_policy(out / "policy.pt", control="speed")
    assert isinstance(pi, LearnedPolicy) and pi.method == "dqn_cnn_e2e" and pi.explain(np.zeros((11, 64, 64), np.uint8)) is None
    # save -> load gives the same greedy actions as the trained agent
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    agent = PixelDQNAgent((11, 64, 64), 3, cnn=SMALL_CNN)
    agent.load_state_dict(ck["agent"])
    obs = np.random.default_rng(0).integers(0, 256, (6, 11, 64, 64), dtype=np.uint8)
    assert np.array_equal(pi.act(obs), agent.act(obs))
    rng = np.random.default_rng(0)
    trained = _mean_return(lambda o: int(pi.act(o)[0]), 2)
    rand = _mean_return(lambda o: int(rng.integers(3)), 2)
    assert trained > rand + 10.0, (trained, rand)  # the speed term pays 1 per metre: +10 is 10 m more driven
