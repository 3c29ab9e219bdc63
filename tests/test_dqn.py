"""Closed-loop DQN: learning on a trivial setting, curriculum, resume after kill, bad input (real SUMO + torch)."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from sumo_bev.config import ConfigError, write_yaml
from training.agents.dqn import DQNAgent
from training.latent_env import FrozenRepresentation, hazard
from training.loop import Stage, TrainConfig, train
from training.replay import ReplayBuffer
from training.train import make_config
from training.vae.checkpoint import write_untrained_checkpoint

ENV = {"sim": {"warmup_s": 2.0, "lateral_resolution": 0.0, "random_signal_offset": False}, "decision_s": 0.1}  # trainer mechanics at 10 Hz; the light stays green for the first 14 s


@pytest.fixture(scope="module")
def encoders(tmp_path_factory):
    d = tmp_path_factory.mktemp("vae")
    for heads in (("rec", "plan", "pred"), ("rec",)):
        write_untrained_checkpoint(d / "_".join(heads) / "vae.pt", heads=heads, profile="cpu", channels=8, seed=0)
    return d


def _episodes(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _tiny(encoders, **kw) -> TrainConfig:
    base = dict(scenario="intersection5", method="ours", vae_dir=str(encoders), control="speed", total_steps=1500,
                num_envs=1, learning_starts=200, buffer_size=5000, batch_size=32, lr=1e-3, train_every=1,
                target_update=200, eps_fraction=0.4, curriculum=[Stage(0, 0)], episode_length_s=15.0, env=ENV,
                reward_scale=0.1,  # at 10 Hz a step's reward is ~0.1 x the speed: scaled to ~0.01-0.1
                progress=False, log_every=100, checkpoint_every=500, seed=0,
                torch_threads=1)  # two OpenMP threads beside another busy process slow this run 30x
    base.update(kw)
    return make_config(**base)  # the agent's settings (lr, target_update, eps_fraction) given flat


def _greedy_return(policy_q: DQNAgent, rep: FrozenRepresentation, episodes: int, random_policy: bool) -> tuple[float, float]:
    import sumo_bev

    env = sumo_bev.make("intersection5", vehicles=0, control="speed", seed=123, sim={**ENV["sim"], "episode_length_s": 15.0})
    rng = np.random.default_rng(0)
    rets, progress = [], []
    try:
        for ep in range(episodes):
            obs, info = env.reset(seed=2**30 + ep)
            done, ret = False, 0.0
            while not done:
                a = int(rng.integers(3)) if random_policy else int(policy_q.greedy(rep(obs))[0])
                obs, r, term, trunc, info = env.step(a)
                ret += r
                done = term or trunc
            rets.append(ret)
            progress.append(info["events"]["progress"])
    finally:
        env.close()
    return float(np.mean(rets)), float(np.mean(progress))


@pytest.mark.timeout(300)
def test_short_training_beats_random_on_an_empty_road(encoders, tmp_path):
    # trained at the decision interval it is judged at (the default 0.5 s of _greedy_return's env): trained at
    # 0.1 s the greedy agent beat random in only 2 of 4 training seeds, at 0.5 s in 4 of 4 by 70 points
    cfg = _tiny(encoders, env={**ENV, "decision_s": 0.5})
    summary = train(cfg, tmp_path / "run")
    assert summary["steps"] >= cfg.total_steps
    for f in ("policy.pt", "checkpoint.pt", "episodes.csv", "train.csv", "config.yaml", "summary.json"):
        assert (tmp_path / "run" / f).is_file(), f
    assert any((tmp_path / "run" / "tb").iterdir())
    pol = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)
    agent = DQNAgent(pol["state_dim"], pol["n_actions"], pol["hidden"])
    agent.q.load_state_dict(pol["q"])
    rep = FrozenRepresentation(pol["encoder"], use_hazard=True)
    trained, trained_prog = _greedy_return(agent, rep, 2, random_policy=False)
    rand, rand_prog = _greedy_return(agent, rep, 2, random_policy=True)
    assert trained > rand + 10.0, (trained, rand)  # the speed term pays 1 per metre: +10 is 10 m more driven
    assert trained_prog > rand_prog + 10.0, (trained_prog, rand_prog)
    rows = _episodes(tmp_path / "run" / "episodes.csv")
    assert rows and {"reward", "success", "crash", "red_lights", "stage", "epsilon"} <= set(rows[0])


@pytest.mark.timeout(300)
def test_curriculum_by_steps_raises_the_traffic(encoders, tmp_path):
    cfg = _tiny(encoders, total_steps=500, curriculum=[Stage(0, 200), Stage(10, 0)], episode_length_s=6.0,
                learning_starts=100)
    summary = train(cfg, tmp_path / "run")
    assert summary["stage"] == 1
    rows = _episodes(tmp_path / "run" / "episodes.csv")
    stages = [int(r["stage"]) for r in rows]
    assert stages == sorted(stages) and stages[-1] == 1 and stages[0] == 0
    # the episode log says each episode's own traffic: only the episode that straddled the switch began with 0
    later = [int(r["vehicles"]) for r in rows if int(r["stage"]) == 1][1:]
    assert later and set(later) == {10}


@pytest.mark.timeout(300)
def test_mixed_density_stage_draws_each_episodes_traffic(encoders, tmp_path):
    cfg = _tiny(encoders, total_steps=600, curriculum=[Stage(0, 100), Stage(5, 0, mix=[0, 5])], episode_length_s=3.0,
                learning_starts=100)
    train(cfg, tmp_path / "run")
    rows = _episodes(tmp_path / "run" / "episodes.csv")
    assert {int(r["vehicles"]) for r in rows if int(r["stage"]) == 0} == {0}
    mixed = [int(r["vehicles"]) for r in rows if int(r["stage"]) == 1]
    assert len(mixed) >= 8 and set(mixed) == {0, 5}  # both counts drawn, each logged per episode
    from sumo_bev.env import MIX_STREAM, SELF_SEED_LIMIT

    seeds = [int(r["seed"]) for r in rows]  # the logged seed replays the episode: here its drawn vehicle count
    assert len(set(seeds)) == len(seeds) and all(0 <= x < SELF_SEED_LIMIT for x in seeds)
    began_mixed = [r for r in rows if int(r["stage"]) == 1][1:]  # the first straddled the switch: stage 0's traffic
    assert all(int(r["vehicles"]) == [0, 5][np.random.default_rng([int(r["seed"]), MIX_STREAM]).integers(2)]
               for r in began_mixed)


@pytest.mark.timeout(300)
def test_affordance_agent_trains_and_evaluation_loads_it(encoders, tmp_path):
    import sumo_bev
    from evaluation.policies import load_policy

    cfg = _tiny(encoders, method="ours_aff", total_steps=300, learning_starts=100, episode_length_s=4.0)
    train(cfg, tmp_path / "run")
    pol = load_policy(tmp_path / "run" / "policy.pt", control="speed")
    aff = pol.rep.describe()["affordances"]
    assert pol.rep.state_dim == 26 and aff["ego_length_m"] == 4.5 and aff["names"] == ["free", "trail", "stop", "speed"]
    env = sumo_bev.make("intersection5", vehicles=0, control="speed", **ENV)
    try:
        obs, _ = env.reset(seed=3)
        a = pol.act(np.stack([obs, obs]))
        assert a.shape == (2,) and a[0] == a[1] and 0 <= a[0] < 3
    finally:
        env.close()


@pytest.mark.timeout(300)
def test_killed_run_resumes_from_its_checkpoint(encoders, tmp_path):
    out = tmp_path / "run"
    cfg = _tiny(encoders, total_steps=900, checkpoint_every=300, episode_length_s=6.0, learning_starts=100)
    cfg_file = tmp_path / "dqn.yaml"
    write_yaml(cfg, cfg_file)
    p = subprocess.Popen([sys.executable, "-m", "training.train", "--config", str(cfg_file), "--out", str(out)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 200
        while time.time() < deadline and not (out / "checkpoint.pt").is_file():
            time.sleep(0.05)
        assert (out / "checkpoint.pt").is_file(), "no checkpoint written"
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait()
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert 300 <= ck["step"] < 900
    summary = train(cfg, out)
    assert summary["steps"] >= 900 and (out / "policy.pt").is_file()
    # the summary counts both starts: the killed one up to its checkpoint, plus this one
    assert summary["starts"] == 2 and summary["wall_s_all_starts"] > summary["time_s"]["total"] > 0
    steps = [int(r["step"]) for r in _episodes(out / "train.csv")]
    assert steps == sorted(steps) and len(steps) == len(set(steps)), "train.csv has repeated rows after resume"
    # a different setting on the same run directory is refused
    with pytest.raises(ConfigError, match="lr"):
        train(_tiny(encoders, total_steps=900, checkpoint_every=300, episode_length_s=6.0, learning_starts=100, lr=0.5), out)


def test_bad_input(encoders, tmp_path):
    with pytest.raises(FileNotFoundError, match="vae.pt"):
        train(_tiny(encoders, vae_dir=str(tmp_path / "nowhere")), tmp_path / "a")
    with pytest.raises(ConfigError, match="method"):
        _tiny(encoders, method="sac_magic").validate()
    from sumo_bev.config import from_dict

    with pytest.raises(ConfigError, match="unknown method"):
        from_dict(TrainConfig, {"method": "nope"})
    # an encoder trained with another channel spec
    ck = torch.load(encoders / "rec_plan_pred" / "vae.pt", weights_only=True)
    ck["channel_spec"] = {"channels": ["road", "route"]}
    bad = tmp_path / "bad" / "vae.pt"
    bad.parent.mkdir()
    torch.save(ck, bad)
    with pytest.raises(ValueError, match="channel spec"):
        train(_tiny(encoders, encoder=str(bad)), tmp_path / "b")
    # the hazard needs a prediction head
    with pytest.raises(ValueError, match="prediction head"):
        FrozenRepresentation(encoders / "rec" / "vae.pt", use_hazard=True)
    # a method whose VAE heads do not match the checkpoint
    with pytest.raises(ValueError, match="heads"):
        train(_tiny(encoders, method="dqn_rec", encoder=str(encoders / "rec_plan_pred" / "vae.pt")), tmp_path / "c")


def test_hazard_formula_on_hand_made_masks():
    route = np.zeros((4, 4), np.float32)
    route[1:3, 1:3] = 1.0
    pred = np.zeros((4, 4), np.float32)
    assert hazard(route, pred, 1.0) == pytest.approx(-4 * 0.5)       # 4 route pixels, nothing predicted
    pred[1, 1] = 1.0
    assert hazard(route, pred, 1.0) == pytest.approx(-3 * 0.5)       # one route pixel covered by a prediction
    pred[0, 0] = 0.5
    assert hazard(route, pred, 1.0) == pytest.approx(-3 * 0.5 - 0.125)
    assert hazard(route, pred) == pytest.approx((-1.5 - 0.125) / 16)  # default scale: per-pixel mean
    t = hazard(torch.tensor(route)[None], torch.tensor(pred)[None], 1.0)
    assert t.shape == (1,) and float(t[0]) == pytest.approx(-1.625)


def test_wrapper_yields_21d_states_and_batches_vector_envs(encoders):
    import gymnasium as gym

    import sumo_bev
    from training.latent_env import LatentObservation, LatentVectorObservation

    rep = FrozenRepresentation(encoders / "rec_plan_pred" / "vae.pt", use_hazard=True)
    env = LatentObservation(sumo_bev.make("intersection5", vehicles=5, seed=0, sim=ENV["sim"]), rep)
    try:
        s, _ = env.reset()
        assert s.shape == (21,) and s.dtype == np.float32 and env.observation_space.shape == (21,)
        s2, *_ = env.step(4)
        assert s2.shape == (21,) and -0.5 <= s2[-1] <= 0.0
        # the state is the encoder's mu and the hazard of its prediction head, computed by hand
        x = torch.as_tensor(env.last_bev[None]).float() / 255
        mu = rep.encoder(x)[0]
        h = hazard(x[:, 3], torch.sigmoid(rep.pred_head(mu))[:, 0])
        np.testing.assert_allclose(s2, torch.cat([mu, h[:, None]], 1)[0].detach().numpy(), rtol=1e-4, atol=1e-5)
    finally:
        env.close()
    rep_noh = FrozenRepresentation(encoders / "rec_plan_pred" / "vae.pt", use_hazard=False)
    fns = [lambda: sumo_bev.make("intersection5", vehicles=5, sim=ENV["sim"]) for _ in range(2)]
    venv = LatentVectorObservation(gym.vector.AsyncVectorEnv(fns, context="spawn"), rep_noh)
    try:
        calls = rep_noh.seconds
        s, _ = venv.reset(seed=0)
        assert s.shape == (2, 20)
        s, *_ = venv.step(np.array([4, 4]))
        assert s.shape == (2, 20) and rep_noh.seconds > calls
    finally:
        venv.close()


def test_replay_buffer_wraps_and_samples():
    buf = ReplayBuffer(5, 3)
    for k in range(3):
        buf.add(np.full((2, 3), k, np.float32), np.array([k, k]), np.array([1.0, 1.0]), np.zeros((2, 3)), np.array([False, True]))
    assert buf.size == 5 and buf.pos == 1
    b = buf.sample(16, np.random.default_rng(0))
    assert b["state"].shape == (16, 3) and set(np.unique(b["action"])) <= {0, 1, 2}
    st = buf.state_dict()
    buf2 = ReplayBuffer(5, 3)
    buf2.load_state_dict(st)
    np.testing.assert_array_equal(buf2.data["state"], buf.data["state"])


def test_plan_extent_state_is_mu_h_and_the_planning_heads_mean(encoders):
    from training.latent_env import plan_extent
    from training.methods import get

    assert plan_extent(np.ones((2, 4, 4)) * 0.25).tolist() == [0.25, 0.25]
    rep = get("ours_plan").representation.load(encoders / "rec_plan_pred" / "vae.pt", "cpu", "ours_plan")
    assert rep.state_dim == 22 and rep.describe()["use_plan"]
    bev = np.random.default_rng(0).integers(0, 255, (3, 11, 64, 64), dtype=np.uint8)
    s = rep(bev)
    x = torch.as_tensor(bev).float() / 255
    mu = rep.encoder(x)[0]
    g = torch.sigmoid(rep.model.decoders["plan"](mu))[:, 0].mean(dim=(-2, -1))
    np.testing.assert_allclose(s[:, -1], g.detach().numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(s[:, :21], FrozenRepresentation(encoders / "rec_plan_pred" / "vae.pt")(bev), rtol=1e-5)
    with pytest.raises(ValueError, match="planning head"):
        FrozenRepresentation(encoders / "rec" / "vae.pt", use_hazard=False, use_plan=True)


def test_affordance_state_is_the_plan_state_and_the_bev_readings(encoders):
    from sumo_bev.config import BEVConfig
    from training.affordances import DISTANCES, NAMES, BEVAffordances
    from training.methods import get

    path = encoders / "rec_plan_pred" / "vae.pt"
    rep = get("ours_aff").representation.load(path, "cpu", "ours_aff", env={"bev": {"history_s": 1.5}})
    assert rep.state_dim == 25 and rep.describe()["affordances"]["metres_per_pixel"] == 0.78125
    bev = np.random.default_rng(1).integers(0, 255, (3, 11, 64, 64), dtype=np.uint8)
    s = rep(bev)
    np.testing.assert_allclose(s[:, :22], get("ours_plan").representation.load(path, "cpu", "ours_plan")(bev), rtol=1e-5)
    x = torch.as_tensor(bev).float() / 255
    a = BEVAffordances(BEVConfig(), 4.5, names=DISTANCES)(x).numpy()
    np.testing.assert_allclose(s[:, 22:], a, rtol=1e-6)     # no names: the set policies were saved with before
    rep4 = get("ours_aff").representation.load(path, "cpu", "ours_aff", affordances=NAMES)
    s4 = rep4(bev)
    assert rep4.state_dim == 26
    np.testing.assert_allclose(s4[:, :25], s, rtol=1e-6)
    np.testing.assert_allclose(s4[:, 25], BEVAffordances(BEVConfig(), 4.5).speed(x).numpy() / 10.0, rtol=1e-6)
    with pytest.raises(ValueError, match="bev"):
        get("ours_aff").representation.load(path, "cpu", "ours_aff", env={"bev": {"height": -1}})


def test_export_keeps_two_vaes_with_the_same_heads_apart(tmp_path):
    from training.export import export_run

    out = tmp_path / "models"
    encs, runs = [], []
    for seed in (0, 1):
        enc = tmp_path / f"vae{seed}" / "rec_plan_pred" / "vae.pt"
        write_untrained_checkpoint(enc, heads=("rec", "plan", "pred"), profile="cpu", channels=8, seed=seed)
        run = tmp_path / "runs" / f"seed{seed}"
        run.mkdir(parents=True)
        torch.save({"q": {}, "method": "ours", "state_dim": 21, "n_actions": 3, "encoder": str(enc),
                    "config": {"scenario": "intersection5"}}, run / "policy.pt")
        encs.append(enc)
        runs.append(run)
    done = [export_run(r, out) for r in runs]
    assert done[0]["vae"] != done[1]["vae"]
    for d, enc in zip(done, encs):
        ck = torch.load(d["policy"], weights_only=True)
        assert Path(ck["encoder"]) == Path(d["vae"]) and Path(d["vae"]).read_bytes() == enc.read_bytes()
    assert export_run(runs[1], out)["vae"] == done[1]["vae"]  # again: the same folder, no third copy
    assert len(list((out / "vae").iterdir())) == 2


def test_shipped_training_configs_load_and_check():
    from sumo_bev.config import EnvConfig, merge

    root = Path(__file__).parents[1] / "training" / "configs"
    files = sorted(root.glob("*.yaml"))
    assert {f.name for f in files} >= {"cpu_speed.yaml", "cpu_drive.yaml"}
    for f in files:
        cfg = make_config(f)
        cfg.validate(str(f))
        merge(EnvConfig(), dict(cfg.env), "env")   # the env overrides name real fields
    drive = make_config(root / "cpu_drive.yaml")
    assert drive.total_steps == 90_000 and drive.control == "speed" and drive.env == {"reward": {"headway": -10.0}}


@pytest.mark.timeout(300)
def test_snapshots_of_the_last_checkpoints_and_selection_on_validation_seeds(encoders, tmp_path):
    from evaluation.policies import load_policy
    from evaluation.protocol import EVAL_SEED_BASE
    from evaluation.select import VALIDATION_SEED_BASE, main as select_main, select

    out = tmp_path / "run"
    train(_tiny(encoders, total_steps=300, learning_starts=100, checkpoint_every=100, keep_snapshots=2,
                episode_length_s=4.0), out)
    snaps = sorted(p.name for p in (out / "snapshots").glob("*.pt"))
    assert snaps == ["step_000000200.pt", "step_000000300.pt"]  # the last two of the checkpoints at 100, 200, 300
    assert torch.load(out / "policy.pt", weights_only=True)["step"] == 300
    short = {"sim": {"episode_length_s": 3.0, "warmup_s": 2.0}}
    res = select(out, vehicles="0,3", episodes=2, env=short, progress=False)
    labels = [c["label"] for c in res["candidates"]]
    assert labels == ["step_000000200", "step_000000300"]  # policy.pt is the last snapshot: not evaluated twice
    best = max(enumerate(res["candidates"]), key=lambda ic: (ic[1]["success_pct"], -ic[1]["crash_pct"], ic[0]))[1]
    assert res["selected"] == best["label"] and res["scenario"] == "intersection5" and res["aggressive"] == 0.2
    assert (out / "policy_selected.pt").read_bytes() == Path(best["file"]).read_bytes()
    assert load_policy(out / "policy_selected.pt", control="speed").n_actions == 3
    seeds = {int(r["seed"]) for r in _episodes(out / "selection" / "episodes.csv")}
    assert min(seeds) >= VALIDATION_SEED_BASE > EVAL_SEED_BASE + 100_000 * 3  # not the tables' evaluation seeds
    assert json.loads((out / "selection.json").read_text())["selected"] == res["selected"]
    assert select(out, vehicles="0,3", episodes=2, env=short, progress=False) == res  # resumed: nothing re-run
    assert select_main(["--run", str(tmp_path / "empty"), "--no-progress"]) == 2


@pytest.mark.timeout(300)
def test_logged_seeds_are_the_reconstructed_ones_and_rerun_drives_the_last_episodes_again(encoders, tmp_path, capsys):
    from evaluation.rerun import main as rerun_main, reconstructed_seeds, rerun

    out = tmp_path / "run"
    cfg = _tiny(encoders, total_steps=300, learning_starts=100, num_envs=2, episode_length_s=3.0)
    train(cfg, out)
    rows = _episodes(out / "episodes.csv")
    assert len(rows) >= 6 and {r["env"] for r in rows} == {"0", "1"}
    assert reconstructed_seeds(rows, cfg.seed, cfg.num_envs) == [int(r["seed"]) for r in rows]  # old runs' seeds
    got = rerun(out, last=3)
    assert [g["seed"] for g in got] == [int(r["seed"]) for r in rows[-3:]]
    assert [r["seed"] for r in _episodes(out / "replay_greedy.csv")] == [str(g["seed"]) for g in got]
    assert all(float(g["length_s"]) <= 3.0 + 1e-6 and int(g["success"]) + int(g["crash"]) + int(g["timeout"]) >= 1
               for g in got)
    # a run logged before the seed column: the seeds are reconstructed, with a warning, and the rerun is the same
    import csv as _csv

    old_cols = [c for c in rows[0] if c != "seed"]
    with (out / "episodes.csv").open("w", newline="") as f:
        w = _csv.DictWriter(f, old_cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    assert rerun(out, last=3) == got
    assert "seeds reconstructed" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    (out / "summary.json").write_text(json.dumps({**summary, "starts": 2}))
    with pytest.raises(ValueError, match="was resumed"):  # another start drew other seeds
        rerun(out, last=3)
    assert rerun_main(["--run", str(tmp_path / "none")]) == 2


def test_the_traced_state_graph_gives_the_eager_numbers_at_every_batch_size(encoders):
    """FrozenRepresentation runs encoder, prediction head, hazard and plan extent as one traced TorchScript graph:
    bit for bit the layer-by-layer states, for real BEVs and whatever the batch size."""
    import sumo_bev
    from training.methods import get

    env = sumo_bev.make("intersection5", vehicles=30, seed=4, sim=ENV["sim"])
    try:
        frames = [env.reset(seed=4)[0]] + [env.step(4)[0] for _ in range(5)]
    finally:
        env.close()
    bevs = np.stack(frames)
    path = encoders / "rec_plan_pred" / "vae.pt"
    for method in ("ours", "ours_plan", "ours_aff", "dqn_rec"):
        vae = path if method != "dqn_rec" else encoders / "rec" / "vae.pt"
        rep = get(method).representation.load(vae, "cpu", method)
        for batch in (bevs[:1], bevs[:2], bevs, bevs[3:4]):   # the graph is traced on the first batch only
            np.testing.assert_array_equal(rep.encode(batch), rep.encode_eager(batch))


def test_overlap_updates_while_the_workers_step_and_keeps_the_replay_ratio(encoders, tmp_path, monkeypatch):
    """With overlap the gradient step of a vector step runs between step_async and step_wait of the worker processes;
    without it, after the store; the same number of gradient steps either way."""
    from training.vector import GuardedVectorEnv

    order: list[str] = []
    for name in ("step_async", "step_wait"):
        orig = getattr(GuardedVectorEnv, name)
        monkeypatch.setattr(GuardedVectorEnv, name, lambda self, *a, _o=orig, _n=name: (order.append(_n), _o(self, *a))[1])
    orig_update = DQNAgent.update
    monkeypatch.setattr(DQNAgent, "update", lambda self, *a: (order.append("update"), orig_update(self, *a))[1])
    counts = {}
    for overlap in (True, False):
        order.clear()
        s = train(_tiny(encoders, total_steps=120, num_envs=2, learning_starts=40, checkpoint_every=10**6,
                        overlap=overlap), tmp_path / f"o{overlap}")
        trio = [order[i:i + 3] for i in range(len(order) - 2) if order[i] == "step_async"]
        inside = sum(t == ["step_async", "update", "step_wait"] for t in trio)
        assert (inside > 0) == overlap and "update" in order
        counts[overlap] = s["gradient_steps"]
    assert abs(counts[True] - counts[False]) <= 1   # learning starts one vector step later with overlap
