"""Diagnostic: does the DQN learn intersection5 when the state also carries privileged features?

Trains the project's DQN (training/loop.py, unchanged loop and config) on s = (mu_z, h) of a
frozen VAE plus 7 features read from the simulation by the rule driver's own obstacle search
(sumo_bev/drivers.py): ego speed, gap to a red/yellow stop line and its flag, gap to and
speed of the vehicle ahead in the route corridor, gap to a predicted crossing conflict and
its flag. If this agent meets the bars where `ours` does not, the representation (not the
RL) is what is missing. Runs in-process (num_envs 1 only).

    python experiments/privileged_state.py --config training/configs/cpu_speed.yaml \
        --encoder runs/cpu/vae_bal_s0/rec_plan_pred/vae.pt --seed 0 --out runs/diag/priv/seed0
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from sumo_bev.drivers import RuleDriver
from training import methods
from training.agents.dqn import DQNAgent
from training.loop import train
from training.methods import Method
from training.replay import ReplayBuffer
from training.representations import FrozenVAE
from training.train import make_config

N_EXTRA = 7
FAR_M = 80.0


def features(driver: RuleDriver, env) -> np.ndarray:
    obs = driver.obstacles()
    f = np.array([env.ego.speed / 10.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0], np.float32)
    for gap, v, kind in obs:
        g = float(np.clip(gap, 0.0, FAR_M)) / FAR_M
        if kind.endswith("light"):
            f[1], f[2] = min(f[1], g), 1.0
        elif kind == "vehicle ahead" and g < f[3]:
            f[3], f[4] = g, v / 10.0
        elif kind == "crossing traffic":
            f[5], f[6] = min(f[5], g), 1.0
    return f


class Augmented:
    """A FrozenRepresentation's state + the privileged features (appended by the wrapper)."""

    def __init__(self, rep):
        self.rep = rep
        self.checkpoint, self.heads = rep.checkpoint, rep.heads

    @property
    def seconds(self):
        return self.rep.seconds

    @property
    def state_dim(self):
        return self.rep.state_dim + N_EXTRA

    @property
    def state_shape(self):
        return (self.state_dim,)


class PrivilegedObservation(gym.vector.VectorObservationWrapper):
    def __init__(self, envs, aug: Augmented):
        super().__init__(envs)
        if envs.num_envs != 1:
            raise SystemExit("privileged diagnostic: num_envs must be 1 (in-process env)")
        self.aug, self.driver, self.route = aug, RuleDriver(), None
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (aug.state_dim,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, 1)

    def observations(self, observations):
        env = self.env.envs[0].unwrapped
        if env.route is not self.route:  # a new episode
            self.driver.attach(env)
            self.route = env.route
        return np.concatenate([self.aug.rep(observations), features(self.driver, env)[None]], axis=1)


@dataclass(frozen=True)
class PrivilegedVAE(FrozenVAE):
    def build(self, cfg, device, method, obs_space=None):
        return Augmented(super().build(cfg, device, method, obs_space))

    def wrap(self, envs, rep):
        return PrivilegedObservation(envs, rep)


class PrivilegedPolicy:
    """Greedy evaluation of a trained ours_priv policy.pt with evaluation.evaluate.run_episode."""

    def __init__(self, policy_path):
        from sumo_bev.atomic import torch_load
        from training.latent_env import FrozenRepresentation

        meta = torch_load(policy_path, "policy checkpoint")  # checked against its sidecar
        self.rep = FrozenRepresentation(meta["encoder"], use_hazard=True)
        self.q = DQNAgent.greedy_network(meta, self.rep.state_dim + N_EXTRA, int(meta["n_actions"]))
        self.driver, self.env = RuleDriver(), None

    def reset(self, seed):
        self.env = None

    def attach(self, env):
        self.env = env
        self.driver.attach(env)

    def act(self, bev):
        import torch

        s = np.concatenate([self.rep(bev), features(self.driver, self.env)[None]], axis=1)
        with torch.no_grad():
            return self.q(torch.as_tensor(s)).argmax(1).numpy()


def evaluate_policy(policy_path, vehicles, episodes, seed_base, out_csv):
    import sumo_bev
    from evaluation.episodes import run_episode
    from sumo_bev.csvio import write_csv_atomic

    pol = PrivilegedPolicy(policy_path)
    env = sumo_bev.make(scenario="intersection5", vehicles=vehicles, aggressive=0.5, control="speed")
    rows = [run_episode(env, pol, seed_base + k, vehicles, 0.5) for k in range(episodes)]
    env.close()
    write_csv_atomic(out_csv, list(rows[0]), rows)
    for k in ("crash", "success", "red_light", "timeout"):
        print(k, np.mean([r[k] for r in rows]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--eval", help="policy.pt to evaluate greedily instead of training")
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed-base", type=int, default=1_200_000_000, help="validation seeds (not the tables' 2**30 set)")
    ap.add_argument("--config")
    ap.add_argument("--encoder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if a.eval:
        return evaluate_policy(a.eval, a.vehicles, a.episodes, a.seed_base, a.out)
    methods.METHODS["ours_priv"] = Method("ours_priv", PrivilegedVAE(("rec", "plan", "pred"), True), DQNAgent,
                                          ReplayBuffer, "ours + 7 privileged features (diagnostic)")
    cfg = make_config(a.config, method="ours_priv", encoder=a.encoder, seed=a.seed, total_steps=a.steps,
                      scenario="intersection5", aggressive=0.5)
    print(json.dumps(train(cfg, a.out), indent=1))


if __name__ == "__main__":
    main()
