"""sac_ae and curl (training/agents/sac.py, sac_ae.py, curl.py): discrete SAC on pixels with an auto-encoder / contrastive loss (real SUMO + torch)."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch
from torch import nn

from sumo_bev.config import ConfigError, from_dict, to_dict
from training.agents.base import Agent
from training.agents.curl import CURLAgent, CURLAgentConfig, CURLConfig, crop_at, random_crop
from training.agents.pixel_dqn import CNNConfig
from training.agents.sac import SACConfig, SACEncoder, soft_update
from training.agents.sac_ae import SACAEAgent, SACAEAgentConfig, SACDecoder
from training.loop import Stage, TrainConfig, train
from training.methods import METHODS, get
from training.replay import PixelReplay
from training.train import make_config

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")
ENV = {"sim": {"warmup_s": 2.0, "lateral_resolution": 0.0, "random_signal_offset": False}, "decision_s": 0.1}
SMALL = {m: c(cnn=CNNConfig(channels=[16, 32, 32], features=32), hidden=[64, 64])
         for m, c in (("sac_ae", SACAEAgentConfig), ("curl", CURLAgentConfig))}
AGENTS = {"sac_ae": SACAEAgent, "curl": CURLAgent}
OBS = (11, 64, 64)


def _frames(n: int, seed: int) -> np.ndarray:
    """BEV-like frames: mostly empty channels with a few filled rectangles (each frame different)."""
    rng = np.random.default_rng(seed)
    f = np.zeros((n, *OBS), np.uint8)
    for i in range(n):
        for _ in range(4):
            c, y, x = rng.integers(0, 11), rng.integers(0, 52), rng.integers(0, 52)
            h, w = rng.integers(4, 13, 2)
            f[i, c, y:y + h, x:x + w] = 255
    return f


def _bandit_replay(seed: int = 0, pay: float = 1.0) -> PixelReplay:
    """60 transitions of a bandit (gamma 0 in the agents below): action 2 pays ``pay``, the others 0."""
    frames = _frames(61, seed)
    replay = PixelReplay(128, OBS)
    for t in range(60):
        act = np.array([t % 3])
        replay.add(frames[t:t + 1], act, pay * (act == 2).astype(np.float32), frames[t + 1:t + 2], np.array([False]),
                   env=[0], ended=[t % 10 == 9])
    return replay


def _agent(method: str, n_actions: int = 3, **kw):
    return AGENTS[method](OBS, n_actions, SMALL[method], gamma=kw.pop("gamma", 0.0), batch_size=kw.pop("batch_size", 16), **kw)


def _saved(state: dict) -> dict:
    """``state`` through torch.save / torch.load(weights_only=True), as a checkpoint goes (no shared tensors)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def _params(agent) -> list[torch.Tensor]:
    mods = [agent.policy, agent.critic, agent.encoder_target, agent.critic_target, *agent.aux.values()]
    return [p.detach().clone() for m in mods for p in m.state_dict().values()] + [agent.log_alpha.detach().clone()]


# --------------------------------------------------------------------------------------
# interface, registry, config
# --------------------------------------------------------------------------------------


def test_registered_sac_methods_fit_the_protocol_and_load_from_config():
    for name, cls in AGENTS.items():
        cfg = TrainConfig(method=name, agent=to_dict(SMALL[name]))
        m = get(name)
        assert m.agent is cls and m.replay is PixelReplay and m.representation.kind == "pixels"
        assert m.agent_config is cls.config_class and issubclass(m.agent_config, SACConfig)
        agent = m.agent.from_config(OBS, 9, m.parse_agent(cfg.agent), cfg.loop_settings(), "cpu")
        assert isinstance(agent, Agent) and agent.n_actions == 9 and agent.batch_size == cfg.batch_size
        assert math.isclose(agent.target_entropy, 0.5 * math.log(9))
    assert CURLAgent(OBS, 3, SMALL["curl"]).input_shape == (11, 56, 56) and SACAEAgent(OBS, 3, SMALL["sac_ae"]).input_shape == OBS
    # the YAML form reaches every variant's section (the old flat ``sac:`` form too); bad values are refused with
    # the field's path
    old = {"sac": {"target_entropy_ratio": 0.3, "ae": {"latent_lambda": 1e-5}, "curl": {"crop": 60}}}
    ae = make_config(method="sac_ae", **old).agent
    assert ae["target_entropy_ratio"] == 0.3 and ae["ae"]["latent_lambda"] == 1e-5 and "curl" not in ae
    assert ae["ae"]["decoder_weight_lambda"] == 1e-7 and ae["cnn"] == to_dict(CNNConfig(features=50))  # defaults kept
    assert make_config(method="curl", **old).agent["curl"]["crop"] == 60
    new = from_dict(TrainConfig, {"method": "sac_ae", "agent": {"target_entropy_ratio": 0.3, "ae": {"latent_lambda": 1e-5}}})
    assert new.agent == ae
    with pytest.raises(ConfigError, match="target_entropy_ratio"):
        from_dict(TrainConfig, {"method": "curl", "agent": {"target_entropy_ratio": 1.5}})
    with pytest.raises(ConfigError, match="agent.curl.crop"):
        from_dict(TrainConfig, {"method": "curl", "agent": {"curl": {"crop": 4}}})
    with pytest.raises(ConfigError, match="agent.curl.crop"):
        make_config(method="curl", sac={"curl": {"crop": 4}})
    with pytest.raises(ConfigError, match="agent.ae"):  # the other variant's section is not this agent's
        from_dict(TrainConfig, {"method": "curl", "agent": {"ae": {"bits": 4}}})
    with pytest.raises(ValueError, match="crop 72 is larger"):
        CURLAgent(OBS, 3, CURLAgentConfig(curl=CURLConfig(crop=72)))


@pytest.mark.parametrize("method", list(AGENTS))
@pytest.mark.parametrize("n_actions", [3, 9])
def test_action_probabilities_are_a_distribution_over_the_actions_and_sampling_follows_them(method, n_actions):
    agent = _agent(method, n_actions)
    obs = _frames(5, 1)
    p = agent.probs(obs)
    assert p.shape == (5, n_actions) and (p >= 0).all() and np.allclose(p.sum(1), 1.0, atol=1e-5)
    greedy = agent.act(obs)
    assert greedy.dtype == np.int64 and np.array_equal(greedy, p.argmax(1))
    assert np.array_equal(agent.act(obs[0]), greedy[:1])  # a single frame is a batch of one
    rng = np.random.default_rng(0)
    draws = np.concatenate([agent.act(obs[:1], rng, step=10) for _ in range(3000)])
    assert draws.min() >= 0 and draws.max() < n_actions
    freq = np.bincount(draws, minlength=n_actions) / len(draws)
    assert np.abs(freq - p[0]).max() < 0.04, (freq, p[0])  # sampling draws from pi, not greedily
    assert agent.exploration(0) == pytest.approx(0.1)  # the temperature alpha


def test_decoder_mirrors_the_encoder_and_crops_are_the_frame_windows():
    for cnn, shape in ((CNNConfig(features=50), (11, 64, 64)), (CNNConfig(features=50), (11, 56, 56)),
                       (CNNConfig([8, 8, 8, 8], [3, 3, 3, 3], [2, 1, 1, 1], 20), (3, 64, 64)),
                       (CNNConfig([8, 8], [5, 4], [3, 2], 20), (2, 61, 47))):
        x = torch.zeros(2, *shape, dtype=torch.uint8)
        assert SACDecoder(shape, cnn)(SACEncoder(shape, cnn, True)(x)).shape == x.shape, (cnn, shape)
    x = torch.as_tensor(np.random.default_rng(0).integers(0, 256, (3, 2, 10, 10), dtype=np.uint8))
    oy, ox = np.array([0, 2, 4]), np.array([4, 1, 0])
    c = crop_at(x, 6, 0, oy, ox)
    assert c.dtype == torch.uint8 and c.shape == (3, 2, 6, 6)
    for i in range(3):
        assert torch.equal(c[i], x[i, :, oy[i]:oy[i] + 6, ox[i]:ox[i] + 6])
    assert torch.equal(crop_at(x, 6, 0), x[:, :, 2:8, 2:8])  # centre crop (acting)
    assert torch.equal(crop_at(x, 10, 2), x)  # pad 2 + centre crop back to 10 = the frame
    padded = crop_at(x, 10, 2, np.array([0, 0, 0]), np.array([0, 0, 0]))
    assert torch.equal(padded[:, :, 2:, 2:], x[:, :, :8, :8]) and torch.equal(padded[:, :, 0, 2:], x[:, :, 0, :8])
    crops = random_crop(x, 6, 0, np.random.default_rng(1))
    assert not all(torch.equal(crops[i], crops[0]) for i in range(3)) or not torch.equal(crops, crop_at(x, 6, 0))


@pytest.mark.parametrize("method", list(AGENTS))
def test_which_loss_trains_which_part(method):
    """The actor sees the encoder's features detached; the representation loss trains the encoder (and the
    decoder / W), not the actor or the critic heads; targets move only by Polyak averaging."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    agent = _agent(method)
    batch = _bandit_replay().sample(16, rng)
    obs, _ = agent.views(batch, rng)

    def snap():
        return {k: [p.detach().clone() for p in m.parameters()] for k, m in
                (("encoder", agent.encoder), ("actor", agent.actor), ("critic", agent.critic),
                 ("aux", nn.ModuleList(agent.aux.values())), ("target", agent.encoder_target))}

    def changed(before):
        return {k for k, ps in before.items() if not all(torch.equal(p, q) for p, q in zip(ps, snap()[k]))}

    before = snap()
    agent.actor_step(agent.encoder(obs).detach())
    assert changed(before) == {"actor"}
    before = snap()
    assert agent.aux_due(0)
    out = agent.aux_step(batch, obs, agent.encoder(obs), rng)
    assert changed(before) == {"encoder", "aux"} and out
    agent = _agent(method)  # fresh: its target encoder equals its encoder
    before = snap()
    tau = agent.sac.encoder_tau
    agent.learn(batch, rng)  # gradient step 0: critic, actor, targets, representation
    assert changed(before) == {"encoder", "actor", "critic", "aux", "target"}
    p0, t0, p1, t1 = before["encoder"][0], before["target"][0], agent.encoder.conv[0].weight, agent.encoder_target.conv[0].weight
    assert torch.equal(p0, t0) and 0 < (t1 - t0).norm() < 0.5 * (p1 - p0).norm()  # moved a tau-step towards it
    a, b = nn.Linear(3, 2), nn.Linear(3, 2)
    wa, wb = a.weight.detach().clone(), b.weight.detach().clone()
    soft_update(a, b, tau)
    assert torch.allclose(b.weight, wb + tau * (wa - wb)) and torch.equal(a.weight, wa)


# --------------------------------------------------------------------------------------
# learning on a fixed replay (deterministic, no SUMO)
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(120)
@pytest.mark.parametrize("method,aux", [("sac_ae", "rec_loss"), ("curl", "curl_loss")])
def test_losses_fall_it_learns_a_bandit_and_save_load_resume_are_exact(method, aux):
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    a = _agent(method)
    replay = _bandit_replay()
    conv0 = a.encoder.conv[0].weight.detach().clone()
    logs = [a.update(replay, rng) for _ in range(240)]
    assert not torch.equal(conv0, a.encoder.conv[0].weight)  # the encoder learns
    critic = [d["td_loss"] for d in logs]
    rep = [d[aux] for d in logs]
    assert np.mean(critic[-30:]) < 0.5 * np.mean(critic[:30]), (np.mean(critic[:30]), np.mean(critic[-30:]))
    assert np.mean(rep[-30:]) < 0.9 * np.mean(rep[:30]), (np.mean(rep[:30]), np.mean(rep[-30:]))
    assert sum("actor_loss" in d for d in logs) == 120  # actor and alpha every 2nd gradient step
    test = _frames(6, 7)
    assert (a.act(test) == 2).all(), a.probs(test)  # the paying arm, on frames never seen
    entropy = [d["entropy"] for d in logs if "entropy" in d]
    assert 0 < entropy[-1] < entropy[0] < math.log(3)  # from near uniform towards the target 0.5 log 3
    # save -> load: the same agent (probabilities, targets, alpha); resuming continues exactly as the original
    b = _agent(method)
    b.load_state_dict(_saved(a.state_dict()))
    assert np.array_equal(a.probs(test), b.probs(test)) and b.updates == a.updates == 240
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b)))
    pi = AGENTS[method].greedy_network(a.export(), 0, 3)  # what evaluation loads
    assert torch.allclose(pi(torch.as_tensor(test)), a.policy(torch.as_tensor(test)))
    for agent in (a, b):
        torch.manual_seed(1)
        r = np.random.default_rng(1)
        for _ in range(4):
            agent.update(replay, r)
    assert all(torch.equal(x, y) for x, y in zip(_params(a), _params(b)))  # optimiser states were restored too
    fresh = _agent(method)
    fresh.load_state_dict(_saved({**a.state_dict(), "critic_opt": _agent(method).critic_opt.state_dict()}))
    torch.manual_seed(1)
    fresh.update(replay, np.random.default_rng(1))
    torch.manual_seed(1)
    a.update(replay, np.random.default_rng(1))
    assert not all(torch.equal(x, y) for x, y in zip(_params(a), _params(fresh)))  # the check above can fail


@pytest.mark.timeout(120)
def test_alpha_is_in_the_env_reward_units_so_scaled_rewards_still_steer_the_policy():
    """The loop stores rewards x reward_scale; α is in unscaled units. The bandit pays 1 (env units) = 0.01 in the
    replay: with reward_scale 0.01 the agent's α is 0.001 and π learns the paying arm as on unscaled rewards;
    with α = 0.1 applied to the scaled rewards (reward_scale left at 1) π stays near uniform (softmax(0.01 / 0.1))."""
    probs = {}
    for scale in (0.01, 1.0):
        torch.manual_seed(0)
        rng = np.random.default_rng(0)
        a = _agent("sac_ae", reward_scale=scale)
        assert a.exploration(0) == pytest.approx(0.1) and float(a.alpha.detach()) == pytest.approx(0.1 * scale)
        replay = _bandit_replay(pay=0.01)
        logs = [a.update(replay, rng) for _ in range(240)]
        assert all(d["alpha"] == pytest.approx(a.exploration(0), rel=0.2) for d in logs if "alpha" in d)  # env units
        probs[scale] = a.probs(_frames(6, 7))
    assert (probs[0.01].argmax(1) == 2).all() and probs[0.01][:, 2].min() > 0.8, probs[0.01]
    assert probs[1.0].max() < 0.5, probs[1.0]  # the failure the scaling removes


# --------------------------------------------------------------------------------------
# the training loop and evaluation (real SUMO)
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(300)
@pytest.mark.parametrize("method", list(AGENTS))
def test_sac_methods_train_through_the_loop_resume_and_evaluation_loads_them(method, tmp_path):
    from evaluation.policies import BEHAVIOUR_SEED, LearnedPolicy, load_policy

    cfg = TrainConfig(scenario="intersection5", method=method, control="speed", total_steps=300, num_envs=1,
                      learning_starts=100, buffer_size=1000, batch_size=16, curriculum=[Stage(0, 0)],
                      episode_length_s=10.0, env=ENV, reward_scale=0.1, agent=to_dict(SMALL[method]), progress=False,
                      log_every=50, checkpoint_every=150, save_replay=True, seed=0, device="cpu")
    out = tmp_path / "run"
    part = train(cfg, out, _stop_at_step=150)
    assert part["steps"] < 300 and not (out / "policy.pt").exists() and part["gradient_steps"] >= 40
    summary = train(cfg, out)  # the same call resumes
    assert summary["steps"] >= 300 and summary["gradient_steps"] >= 190 and summary["updates"] == summary["gradient_steps"]
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["method"] == method and "log_alpha" in ck["agent"] and ck["agent"]["aux"]
    agent = AGENTS[method](OBS, 3, SMALL[method])
    agent.load_state_dict(ck["agent"])
    obs = _frames(6, 3)
    for path in (out / "policy.pt", out / "checkpoint.pt"):
        pi = load_policy(path, control="speed")
        assert isinstance(pi, LearnedPolicy) and pi.method == method and pi.n_actions == 3
        assert np.array_equal(pi.act(obs), agent.act(obs)) and pi.explain(obs[0]) is None
        pb = load_policy(path, control="speed", act="behaviour")  # samples the actor as training did
        pb.reset(5)
        assert np.array_equal(pb.act(obs), agent.act(obs, np.random.default_rng([5, BEHAVIOUR_SEED]), step=0))
    import csv

    rows = list(csv.DictReader((out / "train.csv").open()))
    learnt = [r for r in rows if int(r["step"]) > cfg.learning_starts]
    assert len(learnt) >= 3 and all(np.isfinite(float(r["td_loss"])) for r in learnt)
    assert all(0 < float(r["epsilon"]) < 10 for r in rows)  # the temperature alpha, logged as 'epsilon'
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(out / "tb"))
    ea.Reload()
    aux = {"sac_ae": "rec_loss", "curl": "curl_loss"}[method]
    tags = set(ea.Tags()["scalars"])
    for k in ("td_loss", "q_mean", "actor_loss", "entropy", "alpha", aux):  # every loss of the agent reaches TB
        assert f"train/{k}" in tags, sorted(tags)
    assert len(ea.Scalars("train/entropy")) >= 3
