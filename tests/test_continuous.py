"""Continuous actions: the env's control 'accel', the continuous SAC agents sac_ae_continuous / curl_continuous
(training/agents/sac_continuous.py), their replay, policy file and evaluation (real SUMO + torch, small sizes)."""
from __future__ import annotations

import io
import json
import math
import warnings

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import sumo_bev
from sumo_bev.config import ConfigError, from_dict, to_dict
from sumo_bev.ego import accel_command
from training.agents.base import Agent
from training.agents.pixel_dqn import CNNConfig
from training.agents.sac_continuous import (CURLContinuousAgent, CURLContinuousConfig, SACAEContinuousAgent,
                                            SACAEContinuousConfig, squashed_sample)
from training.loop import Stage, TrainConfig, train
from training.methods import METHODS
from training.replay import PixelReplay, ReplayBuffer

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")
OBS = (11, 64, 64)
SIM = {"warmup_s": 2.0, "lateral_resolution": 0.0, "random_signal_offset": False}
LEVELS = {"ego": {"accel_levels": [-1.0, 0.0, 1.0]}}
SMALL = {m: c(cnn=CNNConfig(channels=[16, 32, 32], features=32), hidden=[64, 64])
         for m, c in (("sac_ae_continuous", SACAEContinuousConfig), ("curl_continuous", CURLContinuousConfig))}
AGENTS = {"sac_ae_continuous": SACAEContinuousAgent, "curl_continuous": CURLContinuousAgent}
AUX = {"sac_ae_continuous": "decoder", "curl_continuous": "W"}


def _frames(n: int, seed: int) -> np.ndarray:
    """BEV-like frames: a few filled rectangles per frame (each frame different)."""
    rng = np.random.default_rng(seed)
    f = np.zeros((n, *OBS), np.uint8)
    for i in range(n):
        for _ in range(4):
            c, y, x = rng.integers(0, 11), rng.integers(0, 52), rng.integers(0, 52)
            f[i, c, y:y + 10, x:x + 10] = 255
    return f


def _agent(method: str, **kw):
    return AGENTS[method](OBS, 1, SMALL[method], gamma=0.9, batch_size=8, **kw)


def _batch(n: int = 8, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    f = _frames(n + 1, seed)
    return {"state": f[:-1], "next_state": f[1:], "action": rng.uniform(-1, 1, (n, 1)).astype(np.float32),
            "reward": rng.normal(size=n).astype(np.float32), "terminated": np.zeros(n, bool)}


def _rollout(env, seed: int, actions) -> tuple[list, list, list]:
    obs, _ = env.reset(seed=seed)
    frames, rewards, poses = [obs], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        frames.append(obs)
        rewards.append(r)
        poses.append(info["ego_pose"])
        if term or trunc:
            break
    return frames, rewards, poses


# --------------------------------------------------------------------------------------
# the env's control 'accel'
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(120)
def test_gymnasium_env_checker_passes_on_accel(make_env):
    env = make_env("roundabout", vehicles=5, control="accel", sim=SIM)
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    assert float(env.action_space.low[0]) == -1.0 and float(env.action_space.high[0]) == 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_commands_are_clipped_and_non_finite_ones_refused():
    assert accel_command(2.5) == 1.0 and accel_command(np.array([-7.0], np.float32)) == -1.0
    assert accel_command(np.float32(0.25)) == 0.25
    for bad in (np.nan, [np.inf], -np.inf):
        with pytest.raises(ValueError, match="not finite"):
            accel_command(bad)
    with pytest.raises(ValueError, match="shape"):
        accel_command([0.1, 0.2])
    with pytest.raises(ValueError, match="longitudinal command"):
        accel_command("fast")


@pytest.mark.timeout(120)
def test_same_seed_same_episode_and_out_of_range_commands_clip(make_env):
    env = make_env("roundabout", vehicles=5, control="accel", sim=SIM)
    cmds = np.random.default_rng(3).uniform(-1, 1, (25, 1)).astype(np.float32)
    f1, r1, _ = _rollout(env, 11, cmds)
    f2, r2, _ = _rollout(env, 11, cmds)
    assert len(r1) == len(r2) > 5 and r1 == r2 and all(np.array_equal(a, b) for a, b in zip(f1, f2))
    f3, r3, _ = _rollout(env, 11, np.clip(cmds * 3, -5, 5))   # beyond [-1, 1]: clipped
    f4, r4, _ = _rollout(env, 11, np.clip(cmds * 3, -1, 1))
    assert r3 == r4 and all(np.array_equal(a, b) for a, b in zip(f3, f4))
    env.reset(seed=1)
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan], np.float32))


@pytest.mark.timeout(150)
def test_a_command_equal_to_a_level_drives_as_the_discrete_speed_action():
    cmds = [1.0] * 12 + [-1.0] * 4 + [0.0] * 4 + [1.0] * 5
    runs = {}
    for control, actions in (("accel", [np.array([c], np.float32) for c in cmds]),
                             ("speed", [int(c) + 1 for c in cmds])):  # levels [-1, 0, 1]: index = command + 1
        env = sumo_bev.make("roundabout", vehicles=10, aggressive=0.0, control=control, sim=SIM, **LEVELS)
        try:
            runs[control] = _rollout(env, 4, actions)
        finally:
            env.close()
    (fa, ra, pa), (fs, rs, ps) = runs["accel"], runs["speed"]
    assert len(ra) == len(rs) > 10 and ra == rs
    assert all(np.array_equal(a, b) for a, b in zip(pa, ps)) and all(np.array_equal(a, b) for a, b in zip(fa, fs))
    assert max(abs(p[0] - pa[0][0]) + abs(p[1] - pa[0][1]) for p in pa) > 5.0  # it drove


# --------------------------------------------------------------------------------------
# the agents
# --------------------------------------------------------------------------------------


def test_squashed_gaussian_log_prob_matches_the_density_of_tanh_of_a_gaussian():
    mu = torch.tensor([[0.3], [-1.2], [0.0], [2.0]], dtype=torch.float64)
    log_std = torch.tensor([[-0.5], [0.2], [-2.0], [-1.0]], dtype=torch.float64)
    noise = torch.tensor([[0.7], [-0.4], [1.5], [-2.0]], dtype=torch.float64)
    a, logp = squashed_sample(torch.cat([mu, log_std], 1), noise)
    assert torch.allclose(a, torch.tanh(mu + noise * log_std.exp()))

    def cdf(x, m, s):  # P(tanh(U) <= x), U ~ N(m, s)
        return 0.5 * (1 + math.erf((math.atanh(x) - m) / (s * math.sqrt(2))))

    h = 1e-6
    for i in range(len(mu)):
        m, s, x = float(mu[i]), math.exp(float(log_std[i])), float(a[i])
        numeric = math.log((cdf(x + h, m, s) - cdf(x - h, m, s)) / (2 * h))
        assert abs(float(logp[i]) - numeric) < 1e-3 * max(1.0, 1 / (1 - x * x)), (i, float(logp[i]), numeric)


@pytest.mark.parametrize("method", list(AGENTS))
def test_agents_fit_the_protocol_act_in_range_and_greedy_is_tanh_mu(method):
    agent = _agent(method)
    assert isinstance(agent, Agent) and METHODS[method].agent is AGENTS[method] and METHODS[method].controls == ("accel",)
    assert agent.target_entropy == -1.0 and math.isclose(agent.exploration(0), 0.1, rel_tol=1e-6)
    obs = _frames(5, 1)
    out = agent.actor_output(obs)
    assert out.shape == (5, 2) and bool(((out[:, 1] >= -10) & (out[:, 1] <= 2)).all())
    g = agent.act(obs)
    assert g.dtype == np.float32 and g.shape == (5, 1) and np.allclose(g, torch.tanh(out[:, :1]).numpy())
    s = agent.act(obs, np.random.default_rng(0), step=0)
    assert s.shape == (5, 1) and not np.allclose(s, g)
    assert np.array_equal(s, agent.act(obs, np.random.default_rng(0), step=7))  # the same draws, the same sample
    wide = torch.tensor([[50.0, 2.0], [-50.0, 2.0], [0.0, 2.0]]).repeat(200, 1)  # saturated and wide Gaussians
    for b in (agent.behaviour_action(wide, np.random.default_rng(1), {}), agent.greedy_action(wide)):
        assert b.dtype == np.float32 and np.all(np.abs(b) <= 1.0)
    with pytest.raises(TypeError, match="no action probabilities"):  # the discrete agents' probs() has no meaning here
        agent.probs(obs)


@pytest.mark.parametrize("method", list(AGENTS))
def test_one_learn_step_moves_critic_actor_alpha_and_the_representation_loss(method):
    torch.manual_seed(0)
    agent = _agent(method)

    def snap():
        mods = {"critic": agent.critic, "actor": agent.actor, "encoder": agent.encoder, "aux": agent.aux[AUX[method]],
                "critic_target": agent.critic_target}
        return {k: [p.detach().clone() for p in m.parameters()] for k, m in mods.items()} | \
            {"log_alpha": [agent.log_alpha.detach().clone()]}

    before = snap()
    out = agent.learn(_batch(), np.random.default_rng(0))
    after = snap()
    for k in before:
        assert any(not torch.equal(a, b) for a, b in zip(before[k], after[k])), f"{k} did not change"
    assert {"td_loss", "q_mean", "actor_loss", "entropy", "alpha"} <= set(out)
    assert ("rec_loss" if method == "sac_ae_continuous" else "curl_loss") in out
    assert all(math.isfinite(v) for v in out.values())
    moved = snap()
    agent.learn(_batch(seed=1), np.random.default_rng(1))  # gradient step 1: no actor / alpha / target update
    assert all(torch.equal(a, b) for a, b in zip(moved["actor"], snap()["actor"]))
    assert torch.equal(moved["log_alpha"][0], snap()["log_alpha"][0])


@pytest.mark.parametrize("method", list(AGENTS))
def test_state_dict_round_trip_gives_identical_actions_and_learning(method):
    a = _agent(method, reward_scale=0.1)
    a.learn(_batch(), np.random.default_rng(0))
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = _agent(method, reward_scale=0.1)
    b.load_state_dict(torch.load(buf, weights_only=True))
    obs = _frames(4, 2)
    assert np.array_equal(a.act(obs), b.act(obs))
    assert np.array_equal(a.act(obs, np.random.default_rng(3), 0), b.act(obs, np.random.default_rng(3), 0))
    assert a.gradient_steps == b.gradient_steps == 1 and a.exploration(0) == b.exploration(0)
    torch.manual_seed(5)
    la = a.learn(_batch(seed=2), np.random.default_rng(2))
    torch.manual_seed(5)
    assert la == b.learn(_batch(seed=2), np.random.default_rng(2))


def test_control_and_method_must_fit_at_config_validation():
    small = {"method": "sac_ae_continuous", "agent": to_dict(SMALL["sac_ae_continuous"])}
    assert from_dict(TrainConfig, {**small, "control": "accel"}).control == "accel"
    with pytest.raises(ConfigError, match=r"control.*'sac_ae_continuous' acts in control 'accel', got 'speed'"):
        from_dict(TrainConfig, {**small, "control": "speed"})
    with pytest.raises(ConfigError, match=r"control.*'curl' acts in control 'full' or 'speed', got 'accel'"):
        from_dict(TrainConfig, {"method": "curl", "control": "accel"})
    with pytest.raises(ConfigError, match=r"control.*'ours'.*got 'accel'"):
        from_dict(TrainConfig, {"method": "ours", "control": "accel"})
    with pytest.raises(ConfigError, match="control: must be one of full, speed, accel"):
        from_dict(TrainConfig, {"method": "curl", "control": "steer"})
    with pytest.raises(ConfigError, match="agent.log_std_min"):
        from_dict(TrainConfig, {"method": "curl_continuous", "control": "accel", "agent": {"log_std_min": 3.0}})


def test_replays_store_float_action_vectors_and_keep_int_actions_for_discrete_runs():
    f = _frames(6, 0)
    rp = PixelReplay(20, OBS, 1, action_dim=1)
    for t in range(5):
        rp.add(f[t:t + 1], np.array([[0.1 * t - 0.2]], np.float32), np.ones(1, np.float32), f[t + 1:t + 2],
               np.zeros(1, bool), env=[0], ended=[False])
    s = rp.sample(16, np.random.default_rng(0))
    assert s["action"].dtype == np.float32 and s["action"].shape == (16, 1)
    assert np.isin(s["action"][:, 0], (np.arange(5) * 0.1 - 0.2).astype(np.float32)).all()
    back = PixelReplay(20, OBS, 1, action_dim=1)
    back.load_state_dict({k: np.asarray(v) for k, v in rp.state_dict().items()})
    assert np.array_equal(back.action, rp.action) and back.size == rp.size == 5
    discrete = PixelReplay(20, OBS, 1)
    assert discrete.action.dtype == np.int64 and discrete.action.shape == (1, 20)
    with pytest.raises(ValueError, match="another control mode"):
        discrete.load_state_dict(rp.state_dict())
    assert PixelReplay.nbytes_for(10, OBS, action_dim=1) == PixelReplay.nbytes_for(10, OBS) - 10 * 4
    rb = ReplayBuffer(8, 3, action_dim=2)
    rb.add(np.zeros((2, 3)), np.array([[0.5, -0.5], [1.0, 0.0]], np.float32), np.ones(2), np.ones((2, 3)),
           np.zeros(2, bool))
    assert rb.sample(4, np.random.default_rng(0))["action"].shape == (4, 2)
    with pytest.raises(ValueError, match="another control mode"):
        ReplayBuffer(8, 3).load_state_dict(rb.state_dict())


# --------------------------------------------------------------------------------------
# evaluation: scripted and reference drivers under 'accel'
# --------------------------------------------------------------------------------------


def test_scripted_policies_under_accel_send_commands():
    from evaluation.policies import load_policy

    obs = _frames(3, 0)
    for name, cmd in (("always_brake", -1.0), ("always_accelerate", 1.0), ("always_coast", 0.0)):
        a = load_policy(name, control="accel").act(obs)
        assert a.dtype == np.float32 and a.shape == (3, 1) and np.all(a == cmd)
    r = load_policy("random", control="accel")
    r.reset(4)
    a = r.act(obs)
    r.reset(4)
    assert a.shape == (3, 1) and np.all(np.abs(a) <= 1) and np.array_equal(a, r.act(obs)) and len(set(a[:, 0])) == 3


@pytest.mark.timeout(150)
def test_rule_driver_under_accel_drives_as_under_speed():
    from evaluation.episodes import run_episode
    from evaluation.policies import load_policy

    rows = {}
    for control in ("accel", "speed"):
        env = sumo_bev.make("roundabout", vehicles=10, aggressive=0.0, control=control, sim={**SIM, "episode_length_s": 8.0})
        try:
            rows[control] = run_episode(env, load_policy("rule", control=control), seed=3, vehicles=10, aggressive=0.0)
        finally:
            env.close()
    assert rows["accel"] == rows["speed"] and rows["accel"]["progress_m"] > 5.0


# --------------------------------------------------------------------------------------
# end to end: training, resume, policy file, evaluation
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(400)
@pytest.mark.parametrize("method", list(AGENTS))
def test_continuous_methods_train_resume_and_evaluation_drives_them(method, tmp_path):
    import csv

    from evaluation.episodes import evaluate
    from evaluation.policies import BEHAVIOUR_SEED, LearnedPolicy, load_policy

    cfg = TrainConfig(scenario="roundabout", method=method, control="accel", total_steps=300, num_envs=1,
                      learning_starts=100, buffer_size=1000, batch_size=8, curriculum=[Stage(0, 150), Stage(10, 0)],
                      episode_length_s=15.0, env={"sim": SIM}, reward_scale=0.1, agent=to_dict(SMALL[method]),
                      progress=False, log_every=50, checkpoint_every=150, save_replay=True, seed=0, device="cpu")
    out = tmp_path / "run"
    part = train(cfg, out, _stop_at_step=150)
    assert part["steps"] < 300 and not (out / "policy.pt").exists() and part["gradient_steps"] >= 40
    summary = train(cfg, out)  # the same call resumes (replay.npz with float actions included)
    assert summary["steps"] >= 300 and summary["starts"] == 2 and summary["gradient_steps"] >= 190
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["action_dim"] == 1 and ck["n_actions"] == 0 and ck["control"] == "accel"
    with np.load(out / "replay.npz") as z:
        assert z["action"].dtype == np.float32 and z["action"].shape[-1] == 1 and np.abs(z["action"]).max() <= 1
    agent = AGENTS[method](OBS, 1, SMALL[method])
    agent.load_state_dict(ck["agent"])
    obs = _frames(4, 3)
    pi = load_policy(out / "policy.pt", control="accel")
    assert isinstance(pi, LearnedPolicy) and pi.action_dim == 1 and pi.n_actions == 0
    assert np.array_equal(pi.act(obs), agent.act(obs)) and pi.act(obs).shape == (4, 1)
    pb = load_policy(out / "checkpoint.pt", act="behaviour")
    pb.reset(5)
    assert np.array_equal(pb.act(obs), agent.act(obs, np.random.default_rng([5, BEHAVIOUR_SEED]), step=0))
    with pytest.raises(ValueError, match="trained with control 'accel'"):
        load_policy(out / "policy.pt", control="speed")
    ev_out = tmp_path / "eval"
    res = evaluate([str(out / "policy.pt"), "always_accelerate"], ev_out, scenario="roundabout", vehicles=[5], runs=1,
                   episodes=1, env={"sim": {**SIM, "episode_length_s": 5.0}}, record=1, progress=False)
    assert res["control"] == "accel" and res["episodes_run"] == 2 and res["gifs"]  # the recorder captions commands
    rows = list(csv.DictReader((ev_out / "episodes.csv").open()))
    assert len(rows) == 2 and all(int(r["steps"]) >= 1 for r in rows)
    # a table of discrete rows (control 'speed') takes the continuous row too, on the same episodes: a reference row
    # first, the agent's row added to the folder later (as the pipeline does)
    mixed = tmp_path / "mixed"
    common = dict(scenario="roundabout", vehicles=[5], runs=1, episodes=1, control="speed", progress=False,
                  env={"sim": {**SIM, "episode_length_s": 5.0}})
    evaluate(["always_accelerate"], mixed, **common)
    res = evaluate([str(out / "policy.pt")], mixed, **common)
    assert res["control"] == "speed" and res["episodes_run"] == 1
    cfg = json.loads((mixed / "config.json").read_text())
    assert cfg["control"] == "speed"
    assert {p["label"]: p["control"] for p in cfg["policies"]} == {method: "accel", "always_accelerate": "speed"}
    ep = {r["method"]: r for r in csv.DictReader((mixed / "episodes.csv").open())}
    assert set(ep) == {method, "always_accelerate"} and ep[method]["seed"] == ep["always_accelerate"]["seed"]
    assert f"control 'speed' ({method}: control 'accel')" in (mixed / "tables.md").read_text()
    rows = list(csv.DictReader((out / "train.csv").open()))
    assert any(int(r["step"]) > 100 and math.isfinite(float(r["td_loss"])) for r in rows)
    assert all(0 < float(r["epsilon"]) < 10 for r in rows)  # the temperature alpha, logged as 'epsilon'
