"""The policy file format (``policy.pt``): what a trained agent leaves for evaluation, written and read here.

The trainer (training/loop.py) writes ``OUT/policy.pt`` when a run finishes and, with
``keep_snapshots``, ``OUT/snapshots/step_NNNNNNNNN.pt`` in the same format; ``python -m training.export``
copies one with its encoder path rewritten. A ``torch.save`` dict (read with ``weights_only=True``):

* what the agent's ``export()`` gives (training/agents/): ``q`` = the greedy network's weights (the
  Q-network of a DQN method, encoder + actor of a SAC method) and the sizes its class needs to rebuild it:
  ``hidden``, and for the pixel methods ``obs_shape`` and ``cnn`` (pixel DQN) or ``sac`` (the SAC agent's
  config);
* ``config``: the run's trainer config (training.loop.TrainConfig as a mapping; files written before the
  ``agent:`` section hold the old flat form, which :func:`read_policy_file` upgrades);
* the representation's fields (training/representations.py): ``encoder`` (the frozen VAE's checkpoint, ""
  for a pixel method; a relative path is also looked for above the policy file, :func:`find_encoder`),
  ``state_dim`` and, for pixels, ``obs_shape``;
* ``n_actions``, ``action_dim`` (the size of a continuous action, control 'accel': then ``n_actions`` is 0; 0 or
  absent, as in files written before it existed: discrete actions), ``method`` (a name of the registry,
  training/methods.py), ``control``, ``step`` (agent steps trained), and ``exported_from`` in an exported copy.

:func:`read_policy_file` also reads a trainer ``checkpoint.pt`` (its online network).
"""
from __future__ import annotations

from pathlib import Path


from sumo_bev.atomic import torch_load, torch_save

from .methods import upgrade_config


def policy_payload(export: dict, config: dict, representation: dict, n_actions: int, method: str, control: str,
                   step: int, action_dim: int = 0) -> dict:
    """policy.pt's dict: the agent's ``export()``, the run's ``config`` mapping, the representation's
    ``policy_fields``, and the run's action count (0 for a continuous action), action size (``action_dim``:
    0 for discrete actions), method, control and agent steps."""
    return {**export, "config": config, **representation, "n_actions": n_actions, "action_dim": action_dim,
            "method": method, "control": control, "step": step}


POLICY_FIX = ("run the training command again (with the same --out it rewrites policy.pt from an intact "
              "checkpoint.pt), or re-export it (python -m training.export) from its run")


def write_policy(payload: dict, path) -> None:
    """Write a policy file atomically with its checksum (temp file, fsync, rename: a reader never sees half a file;
    NaN / inf weights are refused, :func:`sumo_bev.atomic.torch_save`)."""
    torch_save(payload, path, "policy file")


def read_policy_file(path) -> dict:
    """policy.pt / checkpoint.pt of the trainer as a dict with keys q, method, control, n_actions, action_dim,
    state_dim, hidden, encoder, config (upgraded to the current form, :func:`training.methods.upgrade_config`) and
    ``export`` (what the agent's ``export()`` wrote: the payload its class loads). ``q`` is the greedy
    network's weights: the Q-network of a DQN method, encoder + actor of a SAC method.
    FileNotFoundError / ValueError with the file's name."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint not found: {path} (train one with: python -m training.train "
                                f"--out {path.parent} ...; it writes policy.pt when training finishes)")
    ck = torch_load(path, "policy checkpoint", fix=POLICY_FIX)
    raw = ck.get("config") if isinstance(ck, dict) else None
    cfg = upgrade_config(raw) if isinstance(raw, dict) else {}
    agent_cfg = cfg.get("agent") or {}
    agent = ck.get("agent") if isinstance(ck, dict) else None
    if isinstance(agent, dict) and "q" not in ck and ("q" in agent or "policy" in agent):  # trainer checkpoint.pt:
        # the online network (DQN: Q-network; SAC: encoder + actor), sized by the agent's config
        ck = {**ck, "q": agent["q"] if "q" in agent else agent["policy"], "cnn": agent_cfg.get("cnn"),
              "sac": agent_cfg}
    need = ("q", "method", "state_dim", "n_actions", "encoder")
    if not isinstance(ck, dict) or any(k not in ck for k in need):
        missing = [k for k in need if not isinstance(ck, dict) or k not in ck]
        raise ValueError(f"{path}: not a policy written by training.train (missing keys: {', '.join(missing)})")
    hidden = list(ck.get("hidden", agent_cfg.get("hidden", [128, 64])))
    return {"q": ck["q"], "method": ck["method"], "control": ck.get("control", cfg.get("control", "full")),
            "n_actions": int(ck["n_actions"]), "action_dim": int(ck.get("action_dim", 0)),
            "state_dim": int(ck["state_dim"]), "hidden": hidden,
            "encoder": str(ck["encoder"]), "config": cfg,
            "export": {**{k: v for k, v in ck.items() if k not in ("agent", "config")}, "hidden": hidden}}


def find_encoder(enc: Path, policy: Path) -> Path:
    """The stored encoder path; a relative one (relative to where training ran, e.g. runs/vae/X/vae.pt) is also
    looked for above the policy file, so a copied or moved runs/ tree still works."""
    if enc.is_file() or enc.is_absolute():
        return enc
    for parent in policy.resolve().parents:
        if (parent / enc).is_file():
            return parent / enc
    return enc
