"""The off-policy training loop shared by every method, with a curriculum over traffic density (paper §III-C, §IV-D, §V-A).

Reads top to bottom (CleanRL style): config -> method -> envs -> representation -> agent ->
replay -> loop (act, step, store, update, log, checkpoint). The loop knows no method: the
registry (training/methods.py, :data:`training.methods.METHODS`) gives each method's
representation, agent and replay, and the method's agent config parses the run's ``agent:``
section (:class:`TrainConfig` holds the loop's settings only; what an agent needs of them the
loop passes as :class:`training.agents.base.LoopSettings`).

* Observation: for the frozen-VAE methods ``s = (mu_z, h)`` from a frozen multi-head VAE
  (training/latent_env.py), encoded once per observation, batched over the vector envs; the
  replay stores states, not images. For ``dqn_cnn_e2e`` the uint8 BEV itself, into a pixel
  replay (each frame once, next observation by index; its size is checked against
  ``replay_memory_gb`` before anything runs) and a CNN that learns from the TD loss; ``sac_ae``
  and ``curl`` use the same pixel replay with a discrete-SAC agent (training/agents/sac.py;
  'epsilon' in the logs is then its temperature alpha); ``sac_ae_continuous`` and ``curl_continuous``
  with a continuous-SAC agent (training/agents/sac_continuous.py) on control 'accel', whose actions
  are float32 vectors (the replay stores them so; random actions before ``learning_starts`` are
  uniform in [-1, 1]).
* Curriculum: background vehicles rise through ``curriculum`` stages (default 0 -> 10 ->
  50 -> 100). ``curriculum_mode='steps'``: a stage lasts ``steps`` agent steps.
  ``'success'``: a stage ends once the success rate over the last ``success_window``
  episodes reaches ``success_threshold`` (and at least ``steps`` steps passed); the last
  stage never ends. A new stage applies from each env's next episode.
* Executor: the envs run in processes of this machine (``executor='local'``, training/vector.py) or in Ray
  actors, one env each (``'ray'``, training/ray_vector.py, on the cluster at ``ray_address``); the same
  vector interface, seeds and numbers. The replay ratio is ``train_every`` vector steps per gradient step
  (see its docstring), whatever the executor.
* Logs: TensorBoard and ``episodes.csv`` (per episode: reward, length, success, crash,
  red-light crossings, stage, vehicles, epsilon, and the episode seed that replays it), ``train.csv`` (TD loss, Q, epsilon,
  steps/s). Checkpoints (``checkpoint.pt``: networks, optimiser, counters, RNG states,
  curriculum; replay buffer in ``replay.npz`` when ``save_replay``; with ``keep_snapshots = N``
  the policies of the last N checkpoints in ``snapshots/``, for evaluation.select) are written
  atomically with a SHA-256 sidecar (sumo_bev.atomic.torch_save: NaN / inf refused, checked on load)
  every ``checkpoint_every`` decisions or ``checkpoint_every_s`` wall seconds; running the same command
  again resumes (new episodes start from the restored agent; SUMO's mid-episode state is not saved:
  the episodes in progress at the checkpoint get their ``episodes.csv`` rows on resume, ``interrupted = 1``).
  The output folder is checked before any work; a start that fails removes the folder it made; a full
  disk is a named OutputError saying from which checkpoint the same command resumes. ``policy.pt`` (training/policy_file.py) is written
  when the run reaches ``total_steps``. ``summary.json`` gives this start's
  seconds (``time_s``) and, over every start, ``starts`` and ``wall_s_all_starts`` (each
  earlier start counted up to its last checkpoint: the time of the steps that were kept).

The command line is training/train.py (``python -m training.train``).
"""
from __future__ import annotations

import dataclasses
import json
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from sumo_bev.atomic import (check_output_dir, output_error, remove, remove_if_empty, replacing,
                             torch_load, torch_save as save_atomic, write_text)
from sumo_bev.config import CONTROLS, ConfigError, checker, from_dict, to_dict, write_yaml
from sumo_bev.csvio import CSVLog, read_csv
from sumo_bev.distributed import EXECUTORS, check_executor

from . import methods
from .agents.base import Agent, LoopSettings
from .device import resolve_device
from .policy_file import policy_payload, write_policy
from .replay import ReplayBuffer
from .vector import WorkerDied, make_vector_env
from .vector_step import start_step


@dataclass
class Stage:
    vehicles: int
    """Background vehicles in this stage."""
    steps: int = 0
    """Agent steps of this stage ('steps' mode) / minimum steps ('success' mode); 0 on the last stage = until the end."""
    mix: list[int] = field(default_factory=list)
    """If not empty: each episode of this stage draws its vehicle count from this list (the episode seed
    decides; ``traffic.vehicles_mix``), e.g. [10, 50, 100] as a last stage so that the agent keeps
    seeing the free road; `vehicles` is then only the stage's label."""


@dataclass
class TrainConfig:
    """Settings of a training run: the loop's, and the agent's as the ``agent:`` mapping (defaults: the paper's
    agent, sized for this CPU)."""

    scenario: str = "intersection5"
    """Scenario name or YAML path."""
    method: str = methods.DEFAULT_METHOD
    """A method of the registry (training/methods.py: ours, its ablations, dqn_cnn_e2e, sac_ae, curl, ...)."""
    encoder: str = ""
    """VAE checkpoint of a frozen-VAE method; empty = {vae_dir}/{heads}/vae.pt for the method's heads
    (e.g. runs/vae/rec_plan_pred/vae.pt). Not used by the pixel methods."""
    vae_dir: str = "runs/vae"
    """Folder of the VAEs by head set (see ``encoder``)."""
    control: str = "full"
    """'full' (9 actions, the paper's learning curves), 'speed' (3 actions + route tracker, the paper's tables) or
    'accel' (one continuous longitudinal command in [-1, 1] + route tracker: the continuous methods
    sac_ae_continuous and curl_continuous, and only they)."""
    aggressive: float = 0.2
    """Share of aggressive background drivers."""
    hazard_scale: float | None = None
    """Hazard scale; None = 1/(H*W) (per-pixel mean of eq. 9), 1.0 = the paper's raw sum."""
    affordances: list[str] = field(default_factory=lambda: ["free", "trail", "stop", "speed"])
    """The BEV readings a method with affordances (ours_aff, dqn_rec_aff) appends, in this order
    (training/affordances.py): free / trail / stop distances and the ego's speed. A policy saved
    without this field used ["free", "trail", "stop"]."""
    total_steps: int = 100_000
    """Agent steps = decisions (env steps summed over the vector envs); at decision_s 0.5 s, 100 k is 50 k simulated seconds."""
    num_envs: int = 2
    """Parallel environments (one SUMO process or Ray actor each; 1 = in-process under executor 'local'). Every
    vector step gives one decision per env, so num_envs decisions; the replay ratio (see ``train_every``) is counted
    per vector step and is the same under executor 'local' and 'ray' for the same num_envs."""
    executor: str = "local"
    """Where the envs run: 'local' (processes of this machine, gymnasium's AsyncVectorEnv; imports no Ray) or
    'ray' (one Ray actor per env, training/ray_vector.py: on the cluster at ``ray_address``, else Ray started here
    with num_envs + 1 CPUs). The same seeds give the same episodes and weights under both; may change on resume."""
    ray_address: str = ""
    """Ray cluster to join with executor 'ray' (``ray start --head``'s address, e.g. 10.0.0.1:6379, or 'auto');
    empty = start Ray on this machine. May change on resume."""
    ray_encode: bool = False
    """With executor 'ray' and a frozen-VAE method: each actor encodes its own BEV with the frozen encoder (one CPU
    thread, batch 1), so only the state travels and the encoder's cost spreads over the nodes; the VAE must then
    be at the same absolute path on every node. The states equal the trainer's batched encoding to float rounding,
    not bit for bit: such a run is not value-for-value the local one. May change on resume."""
    seed: int = 0
    """Seed of the networks, the exploration and the episode seeds."""
    agent: dict = field(default_factory=dict)
    """The agent's hyper-parameters, parsed and checked by the method's agent config (``Method.agent_config``:
    training/agents/dqn.py DQNAgentConfig -- lr, hidden, double_dqn, target_update, eps_* --, pixel_dqn.py adds
    ``cnn``, sac_ae.py / curl.py the discrete-SAC settings and their ``ae`` / ``curl`` section); a field left
    out keeps its default, and the resolved mapping is what config.yaml records. Old configs with these keys
    flat beside the loop's load through :func:`training.methods.upgrade_config`."""
    gamma: float = 0.97
    """Discount per decision (env step, decision_s = 0.5 s by default): 0.97 is a horizon of about
    33 decisions = 16 s. The paper's 0.99 at 10 Hz is 10 s."""
    n_step: int = 1
    """Decisions per TD target (n-step returns, frozen-VAE methods): 1 = one-step DQN (the paper)."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this before they enter the replay buffer (logs show unscaled returns).
    With the Huber TD loss a TD error above 1 gives a constant gradient, so at the env's scale (crash
    -300, red -150) the rare crash targets were fitted like a median and ignored: greedy Q-values
    stayed at +10..+60 one second before a crash (measured). 0.01 puts a crash at -3."""
    buffer_size: int = 100_000
    """Replay capacity: transitions (frozen-VAE methods) or frames (pixel methods: 45 070 B each at 11x64x64)."""
    replay_memory_gb: float = 8.0
    """Upper bound on the replay's memory (GiB); a buffer_size that needs more is refused before the run starts."""
    batch_size: int = 64
    """Transitions per gradient step."""
    learning_starts: int = 2_000
    """Agent steps of random-policy data before learning."""
    train_every: int = 1
    """Vector steps between gradient updates. The replay ratio: from the vector step at which learning_starts
    decisions are collected (and the replay holds batch_size), every vector step is an update opportunity and every
    train_every-th one is one gradient step on batch_size transitions. A vector step is num_envs decisions (agent
    steps), less the envs that only reset after an ending (NEXT_STEP autoreset), so the ratio is
    1 / (train_every x num_envs) gradient steps per decision (slightly more, by those reset steps); 1 = one update
    per num_envs decisions, SB3's default is 4. It does not depend on the executor (local or ray). With 0.5 s
    decisions an agent step costs ~5 SUMO steps, so updates are cheap beside the simulation."""
    curriculum: list[Stage] = field(default_factory=lambda: [Stage(0, 5_000), Stage(10, 15_000), Stage(50, 25_000), Stage(100, 0)])
    """Traffic stages (see the module docstring)."""
    curriculum_mode: str = "steps"
    """'steps' or 'success' (see module docstring)."""
    success_threshold: float = 0.5
    """Success rate that ends a stage in 'success' mode."""
    success_window: int = 20
    """Episodes the success rate is taken over in 'success' mode."""
    episode_length_s: float | None = None
    """Override of the scenario's episode length (seconds)."""
    env: dict = field(default_factory=dict)
    """Extra EnvConfig overrides, e.g. {'sim': {'warmup_s': 10}}."""
    device: str = "auto"
    """Device of the encoder and the agent's networks: auto | cpu | cuda."""
    checkpoint_every: int = 10_000
    """Agent steps between checkpoints."""
    checkpoint_every_s: float = 300.0
    """Also checkpoint when this many wall seconds passed since the last checkpoint (or the start), so a run killed
    early loses minutes, not ``checkpoint_every`` decisions; 0 = by steps only."""
    save_replay: bool = False
    """Also snapshot the replay buffer with each checkpoint (replay.npz)."""
    keep_snapshots: int = 5
    """Also keep the greedy network of the last N checkpoints of every checkpoint_every decisions (and of the end; not
    the wall-time ones) as snapshots/step_NNNNNNNNN.pt (policy.pt's format), to
    choose the policy among them on validation seeds afterwards (python -m evaluation.select; the pipeline does it
    for every table agent); 0 = keep none."""
    log_every: int = 1_000
    """Agent steps between train.csv rows."""
    progress: bool = True
    """Show a tqdm progress bar."""
    overlap: bool = True
    """Train while the envs simulate: each vector step is started (actions sent to the env processes or Ray actors),
    the learner takes its gradient step meanwhile, then the step's transitions are collected and stored. The update
    of a vector step then samples the replay as it was before that step (one vector step later than with False, the
    order of runs made before this option); the replay ratio is the same. An in-process env (num_envs 1, executor
    'local') cannot step during the update, but the order is the same, so the numbers do not depend on where the
    envs run."""
    torch_threads: int = 0
    """torch CPU threads in the trainer; 0 = 1. More threads spin-wait in OpenMP whenever another process holds a core:
    measured 6 vs 50+ steps/s beside SUMO worker processes on 2 cores, and, with one in-process env beside one other
    busy process, 1.5-2.8 against 69 decisions/s (2026-12-18). Set it above 1 on a machine with cores to spare
    (e.g. a GPU box that runs nothing else)."""

    def validate(self, where=""):
        from .affordances import names_problem

        known = methods.METHODS
        need = checker(where)
        need(self.method in known, "method", f"unknown method {self.method!r}: choose one of {', '.join(known)}")
        need(self.replay_memory_gb > 0, "replay_memory_gb", "must be > 0")
        need(self.control in CONTROLS, "control", f"must be one of {', '.join(CONTROLS)}, got {self.control!r}")
        m = known[self.method]
        need(self.control in m.controls, "control",
             f"method {self.method!r} acts in control {' or '.join(repr(c) for c in m.controls)}, got {self.control!r}"
             + (" (a continuous-action agent)" if m.continuous else
                " (a discrete-action agent: the continuous variants take 'accel')" if self.control == "accel" else ""))
        need(self.total_steps > 0 and self.num_envs >= 1, "total_steps/num_envs", "must be positive")
        need(isinstance(self.keep_snapshots, int) and self.keep_snapshots >= 0, "keep_snapshots", "must be an integer >= 0")
        need(0 < self.gamma <= 1, "gamma", "must be in (0, 1]")
        need(0 < self.reward_scale < 1e6 and self.reward_scale == self.reward_scale, "reward_scale", "must be a positive number")
        need(self.buffer_size >= self.batch_size > 0, "buffer_size", "must be >= batch_size > 0")
        need(len(self.curriculum) >= 1 and all(s.vehicles >= 0 and s.steps >= 0 and all(v >= 0 for v in s.mix)
                                               for s in self.curriculum), "curriculum",
             "needs stages with vehicles >= 0, steps >= 0 and mix counts >= 0")
        need(self.curriculum_mode in ("steps", "success"), "curriculum_mode", "must be 'steps' or 'success'")
        need(self.n_step >= 1, "n_step", f"must be >= 1, got {self.n_step}")
        need(self.n_step == 1 or issubclass(known[self.method].replay, ReplayBuffer), "n_step",
             f"n-step returns need a state replay; method {self.method!r} uses {known[self.method].replay.__name__}")
        need(self.train_every >= 1, "train_every", "must be >= 1")
        need(self.executor in EXECUTORS, "executor", f"must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        need(not self.ray_encode or (self.executor == "ray" and known[self.method].representation.kind == "frozen_vae"),
             "ray_encode", f"needs executor 'ray' and a frozen-VAE method (got executor {self.executor!r}, "
                           f"method {self.method!r})")
        problem = names_problem(self.affordances)
        need(problem is None, "affordances", problem)
        # the agent's section: parsed by the method's agent config, kept resolved (every field, defaults filled in)
        self.agent = to_dict(known[self.method].parse_agent(self.agent, f"{where}.agent" if where else "agent"))

    def loop_settings(self) -> LoopSettings:
        """What the loop tells the agent of this run."""
        return LoopSettings(gamma=self.gamma, batch_size=self.batch_size, train_every=self.train_every,
                            reward_scale=self.reward_scale, total_steps=self.total_steps, num_envs=self.num_envs)


class Curriculum:
    """Stage bookkeeping; ``update`` returns the vehicle count when the stage changes."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.stage = 0
        self.stage_start = 0
        self.recent: list[bool] = []

    @property
    def vehicles(self) -> int:
        return self.cfg.curriculum[self.stage].vehicles

    def traffic(self) -> dict:
        """set_traffic keywords of the current stage."""
        st = self.cfg.curriculum[self.stage]
        return {"vehicles": st.vehicles, "vehicles_mix": list(st.mix)}

    def update(self, step: int, successes: list[bool]) -> int | None:
        self.recent = (self.recent + list(successes))[-self.cfg.success_window:]
        st = self.cfg.curriculum[self.stage]
        if self.stage == len(self.cfg.curriculum) - 1:
            return None
        done = step - self.stage_start >= st.steps
        if self.cfg.curriculum_mode == "success":
            rate = np.mean(self.recent) if len(self.recent) >= self.cfg.success_window else 0.0
            done = done and rate >= self.cfg.success_threshold
        if done:
            self.stage += 1
            self.stage_start = step
            self.recent = []
            return self.vehicles
        return None

    def state_dict(self):
        return {"stage": self.stage, "stage_start": self.stage_start, "recent": list(map(bool, self.recent))}

    def load_state_dict(self, st):
        self.stage, self.stage_start, self.recent = int(st["stage"]), int(st["stage_start"]), list(st["recent"])


def random_actions(rng: np.random.Generator, n: int, n_actions: int, action_dim: int) -> np.ndarray:
    """The actions before learning_starts: uniform indices in [0, n_actions) (n,), or, for a continuous action
    (``action_dim`` > 0), uniform commands in [-1, 1] (n, action_dim) float32."""
    if action_dim:
        return rng.uniform(-1.0, 1.0, (n, action_dim)).astype(np.float32)
    return rng.integers(0, n_actions, n)


def env_kwargs(cfg: TrainConfig, vehicles: int) -> dict:
    """sumo_bev.make keywords of a run's env at ``vehicles`` background vehicles."""
    kw = dict(cfg.env)
    if cfg.episode_length_s is not None:
        kw["sim"] = {**kw.get("sim", {}), "episode_length_s": cfg.episode_length_s}
    return dict(scenario=cfg.scenario, vehicles=vehicles, aggressive=cfg.aggressive, control=cfg.control, **kw)


def episode_value(info: dict, key: str, i: int, default):
    """int(info[key][i]) of env i's episode that just ended (e.g. ``episode_vehicles``: its background vehicle count;
    ``episode_seed``: its seed, which replays it with env.reset(seed=...)); ``default`` if the env does not say."""
    v = info.get(key)
    return default if v is None or v[i] is None else int(v[i])


EPISODE_COLUMNS = ["step", "episode", "env", "reward", "length", "length_s", "success", "crash", "off_road", "timeout",
                   "red_lights", "stage", "vehicles", "epsilon", "seed", "interrupted"]
TRAIN_COLUMNS = ["step", "td_loss", "q_mean", "epsilon", "stage", "vehicles", "steps_per_s", "episodes"]


RESUMABLE_CHANGES = ("total_steps", "device", "progress", "log_every", "checkpoint_every", "checkpoint_every_s",
                     "torch_threads", "keep_snapshots", "executor", "ray_address", "ray_encode", "overlap")
"""Fields that may differ between a checkpoint's config and the run that resumes it."""


def changed_settings(saved: TrainConfig, cfg: TrainConfig) -> list[str]:
    """The fields (``agent.<field>`` inside the agent's section) in which ``cfg`` differs from the config a
    checkpoint was started with, besides :data:`RESUMABLE_CHANGES`."""
    old, new = to_dict(saved), to_dict(cfg)
    diff = [k for k, v in old.items() if k not in RESUMABLE_CHANGES and k != "agent" and new[k] != v]
    keys = dict.fromkeys([*old["agent"], *new["agent"]])
    return diff + [f"agent.{k}" for k in keys if old["agent"].get(k) != new["agent"].get(k)]


def train(cfg: TrainConfig, out_dir, resume: bool | None = None, _stop_at_step: int | None = None,
          instrument=None) -> dict:
    """Train; returns a summary (with seconds spent per part of the loop in 'time_s').

    resume None = continue OUT/checkpoint.pt if it exists. instrument(vector_env) is called once
    after the envs exist (the benchmark uses it to time SUMO and the raster inside them).
    """
    method = methods.get(cfg.method)
    agent_cfg = method.parse_agent(cfg.agent)
    cfg = dataclasses.replace(cfg, agent=to_dict(agent_cfg))  # resolved: what config.yaml and policy.pt record
    out = Path(out_dir)
    ck_path = out / "checkpoint.pt"
    if resume is True and not ck_path.is_file():
        raise FileNotFoundError(f"--resume given but {ck_path} does not exist")
    created = check_output_dir(out, "run")  # before any work; a start that fails removes the folder it made
    try:
        return _train(cfg, out, ck_path, resume, _stop_at_step, instrument, method, agent_cfg)
    except BaseException:
        if created:
            remove_if_empty(out)
        raise


CHECKPOINT_FIX = ("move it away (with its .sha256) to start the run again from step 0, or put back a good copy of it "
                  "and run the same command to resume")


def _train(cfg, out, ck_path, resume, _stop_at_step, instrument, method, agent_cfg) -> dict:
    from torch.utils.tensorboard import SummaryWriter

    ck = torch_load(ck_path, "training checkpoint", fix=CHECKPOINT_FIX) if (resume is not False and ck_path.is_file()) else None
    if ck is not None:
        diff = changed_settings(from_dict(TrainConfig, methods.upgrade_config(ck["config"])), cfg)
        if diff:
            raise ConfigError(f"{ck_path}: the run was started with other settings (fields: {', '.join(diff)}); "
                              f"use another --out or the same settings")

    # seeding
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    device = resolve_device(cfg.device)
    torch.set_num_threads(cfg.torch_threads or 1)

    # method: representation (fails early on a missing or mismatched encoder), agent, replay
    method.representation.check(cfg, cfg.method)
    curriculum = Curriculum(cfg)
    check_executor(cfg.executor, "executor")
    encode = None
    if cfg.ray_encode:  # the actors encode (TrainConfig.ray_encode): the frozen VAE's load() arguments
        if cfg.executor != "ray" or method.representation.kind != "frozen_vae":
            raise ConfigError("ray_encode: needs executor 'ray' and a frozen-VAE method")
        encode = {"method": cfg.method, "path": str(method.representation.encoder_path(cfg).resolve()),
                  "hazard_scale": cfg.hazard_scale, "env": dict(cfg.env), "affordances": list(cfg.affordances)}
    base_envs = make_vector_env(env_kwargs(cfg, cfg.curriculum[0].vehicles), cfg.num_envs, cfg.executor,
                                cfg.ray_address, encode)  # 'ray': holds the Ray session until base_envs.close()
    space = base_envs.single_action_space  # Discrete (an action index) or, for control 'accel', Box (a vector)
    action_dim = int(np.prod(space.shape)) if isinstance(space, gym.spaces.Box) else 0
    n_actions = 0 if action_dim else int(space.n)
    try:
        rep = method.representation.build(cfg, device, cfg.method, base_envs.single_observation_space)
        replay_bytes = method.replay_bytes(rep, cfg, action_dim)
        if replay_bytes > cfg.replay_memory_gb * 2**30:
            raise ConfigError(f"buffer_size: a {method.replay.__name__} of {cfg.buffer_size} needs "
                              f"{replay_bytes / 2**30:.2f} GiB, above replay_memory_gb={cfg.replay_memory_gb}: "
                              f"lower buffer_size or raise replay_memory_gb")
    except BaseException:
        base_envs.close()
        raise
    print(f"[train] {cfg.method}: replay {method.replay.__name__} of {cfg.buffer_size} needs {replay_bytes / 2**30:.3f} GiB "
          f"(limit replay_memory_gb={cfg.replay_memory_gb})", file=sys.stderr, flush=True)
    envs = base_envs if getattr(base_envs, "encodes", False) else method.representation.wrap(base_envs, rep)
    agent: Agent = method.make_agent(rep, action_dim or n_actions, agent_cfg, cfg.loop_settings(), device)
    buffer = method.make_replay(rep, cfg, action_dim)
    try:
        write_yaml(cfg, out / "config.yaml")
    except OSError as e:
        base_envs.close()
        raise output_error(e, out / "config.yaml") from None
    step, episodes = 0, 0
    wall_before, starts = 0.0, 1  # wall seconds of the earlier starts (to their last checkpoint), starts so far
    if ck is not None:
        wall_before, starts = float(ck.get("wall_s", 0.0)), int(ck.get("starts", 1)) + 1  # older checkpoints: 0, 1
        agent.load_state_dict({"updates": ck["updates"], **ck["agent"]})  # older checkpoints kept the count outside
        curriculum.load_state_dict(ck["curriculum"])
        step, episodes = int(ck["step"]), int(ck["episodes"])
        print(f"[train] resuming {ck_path} at step {step} of {cfg.total_steps} ({episodes} episodes, start {starts})",
              file=sys.stderr, flush=True)
        rng = np.random.default_rng()
        rng.bit_generator.state = json.loads(ck["rng"])
        torch.set_rng_state(ck["torch_rng"])
        rp = out / "replay.npz"
        if cfg.save_replay and rp.is_file():
            with np.load(rp, allow_pickle=False) as z:
                buffer.load_state_dict({k: z[k] for k in z.files})
    else:
        print(f"[train] no checkpoint in {out}: starting from step 0 (a checkpoint every {cfg.checkpoint_every} "
              f"decisions" + (f" or {cfg.checkpoint_every_s:g} s" if cfg.checkpoint_every_s > 0 else "") + ")",
              file=sys.stderr, flush=True)
    ep_log = CSVLog(out / "episodes.csv", EPISODE_COLUMNS, step if ck is not None else None)
    tr_log = CSVLog(out / "train.csv", TRAIN_COLUMNS, step if ck is not None else None)
    if ck is not None and ck.get("in_progress"):
        # the episodes in progress at the checkpoint end here (SUMO's mid-episode state is not saved): each gets its
        # row, marked interrupted (curves and reports leave such rows out); a second resume from the same
        # checkpoint finds them logged already
        logged = {r.get("episode") for r in read_csv(out / "episodes.csv")}
        for e in ck["in_progress"]:
            if str(episodes) not in logged:
                ep_log.write({**e, "step": step, "episode": episodes, "success": 0, "crash": 0, "off_road": 0,
                              "timeout": 0, "interrupted": 1})
            episodes += 1
        print(f"[train] {len(ck['in_progress'])} episode(s) in progress at the checkpoint logged as interrupted",
              file=sys.stderr, flush=True)
    tb = SummaryWriter(str(out / "tb"))
    if curriculum.stage != 0 or cfg.curriculum[0].mix:
        base_envs.call("set_traffic", **curriculum.traffic())
    if instrument is not None:
        instrument(base_envs)
    times = {"act": 0.0, "env_and_encode": 0.0, "store": 0.0, "update": 0.0}
    clock = time.perf_counter

    last_ck = {"step": step if ck is not None else None, "time": time.time()}

    def resume_hint() -> str:
        return ("run the same command again: it resumes from the checkpoint of step " + str(last_ck["step"])
                if last_ck["step"] is not None else "run the same command again (no checkpoint yet: it starts from 0)")

    def in_progress() -> list[dict]:
        """episodes.csv rows (so far) of the episodes running at a checkpoint, logged on resume."""
        eps = round(float(agent.exploration(step)), 4)
        return [{"env": int(i), "reward": round(float(ep_reward[i]), 3), "length": int(ep_len[i]),
                 "length_s": round(float(prev_time[i]), 2), "stage": int(curriculum.stage),
                 "vehicles": int(curriculum.vehicles), "epsilon": eps,
                 "seed": "" if seeds_of(i) is None else int(seeds_of(i))}
                for i in range(cfg.num_envs) if ep_len[i] > 0]

    def seeds_of(i):
        s = getattr(base_envs, "seeds", None)
        return s[i] if s is not None and i < len(s) else None

    def checkpoint(snapshot: bool = False):
        """checkpoint.pt (+ replay.npz); with ``snapshot`` (the checkpoints of every checkpoint_every decisions and the
        last one, not the wall-time ones: snapshots are spaced in decisions alike for every method) also a snapshot."""
        save_atomic({"in_progress": in_progress(), "agent": agent.state_dict(), "curriculum": curriculum.state_dict(), "step": step,
                     "episodes": episodes, "updates": agent.updates, "config": to_dict(cfg),
                     "rng": json.dumps(rng.bit_generator.state), "torch_rng": torch.get_rng_state(),
                     **method.representation.policy_fields(rep), "method": cfg.method,
                     "n_actions": n_actions, "action_dim": action_dim, "control": cfg.control,
                     "hidden": list(agent_cfg.hidden),
                     "wall_s": wall_before + time.time() - t0, "starts": starts}, ck_path, "training checkpoint",
                    resume_hint())
        last_ck.update(step=step, time=time.time())
        if cfg.save_replay:
            try:
                with replacing(out / "replay.npz") as tmp:
                    np.savez(tmp, **{k: np.asarray(v) for k, v in buffer.state_dict().items()})
            except OSError as e:
                raise output_error(e, out / "replay.npz", resume=resume_hint()) from None
        if cfg.keep_snapshots and snapshot:
            write_policy(policy(), out / "snapshots" / f"step_{step:09d}.pt")
            for stale in sorted((out / "snapshots").glob("step_*.pt"))[:-cfg.keep_snapshots]:
                remove(stale)

    def policy() -> dict:
        """policy.pt's payload: what evaluation needs to act greedily (training/policy_file.py)."""
        return policy_payload(agent.export(), to_dict(cfg), method.representation.policy_fields(rep), n_actions,
                              cfg.method, cfg.control, step, action_dim)

    def learn() -> bool:
        """Whether this vector step takes a gradient step: past learning_starts with a batch in the replay (the
        agent's own update / target schedule decides the rest; each loss keeps its latest value, e.g. SAC's actor
        and alpha losses come every 2nd gradient step)."""
        return step >= cfg.learning_starts and buffer.size >= cfg.batch_size

    # the loop
    obs, _ = envs.reset(seed=int(rng.integers(0, 2**30)))
    n = cfg.num_envs
    prev_done = np.zeros(n, bool)
    ep_reward, ep_len = np.zeros(n), np.zeros(n, int)
    prev_time, sim_s = np.zeros(n), 0.0  # simulated seconds driven in this process (throughput)
    last = {"td_loss": float("nan"), "q_mean": float("nan")}
    t0, step0 = time.time(), step
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.total_steps, initial=step, unit="step", desc=f"train {cfg.method}", dynamic_ncols=True)
    next_ck = (step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    next_log = (step // cfg.log_every + 1) * cfg.log_every
    stop = min(cfg.total_steps, _stop_at_step or cfg.total_steps)
    try:
        while step < stop:
            c0 = clock()
            eps = agent.exploration(step)
            actions = agent.act(obs, rng, step) if step >= cfg.learning_starts else random_actions(rng, n, n_actions,
                                                                                                   action_dim)
            c1 = clock()
            wait = start_step(envs, actions)
            t_update = 0.0
            if cfg.overlap and learn():  # while the envs simulate (TrainConfig.overlap)
                last.update(agent.update(buffer, rng) or {})
                t_update = clock() - c1
            next_obs, reward, term, trunc, info = wait()
            c2 = clock()
            valid = ~prev_done  # NEXT_STEP autoreset: the step after an ending only resets that env
            if valid.any():
                buffer.add(obs[valid], actions[valid], reward[valid] * cfg.reward_scale, next_obs[valid], term[valid],
                           env=np.nonzero(valid)[0], ended=(term | trunc)[valid])
                agent.observe(next_obs[valid])  # e.g. the Q-network's input standardisation
            done = (term | trunc) & valid
            t_now = np.asarray(info.get("time_s", np.zeros(n)), dtype=np.float64)
            sim_s += float(np.sum((t_now - prev_time)[valid]))
            prev_time = np.where(valid, t_now, 0.0)
            ep_reward[valid] += reward[valid]
            ep_len[valid] += 1
            step += int(valid.sum())
            successes = []
            for i in np.nonzero(done)[0]:
                ev = info.get("events", {})
                stats = info.get("episode_stats", {})
                success = bool(ev.get("goal_reached", np.zeros(n, bool))[i])
                row = {"step": step, "episode": episodes, "env": int(i), "reward": round(float(ep_reward[i]), 3),
                       "length": int(ep_len[i]), "length_s": round(float(info["time_s"][i]), 2), "success": int(success),
                       "crash": int(bool(ev.get("collision", np.zeros(n))[i])),
                       "off_road": int(bool(ev.get("off_road", np.zeros(n))[i])), "timeout": int(bool(trunc[i] and not term[i])),
                       "red_lights": int(stats.get("red_lights", np.zeros(n, int))[i]), "stage": curriculum.stage,
                       "vehicles": episode_value(info, "episode_vehicles", i, int(curriculum.vehicles)),
                       "epsilon": round(eps, 4), "seed": episode_value(info, "episode_seed", i, "")}
                ep_log.write(row)
                for k in ("reward", "length", "success", "crash", "red_lights"):
                    tb.add_scalar(f"episode/{k}", row[k], step)
                successes.append(success)
                episodes += 1
                ep_reward[i], ep_len[i] = 0.0, 0
            changed = curriculum.update(step, successes)
            if changed is not None:
                base_envs.call("set_traffic", **curriculum.traffic())
                tb.add_scalar("curriculum/vehicles", changed, step)
            prev_done = term | trunc
            obs = next_obs
            c3 = clock()
            if not cfg.overlap and learn():
                last.update(agent.update(buffer, rng) or {})
            c4 = clock()
            times["act"] += c1 - c0
            times["env_and_encode"] += c2 - c1 - t_update
            times["store"] += c3 - c2
            times["update"] += c4 - c3 + t_update
            if bar is not None:
                bar.update(int(valid.sum()))
            if step >= next_log:
                sps = (step - step0) / max(time.time() - t0, 1e-9)
                row = {"step": step, **{k: round(v, 5) for k, v in last.items()}, "epsilon": round(eps, 4),
                       "stage": curriculum.stage, "vehicles": curriculum.vehicles, "steps_per_s": round(sps, 1),
                       "episodes": episodes}
                tr_log.write(row)
                for k in ("epsilon", "steps_per_s"):
                    tb.add_scalar(f"train/{k}", row[k], step)
                for k, v in last.items():  # td_loss, q_mean and the agent's other losses (SAC: actor, alpha, entropy, rec/curl)
                    tb.add_scalar(f"train/{k}", v, step)
                next_log += cfg.log_every
            if step >= next_ck or (cfg.checkpoint_every_s > 0 and time.time() - last_ck["time"] >= cfg.checkpoint_every_s):
                checkpoint(snapshot=step >= next_ck)
                while next_ck <= step:
                    next_ck += cfg.checkpoint_every
    except WorkerDied as e:  # keep what was learnt: the same command resumes from here
        checkpoint()
        raise WorkerDied(f"{e}; checkpoint saved at step {step} in {ck_path}: run the same command to resume") from None
    except BaseException as e:  # an error or Ctrl-C: no env process / Ray actor left behind (WorkerDied closed them)
        envs.close()
        err = output_error(e, getattr(e, "filename", None) or out, resume=resume_hint())
        if err is not e:
            raise err from None
        raise
    finally:
        if bar is not None:
            bar.close()
        tb.close()
    loop_s = time.time() - t0  # the loop's wall time: steps_per_s leaves out the last checkpoint and closing the envs
    try:
        checkpoint(snapshot=step >= cfg.total_steps)
        if step >= cfg.total_steps:
            write_policy(policy(), out / "policy.pt")
    except BaseException:
        envs.close()
        raise
    envs.close()
    times["encode"] = rep.seconds
    times["env"] = times["env_and_encode"] - rep.seconds
    times["total"] = time.time() - t0
    times["loop"] = loop_s
    summary = {"steps": step, "episodes": episodes, "updates": agent.updates,
               "gradient_steps": agent.gradient_steps, "stage": curriculum.stage,
               "steps_per_s": (step - step0) / max(loop_s, 1e-9),
               "sim_s_per_s": sim_s / max(loop_s, 1e-9), "out": str(out), "time_s": times,
               "starts": starts, "wall_s_all_starts": wall_before + times["total"]}
    try:
        write_text(out / "summary.json", json.dumps(summary, indent=1))
    except OSError as e:
        raise output_error(e, out / "summary.json") from None
    return summary
