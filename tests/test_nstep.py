"""n-step returns in the state replay (training/replay.py) and the DQN target (training/agents/dqn.py)."""
import numpy as np
import pytest
import torch

from sumo_bev.config import ConfigError
from training.agents.dqn import DQNAgent
from training.loop import TrainConfig
from training.replay import ReplayBuffer


def _feed(buf, rewards, env=0, terminated_last=True, truncated_last=False, offset=0.0):
    n = len(rewards)
    for k, r in enumerate(rewards):
        last = k == n - 1
        buf.add(np.array([[offset + k]], np.float32), np.array([k]), np.array([r], np.float32),
                np.array([[offset + k + 1]], np.float32), np.array([last and terminated_last]),
                env=np.array([env]), ended=np.array([last and (terminated_last or truncated_last)]))


def _rows(buf):
    d = {k: v[: buf.size] for k, v in buf.data.items()}
    return sorted(zip(d["state"][:, 0], d["reward"], d["next_state"][:, 0], d["terminated"], d["discount"]))


def test_n_step_rows_fold_rewards_and_shorten_at_the_episode_end():
    buf = ReplayBuffer(20, 1, n_step=3, gamma=0.5)
    _feed(buf, [1, 2, 3, 4, 5])
    rows = _rows(buf)
    assert [r[0] for r in rows] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([r[1] for r in rows], [1 + 1 + 0.75, 2 + 1.5 + 1, 3 + 2 + 1.25, 4 + 2.5, 5])
    assert [r[2] for r in rows] == [3, 4, 5, 5, 5]  # next state n decisions later, the final one near the end
    assert [bool(r[3]) for r in rows] == [False, False, True, True, True]
    np.testing.assert_allclose([r[4] for r in rows], [0.125, 0.125, 0.125, 0.25, 0.5])
    assert not buf.pending[0]


def test_truncated_ending_bootstraps_and_environments_do_not_mix():
    buf = ReplayBuffer(20, 1, n_step=2, gamma=0.5)
    for k in range(3):  # two envs interleaved, env 1 truncated
        for env, off in ((0, 0.0), (1, 100.0)):
            last = k == 2
            buf.add(np.array([[off + k]], np.float32), np.array([0]), np.array([1.0], np.float32),
                    np.array([[off + k + 1]], np.float32), np.array([last and env == 0]),
                    env=np.array([env]), ended=np.array([last]))
    rows = _rows(buf)
    by_state = {r[0]: r for r in rows}
    assert by_state[0][2] == 2 and by_state[100][2] == 102  # never chained across environments
    assert by_state[102][1] == 1.0 and by_state[102][4] == 0.5 and not by_state[102][3]  # truncated: bootstraps
    assert by_state[2][3]  # terminated
    assert len(rows) == 6


def test_one_step_buffer_is_unchanged_and_n_step_needs_env():
    buf = ReplayBuffer(5, 1)
    assert "discount" not in buf.data
    _feed(buf, [1, 2])
    assert buf.size == 2 and buf.data["reward"][1] == 2
    nb = ReplayBuffer(5, 1, n_step=2)
    with pytest.raises(ValueError, match="env="):
        nb.add(np.zeros((1, 1), np.float32), np.array([0]), np.array([1.0]), np.zeros((1, 1), np.float32), np.array([False]))
    with pytest.raises(ValueError, match="n_step"):
        ReplayBuffer(5, 1, n_step=0)


def test_dqn_target_uses_the_row_discount():
    def fresh():
        agent = DQNAgent(1, 2, hidden=(4,), gamma=0.9)
        for net in (agent.q, agent.target):
            for p in net.parameters():
                torch.nn.init.constant_(p, 0.0)
        torch.nn.init.constant_(agent.target.net[-1].bias, 1.0)  # online Q = 0, target Q = 1 everywhere
        return agent

    batch = {"state": np.zeros((2, 1), np.float32), "action": np.array([0, 0]), "reward": np.zeros(2, np.float32),
             "next_state": np.zeros((2, 1), np.float32), "terminated": np.array([False, False]),
             "discount": np.array([0.5, 0.0], np.float32)}
    # Huber in its quadratic zone: mean of 0.5 * (0 - target)^2 with targets 0.5 and 0
    assert fresh().learn(batch)["td_loss"] == pytest.approx(0.5 * 0.25 / 2)
    batch.pop("discount")  # one-step rows: gamma
    assert fresh().learn(batch)["td_loss"] == pytest.approx(0.5 * 0.81)


def test_config_refuses_n_step_on_a_pixel_replay():
    TrainConfig(method="ours", n_step=3).validate()
    with pytest.raises(ConfigError, match="n_step"):
        TrainConfig(method="dqn_cnn_e2e", n_step=3).validate()
    with pytest.raises(ConfigError, match="n_step"):
        TrainConfig(n_step=0).validate()
