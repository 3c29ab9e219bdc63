"""The learning sections: the ``vae``, ``agent`` and ``methods`` benchmarks, beside what they measure.

    python -m benchmarks --json [--only agent] [--steps N]      # make bench: every section

vae      CPU-profile VAE training img/s with the real loader vs tensors in memory; encoder latency.
agent    closed-loop training speed of ``ours`` on intersection5 at 100 vehicles: agent
         decisions/s, simulated seconds per wall second against raw libsumo with the same
         options, and where the time goes (shares of the 1-env run); overlap on / off (2 envs) and the
         traced state graph against eager encoding, each in the same run.
ray      the same short training of ``ours`` with 2 envs through the local vector env and through Ray actors
         (training/ray_vector.py), in alternating blocks of one run: decisions/s of each and their ratio.
methods  the cost of each method of :data:`COST_METHODS` (ours, dqn_cnn_e2e, sac_ae, curl):
         decisions/s, gradient updates/s and time shares of the same short run.
updates  one gradient step of each pixel method against a plain Nature-DQN CNN step, same batch, same run.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from .core import PartTimer, _round, log, section
from .sim import measure_raw


@section("vae")
def vae_section(args) -> dict:
    """CPU-profile VAE training img/s with the real loader vs tensors in memory; encoder latency."""
    from .vae import bench as vae_bench

    return _round(vae_bench(args.data))


@contextmanager
def _untrained_vae(prefix: str):
    """A temporary folder holding an untrained CPU-profile VAE (rec, plan, pred): speed does not need training."""
    from training.vae.checkpoint import write_untrained_checkpoint

    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        write_untrained_checkpoint(tmp / "vae.pt", heads=("rec", "plan", "pred"), profile="cpu")
        yield tmp, tmp / "vae.pt"
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _timed_run(method: str, encoder: Path, steps: int, num_envs: int, out: Path, **overrides) -> tuple[dict, dict]:
    """A short training run of `method` on intersection5 at 100 vehicles (speed control, default decision interval
    and trainer settings); returns its summary and the seconds spent in SUMO and the raster (in-process envs)."""
    from training.loop import Stage, TrainConfig, train

    timer = PartTimer()

    def instrument(venv):
        for e in getattr(venv, "envs", []):  # in-process envs only (num_envs=1)
            timer.wrap(e.unwrapped.bridge, "step", "sumo")
            timer.wrap(e.unwrapped.renderer, "render", "raster")

    cfg = TrainConfig(scenario="intersection5", method=method, encoder=str(encoder), total_steps=steps, num_envs=num_envs,
                      control="speed", learning_starts=min(100, steps // 4), curriculum=[Stage(100, 0)],
                      progress=False, checkpoint_every=10**9, **overrides)
    return train(cfg, out, instrument=instrument), dict(timer.acc)


def _shares(summary: dict, parts: dict) -> dict:
    t = summary["time_s"]
    total = t["loop"]  # the loop only: not the last checkpoint, not closing the envs
    parts = {"sumo": parts.get("sumo", 0.0), "raster": parts.get("raster", 0.0), "encoder": t["encode"],
             "dqn_update": t["update"], "act": t["act"], "replay_store": t["store"]}
    parts["env_other"] = t["env"] - parts["sumo"] - parts["raster"]
    parts["loop_other"] = total - sum(parts.values())
    return {k: round(v / total, 3) for k, v in parts.items()}


AGENT_ENVS = (1, 2, 4)
"""Vector env sizes of the agent section (4 envs on 2 cores: SUMO in 4 processes, one encoder batch of 4)."""


@section("agent")
def agent_section(args) -> dict:
    """Closed-loop DQN training speed on intersection5 at 100 vehicles (env + encoder + DQN update), the
    default decision interval and the tables' speed control: agent steps/s and simulated seconds per
    wall second, against raw SUMO with the same options measured in the same run."""
    from sumo_bev.config import EnvConfig

    out = {}
    with _untrained_vae("sumo-bev-bench-agent-") as (tmp, enc):
        raw = measure_raw("intersection5", 100, max(500, args.steps), args.blocks, args.seed, control="speed")
        step_length = EnvConfig().sim.step_length
        out["raw_sim_s_per_s"] = round(raw["raw_steps_per_s"] * step_length, 1)
        sims = {}
        for n in AGENT_ENVS:
            summary, parts = _timed_run("ours", enc, max(200, args.steps // 5), n, tmp / f"run{n}")
            sfx = f"{n}_env{'s' if n > 1 else ''}"
            out[f"steps_per_s_{sfx}"] = round(summary["steps_per_s"], 1)
            out[f"sim_s_per_s_{sfx}"] = sims[n] = round(summary["sim_s_per_s"], 1)
            if n == 1:
                out["share"] = share = _shares(summary, parts)
                out["overhead_share"] = round(1.0 - (share["sumo"] + share["raster"] + share["encoder"]), 3)
            log(f"agent: {n} env(s): {summary['steps_per_s']:.1f} steps/s, {summary['sim_s_per_s']:.1f} sim s/s")
        out["sim_s_per_s"] = max(sims.values())
        out["sim_over_raw"] = round(out["sim_s_per_s"] / out["raw_sim_s_per_s"], 3)
        out["overlap"] = _overlap_pairs(enc, tmp, max(200, args.steps // 5), max(2, args.blocks // 2))
        out["state_encoding"] = _state_encoding(enc)
        out["decision_s"] = EnvConfig().decision_s
        out["note"] = ("untrained CPU-profile VAE (speed only), hazard on, control 'speed' (no sublane model), default "
                       "decision interval and trainer settings (overlap on); sim_s_per_s = the best of 1, 2 and 4 envs; "
                       "raw = one libsumo process with the same options, same run; shares from the 1-env run; overlap: "
                       "2-env runs with TrainConfig.overlap on and off in alternating order; state_encoding: the "
                       "trainer's traced state graph against the same modules layer by layer")
    return out


OVERLAP_ENVS = 2
"""Env processes of the overlap comparison (TrainConfig.overlap: the gradient step while the envs simulate)."""


def _overlap_pairs(enc: Path, tmp: Path, steps: int, pairs: int) -> dict:
    """decisions/s of the same short 2-env training with overlap on and off, in alternating order, ``pairs`` times;
    the median of the per-pair ratios."""
    import statistics

    rates: dict[bool, list[float]] = {True: [], False: []}
    ratios = []
    for k in range(pairs):
        pair = {}
        for ov in ((True, False) if k % 2 == 0 else (False, True)):
            summary, _ = _timed_run("ours", enc, steps, OVERLAP_ENVS, tmp / f"overlap{k}{ov}", overlap=ov)
            pair[ov] = summary["steps_per_s"]
            rates[ov].append(round(summary["steps_per_s"], 1))
        ratios.append(pair[True] / pair[False])
        log(f"agent: overlap pair {k + 1}/{pairs}: on {pair[True]:.1f}, off {pair[False]:.1f} decisions/s")
    return {"num_envs": OVERLAP_ENVS, "decisions_per_run": steps, "decisions_per_s_on": rates[True],
            "decisions_per_s_off": rates[False], "on_over_off": round(statistics.median(ratios), 3)}


def _state_encoding(enc: Path, reps: int = 40) -> dict:
    """ms per batch of the frozen VAE's state (encoder mu + hazard, ``ours``) as the trainer runs it (one traced
    TorchScript graph) and layer by layer (eager), interleaved, one torch thread, at the vector sizes of the section;
    medians and the median of the per-pair ratios."""
    import statistics

    import numpy as np
    import torch

    from training.latent_env import FrozenRepresentation

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rep = FrozenRepresentation(enc, use_hazard=True)
        out = {"threads": 1}
        for b in AGENT_ENVS:
            x = np.random.default_rng(b).integers(0, 256, (b, 11, 64, 64), dtype=np.uint8)
            for _ in range(5):
                rep.encode(x), rep.encode_eager(x)
            pairs = []
            for _ in range(reps):
                t0 = time.perf_counter()
                rep.encode(x)
                t1 = time.perf_counter()
                rep.encode_eager(x)
                pairs.append((t1 - t0, time.perf_counter() - t1))
            out[f"traced_ms_b{b}"] = round(1e3 * statistics.median(p[0] for p in pairs), 3)
            out[f"eager_ms_b{b}"] = round(1e3 * statistics.median(p[1] for p in pairs), 3)
            out[f"eager_over_traced_b{b}"] = round(statistics.median(p[1] / p[0] for p in pairs), 3)
        return out
    finally:
        torch.set_num_threads(threads)


COST_METHODS = ("ours", "dqn_cnn_e2e", "sac_ae", "curl")


@section("methods")
def methods_section(args) -> dict:
    """Cost per method (ours, dqn_cnn_e2e, sac_ae, curl): decisions/s and gradient updates/s of the same short 1-env run
    on intersection5 at 100 vehicles, and the share of time in the agent's update (encoder included)."""
    out = {}
    with _untrained_vae("sumo-bev-bench-methods-") as (tmp, enc):
        for m in COST_METHODS:
            steps = max(200, args.steps // 5)
            summary, parts = _timed_run(m, enc, steps, 1, tmp / m, torch_threads=1)  # as cpu_speed.yaml
            out[m] = {"decisions_per_s": round(summary["steps_per_s"], 1),
                      "gradient_updates_per_s": round(summary["gradient_steps"] / max(summary["time_s"]["update"], 1e-9), 1),
                      "decisions": summary["steps"], "gradient_steps": summary["gradient_steps"],
                      "share": _shares(summary, parts)}
            log(f"methods: {m}: {summary['steps_per_s']:.1f} decisions/s, {summary['gradient_steps']} updates")
        out["note"] = ("one env in-process, one torch thread (as training/configs/cpu_speed.yaml), speed control, default DQN settings (batch 64, one update per decision "
                       "after learning_starts; the SAC methods with their default sac: section), untrained CPU VAE for ours; "
                       "a SAC gradient step = critic + (every 2nd) actor/alpha + the auto-encoder or contrastive step; "
                       "gradient_updates_per_s = gradient steps per "
                       "second of update time (replay sampling included); share.dqn_update = the update's share of the run")
    return out


@section("updates")
def updates_section(args) -> dict:
    """One gradient step of each pixel method (dqn_cnn_e2e, sac_ae, curl) against a plain Nature-DQN CNN TD step on the
    same uint8 batch, interleaved in one run: median ms and the ratios (benchmarks/updates.py)."""
    from .updates import measure

    out = measure(batch_sizes=(32, 64), rounds=max(5, args.blocks + 2))
    for b, v in out.items():
        if b.startswith("batch"):
            log(f"updates: {b}: " + ", ".join(f"{k} {ms:.1f} ms" for k, ms in v["ms"].items()))
    return out


RAY_ENVS = 2
RAY_TARGET = 0.8
"""Ray actors should run the trainer at >= this share of the local vector env's decisions/s (issue 27)."""


@section("ray")
def ray_section(args) -> dict:
    """Training of ``ours`` on intersection5 at 100 vehicles with 2 envs: decisions/s through the local vector env and
    through Ray actors (executor 'ray', Ray started here), alternating blocks in the same run, and their ratio."""
    import statistics

    from sumo_bev.distributed import ExecutorError, import_ray

    try:
        import_ray()
    except ExecutorError as e:
        return {"skipped": str(e)}
    steps = max(100, args.steps // (5 * args.blocks))  # per run: the agent section's budget per env count, in blocks
    rates: dict[str, list[float]] = {"local": [], "ray": []}
    with _untrained_vae("sumo-bev-bench-ray-") as (tmp, enc):
        for b in range(args.blocks):
            for ex in (("local", "ray") if b % 2 == 0 else ("ray", "local")):  # load hits both alike
                summary, _ = _timed_run("ours", enc, steps, RAY_ENVS, tmp / f"{ex}{b}", executor=ex)
                rates[ex].append(summary["steps_per_s"])
                log(f"ray: block {b + 1}/{args.blocks}: {ex}: {summary['steps_per_s']:.1f} decisions/s")
    local, ray = statistics.median(rates["local"]), statistics.median(rates["ray"])
    return {"decisions_per_s_local": round(local, 1), "decisions_per_s_ray": round(ray, 1),
            "ray_over_local": round(ray / local, 3), "target": RAY_TARGET, "num_envs": RAY_ENVS,
            "decisions_per_run": steps, "runs_each": args.blocks,
            "blocks": {k: [round(v, 1) for v in vs] for k, vs in rates.items()},
            "note": ("median over alternating runs (local, ray, ray, local, ...) of the same short training of ours "
                     "(untrained CPU-profile VAE, speed control, default trainer settings, 100 vehicles); the time "
                     "to start Ray and the actors, the last checkpoint and closing the actors (Ray's shutdown) are not counted: "
                     "decisions/s is the loop's, from the first reset to the last decision")}
