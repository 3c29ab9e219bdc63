"""Train an agent of any method in closed loop (the command line of training/loop.py).

    python -m training.train --scenario intersection5 --method ours --control full --out runs/rl/NAME
    python -m training.train --config training/configs/cpu_speed.yaml --method sac_ae --steps 45000 --out runs/rl/X
    python -m training.train --config training/configs/cpu_speed.yaml --method sac_ae_continuous --control accel \
        --steps 45000 --out runs/rl/Z                    # continuous actions: the continuous methods need control accel
    python -m training.train --config training/configs/cpu_speed.yaml --num-envs 8 --executor ray \
        --ray-address HEAD:6379 --out runs/rl/Y          # the envs in Ray actors on a cluster

Settings: :class:`training.loop.TrainConfig` defaults < ``--config`` YAML < ``--set FIELD=VALUE`` <
the flags (one per TrainConfig field, its docstring the help; ``--steps`` is ``total_steps``, ``--double``
the DQN agent's ``double_dqn``). The agent's settings are the ``agent:`` section (``--set agent.lr=0.001``);
a config file in the old flat form (``lr``, ``hidden``, ``cnn``, ``sac``, ... beside the loop's fields) is
read as well (:func:`training.methods.upgrade_config`). Running the same command again resumes
``OUT/checkpoint.pt``.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from sumo_bev.bridge import SimulationError
from sumo_bev.cli import add_config_args, config_overrides
from sumo_bev.config import ConfigError, from_dict, load_yaml, parse_sets
from sumo_bev.scenario import ScenarioError

from . import methods
from .agents.dqn import DQNAgentConfig
from .loop import TrainConfig, train
from .representations import heads_name
from .vector import WorkerDied

FLAG_NAMES = {"total_steps": "steps"}
"""TrainConfig fields whose flag is not named after them."""
AGENT_FLAGS = {"double_dqn": "double"}
"""Agent settings with a flag of their own (the DQN agent's; kept from the old command line): field -> flag."""


def make_config(file=None, **overrides) -> TrainConfig:
    """The TrainConfig of defaults < YAML ``file`` < ``overrides`` (None values ignored), validated.

    The file and the overrides may be in the old flat form (agent settings beside the loop's): they are
    upgraded for the method the result will have. Each agent setting given in ``overrides`` replaces the
    file's whole, as each top-level field does.
    """
    fdata = load_yaml(file) if file else {}
    over = {k: v for k, v in overrides.items() if v is not None}
    method = over.get("method") or fdata.get("method") or methods.DEFAULT_METHOD
    fdata, over = methods.upgrade_config(fdata, method), methods.upgrade_config(over, method)
    data = {**fdata, **over}
    if "agent" in fdata or "agent" in over:
        data["agent"] = {**(fdata.get("agent") or {}), **(over.get("agent") or {})}
    return from_dict(TrainConfig, data)


def with_method_control(file, over: dict) -> dict:
    """``over`` with the control the run's method acts under when the command line names none and the config
    file's (or the default) is one the method does not take: a continuous-action method (``curl_continuous``)
    under a config written for the discrete ones (``control: speed``) runs under 'accel', and says so on stderr.
    An explicit ``--control`` is kept (a wrong one is then refused by the config's validation)."""
    if over.get("control") is not None:
        return over
    fdata = load_yaml(file) if file else {}
    name = over.get("method") or fdata.get("method") or methods.DEFAULT_METHOD
    if name not in methods.METHODS:
        return over  # make_config names the unknown method
    control = fdata.get("control") or TrainConfig.__dataclass_fields__["control"].default
    own = methods.get(name).control_under(control)
    if own == control:
        return over
    print(f"[train] {name} acts under control {own!r}, not the config's {control!r}: using {own!r}", file=sys.stderr)
    return {**over, "control": own}


SHIPPED_VAE_DIR = Path(__file__).resolve().parents[1] / "models" / "vae"
"""The VAEs shipped beside the agents (a source checkout's models/vae/<heads>/vae.pt)."""


def with_shipped_vae(cfg: TrainConfig) -> TrainConfig:
    """A frozen-VAE run left at the default ``vae_dir`` with no VAE there reads the shipped one of its heads
    (models/vae/<heads>/vae.pt) and says so on stderr; any other config comes back unchanged. The choice is the
    same at every start of the run (so a resume matches), until a VAE of those heads is trained into ``vae_dir``."""
    rep = methods.get(cfg.method).representation
    if rep.kind != "frozen_vae" or cfg.encoder or cfg.vae_dir != TrainConfig().vae_dir or rep.encoder_path(cfg).is_file():
        return cfg
    shipped = SHIPPED_VAE_DIR / heads_name(rep.heads) / "vae.pt"
    if not shipped.is_file():
        return cfg
    print(f"[train] no VAE at {rep.encoder_path(cfg)}: using the shipped {shipped} "
          f"(train your own with: make train-vae HEADS={','.join(rep.heads)})", file=sys.stderr, flush=True)
    return replace(cfg, encoder=str(shipped))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=f"methods: {', '.join(methods.names())}")
    ap.add_argument("--config", help="TrainConfig YAML (the old flat form too)")
    ap.add_argument("--out", required=True, help="run directory (resumed if it holds checkpoint.pt)")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="any TrainConfig field, the agent's as agent.FIELD=VALUE (YAML value)")
    ap.add_argument("--resume", action="store_true", help="require and continue OUT/checkpoint.pt")
    add_config_args(ap, TrainConfig, names=FLAG_NAMES, title="run settings (TrainConfig)")
    add_config_args(ap, DQNAgentConfig, fields=list(AGENT_FLAGS), names=AGENT_FLAGS,
                    title="agent settings of the DQN methods (agent: section)")
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        over = parse_sets(a.set)
        over.update(config_overrides(a, TrainConfig))
        over.update(config_overrides(a, DQNAgentConfig, fields=list(AGENT_FLAGS)))  # flat: only DQN agents take it
        cfg = with_shipped_vae(make_config(a.config, **with_method_control(a.config, over)))
        summary = train(cfg, a.out, resume=True if a.resume else None)
        print(json.dumps(summary, indent=1))
    except (ConfigError, FileNotFoundError, ValueError, WorkerDied, ScenarioError, SimulationError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
