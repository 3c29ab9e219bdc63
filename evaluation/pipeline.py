"""The whole experiment, end to end: dataset -> VAEs -> DQN agents -> evaluation tables, curves, recordings.

    python -m evaluation.pipeline --profile demo       # make demo: small, minutes on a laptop CPU
    python -m evaluation.pipeline --profile cpu        # make reproduce: the paper's experiments, reduced for a CPU
    python -m evaluation.pipeline --profile paper      # make reproduce PROFILE=paper: paper scale, for a GPU

Every stage resumes from what an earlier (killed) run wrote: the dataset builder skips
complete shards, the VAE and DQN trainers continue from their checkpoints, the evaluation
skips (method, vehicles, run) units already in its results. Outputs go under
``--root`` (default ``runs/<profile>``); the data under ``<root>/data``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from sumo_bev.config import to_dict, write_yaml


@dataclass
class Profile:
    """Sizes of one pipeline run."""

    name: str
    frames: int
    """Dataset frames (paper: ~200k)."""
    vae_profile: str
    """'cpu' or 'paper' (training/vae.py PROFILES)."""
    vae_max_steps: int
    """Cap on VAE optimisation steps (0 = the profile's epochs)."""
    heads: list[list[str]]
    """VAE head sets to train (one VAE each)."""
    methods: list[str]
    """Methods to train (training/methods.py METHODS)."""
    scenarios: list[str]
    """Training scenarios of the DQN agents (the VAE sees roundabout + intersection5)."""
    seeds: list[int]
    rl_steps: int
    curriculum: list[dict]
    control: str = "speed"
    """The paper's tables use speed control (DQN on acceleration, tracker on steering)."""
    num_envs: int = 2
    eval_vehicles: list[int] = field(default_factory=lambda: [10, 50, 100])
    eval_runs: int = 3
    eval_episodes: int = 100
    aggressive: dict = field(default_factory=lambda: {"roundabout": 0.2, "intersection5": 0.5, "intersection4": 0.5})
    """Aggressive share in evaluation (the paper's 5-way tables use 50 %)."""
    generalise: bool = True
    """Evaluate intersection5 agents on intersection4 (paper Table IV)."""
    record: int = 1
    """Recorded evaluation episodes per method (GIFs)."""
    workers: int = 2
    """Parallel processes for the dataset and the evaluation."""
    references: list[str] = field(default_factory=lambda: ["rule", "autopilot", "always_brake"])
    """Reference rows of every table (privileged drivers = ceiling, always_brake = floor)."""
    rl_config: str = ""
    """DQNConfig YAML the agents start from (before the fields the profile sets), e.g. training/configs/cpu_speed.yaml."""


PROFILES = {
    "demo": Profile(
        name="demo", frames=3000, vae_profile="cpu", vae_max_steps=300, heads=[["rec", "plan", "pred"]],
        methods=["ours"], scenarios=["intersection5"], seeds=[0], rl_steps=2000,
        curriculum=[{"vehicles": 0, "steps": 500}, {"vehicles": 10, "steps": 500}, {"vehicles": 50, "steps": 500},
                    {"vehicles": 100, "steps": 0}],
        eval_vehicles=[10, 100], eval_runs=1, eval_episodes=5, generalise=False, record=1, references=["rule"]),
    "cpu": Profile(
        name="cpu", frames=20000, vae_profile="cpu", vae_max_steps=0,
        heads=[["rec"], ["rec", "plan"], ["rec", "pred"], ["rec", "plan", "pred"]],
        methods=["dqn_rec", "dqn_rec_plan", "dqn_rec_pred", "dqn_rec_plan_pred", "ours"],
        scenarios=["roundabout", "intersection5"], seeds=[0, 1, 2], rl_steps=45_000,
        curriculum=[{"vehicles": 0, "steps": 2_000}, {"vehicles": 10, "steps": 7_000}, {"vehicles": 50, "steps": 14_000},
                    {"vehicles": 100, "steps": 0}], num_envs=1, rl_config="training/configs/cpu_speed.yaml"),
    "paper": Profile(
        name="paper", frames=200_000, vae_profile="paper", vae_max_steps=0,
        heads=[["rec"], ["rec", "plan"], ["rec", "pred"], ["rec", "plan", "pred"]],
        methods=["dqn_rec", "dqn_rec_plan", "dqn_rec_pred", "dqn_rec_plan_pred", "ours"],
        scenarios=["roundabout", "intersection5"], seeds=[0, 1, 2, 3, 4], rl_steps=500_000,
        curriculum=[{"vehicles": 0, "steps": 50_000}, {"vehicles": 10, "steps": 100_000},
                    {"vehicles": 50, "steps": 150_000}, {"vehicles": 100, "steps": 0}], num_envs=4, workers=4),
}


def _say(msg: str):
    print(f"[pipeline] {msg}", flush=True)


def run(profile: Profile, root, device: str = "auto") -> dict:
    """Run (or resume) every stage of `profile` under `root`; returns where each output is."""
    from sumo_bev.dataset import DatasetConfig, build
    from training.dqn import make_config as dqn_config, train as train_dqn
    from training.methods import heads_name, vae_heads
    from training.vae import make_config as vae_config, train as train_vae

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    write_yaml(to_dict(profile), root / "profile.yaml")
    outputs: dict = {"root": str(root)}
    t_all = time.time()
    timings = {}

    # 1. dataset (the VAE's training scenarios; intersection4 is held out)
    t = time.time()
    data = root / "data"
    man = build(data, DatasetConfig(frames=profile.frames), workers=profile.workers)
    outputs["dataset"] = str(data)
    timings["dataset_s"] = time.time() - t
    _say(f"dataset: {man['frames']} frames in {data} ({timings['dataset_s']:.0f} s)")

    # 2. one VAE per head set
    t = time.time()
    vae_dir = root / "vae"
    needed = set(vae_heads(profile.methods))
    for heads in profile.heads:
        if tuple(heads) not in needed:
            continue
        over = {"heads": list(heads), "data": str(data), "device": device}
        if profile.vae_max_steps:
            over["max_steps"] = profile.vae_max_steps
        summary = train_vae(vae_config(profile.vae_profile, **over), vae_dir / heads_name(heads))
        _say(f"vae {heads_name(heads)}: {json.dumps(summary.get('val', summary))[:200]}")
    outputs["vae"] = str(vae_dir)
    timings["vae_s"] = time.time() - t

    # 3. DQN agents
    t = time.time()
    rl_root = root / "rl"
    policies: dict[str, list[str]] = {}
    for scenario in profile.scenarios:
        for method in profile.methods:
            for seed in profile.seeds:
                out = rl_root / scenario / method / f"seed{seed}"
                cfg = dqn_config(profile.rl_config or None, scenario=scenario, method=method, vae_dir=str(vae_dir),
                                 control=profile.control, total_steps=profile.rl_steps, num_envs=profile.num_envs,
                                 seed=seed, aggressive=profile.aggressive.get(scenario, 0.2), device=device,
                                 curriculum=[dict(s) for s in profile.curriculum])
                summary = train_dqn(cfg, out)
                _say(f"dqn {scenario}/{method}/seed{seed}: {summary['steps']} steps, {summary['episodes']} episodes, "
                     f"{summary['steps_per_s']:.0f} steps/s")
                policies.setdefault(scenario, []).append(str(out / "policy.pt"))
    outputs["rl"] = str(rl_root)
    timings["rl_s"] = time.time() - t

    # 4. evaluation tables, recordings, learning curves, generalisation
    from evaluation.curves import make_curves
    from evaluation.evaluate import evaluate
    from evaluation.generalise import generalise

    t = time.time()
    eval_root = root / "eval"
    outputs["tables"] = {}
    for scenario, pols in policies.items():
        res = evaluate(pols + [r for r in profile.references if r not in pols], eval_root / scenario, scenario=scenario, vehicles=profile.eval_vehicles,
                       runs=profile.eval_runs, episodes=profile.eval_episodes,
                       aggressive=profile.aggressive.get(scenario, 0.2), control=profile.control, device=device,
                       record=profile.record, workers=profile.workers if profile.record == 0 else 1)
        outputs["tables"][scenario] = str(eval_root / scenario / "tables.md")
        if res.get("gifs"):
            outputs.setdefault("recordings", []).extend(res["gifs"])
        _say(f"evaluation {scenario}: {eval_root / scenario / 'tables.md'}")
    if profile.generalise and "intersection5" in policies:
        generalise(policies["intersection5"] + list(profile.references), eval_root / "generalise", scenario="intersection4",
                   vehicles=profile.eval_vehicles, runs=profile.eval_runs, episodes=profile.eval_episodes,
                   aggressive=profile.aggressive.get("intersection4", 0.5), control=profile.control, device=device,
                   workers=profile.workers)
        outputs["generalisation"] = str(eval_root / "generalise" / "tables.md")
    outputs["curves"] = make_curves(rl_root, eval_root / "curves.png")["pngs"]
    timings["eval_s"] = time.time() - t
    timings["total_s"] = time.time() - t_all
    outputs["timings_s"] = {k: round(v, 1) for k, v in timings.items()}
    (root / "outputs.json").write_text(json.dumps(outputs, indent=1, default=str))
    return outputs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.pipeline", description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", choices=sorted(PROFILES), default="demo")
    ap.add_argument("--root", default=None, help="output folder (default runs/<profile>)")
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda")
    a = ap.parse_args(argv)
    prof = PROFILES[a.profile]
    root = Path(a.root or f"runs/{prof.name}")
    try:
        outputs = run(prof, root, a.device)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\nOutputs:")
    for k, v in outputs.items():
        print(f"  {k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
