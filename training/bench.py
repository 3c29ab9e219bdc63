"""Speed benchmark of the learning code: the ``vae`` and ``agent`` sections, beside what they measure.

    python -m training.bench --json [--only agent] [--steps N]      # make bench: every section

Registers its sections in :mod:`sumo_bev.bench` (whose ``results`` and ``dataset`` sections
measure the simulator and the dataset builder) and runs that module's CLI, so ``make bench``
prints one JSON object with all of them and ``--only NAME`` picks any one. ``sumo_bev``
itself imports nothing from ``training``: the layers point one way.

vae    CPU-profile VAE training img/s with the real loader vs tensors in memory; encoder latency.
agent  closed-loop training speed on intersection5 at 100 vehicles, per method in
       ``--methods`` (default ``ours``): agent decisions/s, gradient updates/s, simulated
       seconds per wall second against raw libsumo with the same options, and where the time
       goes (shares of the 1-env run).
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from sumo_bev import bench as core
from sumo_bev.bench import PartTimer, log, measure_raw, section


@section("vae")
def vae_section(args) -> dict:
    """CPU-profile VAE training img/s with the real loader vs tensors in memory; encoder latency."""
    from training.vae import bench as vae_bench

    return core._round(vae_bench())


@section("agent")
def agent_section(args) -> dict:
    """Closed-loop DQN training speed on intersection5 at 100 vehicles (env + encoder + DQN update), the
    default decision interval and the tables' speed control: agent steps/s and simulated seconds per
    wall second, against raw SUMO with the same options measured in the same run."""
    from sumo_bev.config import EnvConfig
    from training.dqn import DQNConfig, Stage, train
    from training.vae import write_untrained_checkpoint

    tmp = Path(tempfile.mkdtemp(prefix="sumo-bev-bench-agent-"))
    out = {}
    try:
        enc = tmp / "vae.pt"
        write_untrained_checkpoint(enc, heads=("rec", "plan", "pred"), profile="cpu")  # speed does not need training
        raw = measure_raw("intersection5", 100, max(500, args.steps), args.blocks, args.seed, control="speed")
        step_length = EnvConfig().sim.step_length
        out["raw_sim_s_per_s"] = round(raw["raw_steps_per_s"] * step_length, 1)
        for n in (1, 2):
            timer = PartTimer()

            def instrument(venv):
                for e in getattr(venv, "envs", []):  # in-process envs only (num_envs=1)
                    timer.wrap(e.unwrapped.bridge, "step", "sumo")
                    timer.wrap(e.unwrapped.renderer, "render", "raster")

            steps = max(200, args.steps // 5)
            cfg = DQNConfig(scenario="intersection5", method="ours", encoder=str(enc), total_steps=steps, num_envs=n,
                            control="speed", learning_starts=min(100, steps // 4), curriculum=[Stage(100, 0)],
                            progress=False, checkpoint_every=10**9)
            summary = train(cfg, tmp / f"run{n}", instrument=instrument)
            sfx = f"{n}_env{'s' if n > 1 else ''}"
            out[f"steps_per_s_{sfx}"] = round(summary["steps_per_s"], 1)
            out[f"sim_s_per_s_{sfx}"] = round(summary["sim_s_per_s"], 1)
            if n == 1:
                t = summary["time_s"]
                total = t["total"]
                parts = {"sumo": timer.acc.get("sumo", 0.0), "raster": timer.acc.get("raster", 0.0), "encoder": t["encode"],
                         "dqn_update": t["update"], "act": t["act"], "replay_store": t["store"]}
                parts["env_other"] = t["env"] - parts["sumo"] - parts["raster"]
                parts["loop_other"] = total - sum(parts.values())
                out["share"] = {k: round(v / total, 3) for k, v in parts.items()}
                out["overhead_share"] = round(1.0 - (parts["sumo"] + parts["raster"] + parts["encoder"]) / total, 3)
            log(f"agent: {n} env(s): {summary['steps_per_s']:.1f} steps/s, {summary['sim_s_per_s']:.1f} sim s/s")
        out["sim_s_per_s"] = max(out["sim_s_per_s_1_env"], out["sim_s_per_s_2_envs"])
        out["sim_over_raw"] = round(out["sim_s_per_s"] / out["raw_sim_s_per_s"], 3)
        out["decision_s"] = EnvConfig().decision_s
        out["note"] = ("untrained CPU-profile VAE (speed only), hazard on, control 'speed' (no sublane model), default "
                       "decision interval and trainer settings; sim_s_per_s = the better of 1 and 2 envs; raw = one "
                       "libsumo process with the same options, same run; shares from the 1-env run")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def main(argv=None) -> int:
    return core.main(argv, prog="python -m training.bench")


if __name__ == "__main__":
    sys.exit(main())
