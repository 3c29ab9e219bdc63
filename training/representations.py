"""What an agent sees: the representations of the registry's methods (training/methods.py).

* :class:`FrozenVAE` (``ours`` and the ablations): the frozen multi-head VAE's mu, plus the
  hazard h when ``hazard`` (training/latent_env.py); the VAE with exactly ``heads`` is
  ``{vae_dir}/{heads}/vae.pt`` unless ``encoder`` names one; + the plan extent g when ``plan``, + the
  readings of the BEV named by ``TrainConfig.affordances`` (training/affordances.py: free / trail / stop
  distances, ego speed) when ``affordances``.
* :class:`Pixels` (``dqn_cnn_e2e``, ``sac_ae``, ``curl``): the uint8 BEV itself (:class:`PixelInput`); the
  agent's own encoder learns from it (training/agents/pixel_dqn.py: the TD loss; training/agents/sac_ae.py and
  curl.py: discrete SAC's critic loss + an auto-encoder or a contrastive loss).

A representation spec builds the representation of a run (``build``: from the run's config, which it reads
for the encoder and its options only), wraps the vector env so that its observations are the
representation's states (``wrap``) and says what policy.pt records of it (``policy_fields``). ``cfg`` is
always a run's :class:`training.loop.TrainConfig`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import numpy as np
import torch


def heads_name(heads) -> str:
    """The folder name of a VAE with these heads (``{vae_dir}/{heads_name}/vae.pt``), e.g. ``rec_plan_pred``."""
    return "_".join(heads)


@dataclass(frozen=True)
class FrozenVAE:
    """State = mu of a frozen VAE with these heads (+ the hazard h from its prediction head, + the plan
    extent g from its planning head when ``plan``)."""

    heads: tuple[str, ...]
    hazard: bool
    plan: bool = False
    affordances: bool = False
    """Append the readings of the BEV named by ``TrainConfig.affordances`` (training/affordances.py)."""
    kind = "frozen_vae"

    def describe(self) -> str:
        return (f"frozen VAE ({', '.join(self.heads)}) mu" + (" + hazard h" if self.hazard else "")
                + (" + plan extent g" if self.plan else "") + (" + BEV affordances" if self.affordances else ""))

    def encoder_path(self, cfg) -> Path:
        return Path(cfg.encoder) if cfg.encoder else Path(cfg.vae_dir) / heads_name(self.heads) / "vae.pt"

    def check(self, cfg, method: str) -> None:
        """Fail before any environment starts when the VAE is missing."""
        path = self.encoder_path(cfg).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"encoder checkpoint for method {method!r} not found: {path} "
                                    f"(train it with: python -m training.vae --heads {','.join(self.heads)} "
                                    f"--out {path.parent})")

    def build(self, cfg, device, method: str, obs_space=None):
        """The representation for training: a FrozenRepresentation of the method's VAE."""
        self.check(cfg, method)
        return self.load(self.encoder_path(cfg).resolve(), device, method, cfg.hazard_scale, cfg.env, cfg.affordances)

    def load(self, path: Path, device, method: str, hazard_scale=None, env: dict | None = None, affordances=None):
        """The representation from the VAE at ``path``; ``env``: the run's EnvConfig overrides (the BEV
        geometry the affordances need); ``affordances``: their names (None = the set of policies saved
        before it was configurable)."""
        from .latent_env import FrozenRepresentation

        aff = None
        if self.affordances:
            from sumo_bev.config import EnvConfig, merge

            from .affordances import LEGACY, BEVAffordances
            ec = merge(EnvConfig(), dict(env or {}), "env")
            aff = BEVAffordances(ec.bev, ec.ego.length_m, device, names=tuple(affordances or LEGACY),
                                 step_length=ec.sim.step_length)
        rep = FrozenRepresentation(path, use_hazard=self.hazard, device=str(device), hazard_scale=hazard_scale,
                                   use_plan=self.plan, affordances=aff)
        if set(rep.heads) != set(self.heads):
            raise ValueError(f"{path}: method {method!r} needs a VAE with heads {list(self.heads)}, "
                             f"this one has {list(rep.heads)}")
        return rep

    def wrap(self, envs, rep):
        """The vector env whose observations are the states (all envs encoded in one batch)."""
        from .latent_env import LatentVectorObservation

        return LatentVectorObservation(envs, rep)

    def policy_fields(self, rep) -> dict:
        """What policy.pt / checkpoint.pt record of the representation."""
        return {"encoder": rep.checkpoint, "state_dim": rep.state_dim}


class PixelInput:
    """The pixel methods' representation: the uint8 BEV batch as it is (the agent's network encodes it)."""

    kind = "pixels"
    checkpoint = ""
    heads: tuple[str, ...] = ()
    use_hazard = False

    def __init__(self, obs_shape):
        self.state_shape = tuple(int(d) for d in obs_shape)
        self.state_dim = int(np.prod(self.state_shape))
        self.input_shape = self.state_shape
        self.device = torch.device("cpu")  # observations stay numpy; the agent moves them
        self.seconds = 0.0  # nothing to encode outside the agent

    def __call__(self, bev: np.ndarray) -> np.ndarray:
        x = np.asarray(bev)
        if x.ndim == len(self.state_shape):
            x = x[None]
        if tuple(x.shape[1:]) != self.state_shape:
            raise ValueError(f"observation shape {tuple(x.shape[1:])} does not match the policy's input {self.state_shape}")
        return x

    def describe(self) -> dict:
        return {"input": "bev_uint8", "obs_shape": list(self.state_shape)}


@dataclass(frozen=True)
class Pixels:
    """Observation = the uint8 BEV (11, H, W); the agent learns its encoder."""

    kind = "pixels"
    heads: tuple[str, ...] = ()
    hazard: bool = False
    learned_by: str = "TD loss"
    """What trains the agent's encoder (for describe())."""

    def describe(self) -> str:
        return f"11-channel uint8 BEV, CNN encoder learned end to end ({self.learned_by})"

    def check(self, cfg, method: str) -> None:
        pass

    def build(self, cfg, device, method: str, obs_space=None):
        return PixelInput(obs_space.shape)

    def wrap(self, envs, rep):
        return envs

    def policy_fields(self, rep) -> dict:
        return {"encoder": "", "state_dim": int(np.prod(rep.state_shape)), "obs_shape": list(rep.state_shape)}
