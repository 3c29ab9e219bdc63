"""The method registry: every method of the paper's comparison, as one entry each.

A :class:`Method` names its representation (what the agent sees, training/representations.py), its
agent class (whose ``config_class`` is the run's ``agent:`` section, training/agents/) and its replay.
The loop (training/loop.py), the policy file (training/policy_file.py), evaluation's policy loading,
the pipeline and the tables/curves go through this module; nothing else knows a method by name.
Adding a method is one entry here plus, if it needs one, its agent class (it must fit
:class:`training.agents.base.Agent`).

Asking the registry instead of typing names:

* :data:`METHODS` / :func:`names`: every method in table order (the paper's agent, its ablations, the
  baselines); ``names(kind="pixels")`` or ``names(kind="frozen_vae")``: those of one representation kind.
* :func:`get`: one method by name; :func:`vae_heads`: the VAE head sets some methods need.
* :func:`upgrade_config`: a trainer config written before the ``agent:`` section existed (agent settings
  flat beside the loop's) in the current form: the one migration of old configs, used wherever a trainer
  config is read (``training.train.make_config``, resuming a checkpoint, ``training.policy_file``).
"""
from __future__ import annotations

from dataclasses import dataclass

from sumo_bev.config import ConfigError, from_dict

from .agents.base import Agent, LoopSettings
from .agents.curl import CURLAgent
from .agents.dqn import DQNAgent
from .agents.pixel_dqn import PixelDQNAgent
from .agents.sac_ae import SACAEAgent
from .agents.sac_continuous import CURLContinuousAgent, SACAEContinuousAgent
from .replay import PixelReplay, ReplayBuffer
from .representations import FrozenVAE, Pixels


@dataclass(frozen=True)
class Method:
    name: str
    representation: FrozenVAE | Pixels
    agent: type
    """Agent class (fits training.agents.base.Agent); its ``config_class`` parses the run's ``agent:`` section."""
    replay: type
    """Replay class: ReplayBuffer (state vectors) or PixelReplay (uint8 frames, next by index)."""
    summary: str
    """One line for tables and the README."""
    controls: tuple[str, ...] = ("full", "speed")
    """The env control modes (sumo_bev.config.CONTROLS) its agent acts in: the discrete ones, or ('accel',) for a
    continuous-action agent; a run with another ``control`` is refused at config validation."""
    paper_row: str = ""
    """The paper's table row this method is compared with when it is not its own name (the continuous variants:
    the paper's SAC-AE and CURL); empty: its own name (or none, for a method the paper does not have)."""

    @property
    def agent_config(self) -> type:
        """The dataclass of this method's agent hyper-parameters (a run's ``agent:`` section)."""
        return self.agent.config_class

    def parse_agent(self, mapping: dict | None, where: str = "agent"):
        """The agent config of a run's ``agent:`` mapping (defaults filled in, validated; ConfigError names the
        field as ``<where>.<field>``)."""
        return from_dict(self.agent_config, dict(mapping or {}), where)

    def make_agent(self, rep, n_actions: int, agent_cfg, run: LoopSettings, device) -> Agent:
        """The agent of a run on the representation ``rep``: its config ``agent_cfg`` (:meth:`parse_agent`) and the
        loop's settings ``run``; ``n_actions``: the env's action count, or for a continuous agent its action size."""
        return self.agent.from_config(rep.state_shape, n_actions, agent_cfg, run, device)

    def control_under(self, control: str) -> str:
        """The control this method's agents run with where the discrete methods run with ``control``: that one if the
        method takes it, else its own (a continuous-action method: 'accel')."""
        return control if control in self.controls else self.controls[0]

    @property
    def continuous(self) -> bool:
        """Whether its agent takes continuous actions (float vectors, control 'accel') rather than action indices."""
        return "accel" in self.controls

    def make_replay(self, rep, cfg, action_dim: int = 0):
        """The run's replay; ``action_dim`` > 0: it stores float32 action vectors of that size (continuous)."""
        return self.replay.from_config(rep.state_shape, cfg, action_dim)

    def replay_bytes(self, rep, cfg, action_dim: int = 0) -> int:
        """Bytes the replay of ``cfg.buffer_size`` will take (checked against ``cfg.replay_memory_gb``)."""
        n_step = {"n_step": cfg.n_step} if getattr(cfg, "n_step", 1) > 1 else {}  # only state replays take n-step rows
        return self.replay.nbytes_for(cfg.buffer_size, rep.state_shape, action_dim=action_dim, **n_step)


def _vae(name, heads, hazard, summary, plan=False, affordances=False):
    return Method(name, FrozenVAE(tuple(heads), hazard, plan, affordances), DQNAgent, ReplayBuffer, summary)


METHODS: dict[str, Method] = {m.name: m for m in (
    _vae("ours", ("rec", "plan", "pred"), True, "the paper's agent: VAE with all three heads + hazard signal"),
    _vae("dqn_rec", ("rec",), False, "VAE with the reconstruction head only"),
    _vae("dqn_rec_plan", ("rec", "plan"), False, "VAE with reconstruction + planning heads"),
    _vae("dqn_rec_pred", ("rec", "pred"), False, "VAE with reconstruction + prediction heads"),
    _vae("dqn_rec_plan_pred", ("rec", "plan", "pred"), False, "VAE with all three heads, no hazard signal"),
    _vae("ours_plan", ("rec", "plan", "pred"), True, "ours + the plan extent g from the planning head (not in the paper)",
         plan=True),
    _vae("ours_aff", ("rec", "plan", "pred"), True, "ours_plan + free / trail / stop distances and the ego's "
         "speed read from the BEV (training/affordances.py; not in the paper)", plan=True, affordances=True),
    _vae("dqn_rec_aff", ("rec",), False, "dqn_rec + the same BEV readings as ours_aff (the control for it; "
         "not in the paper)", affordances=True),
    Method("dqn_cnn_e2e", Pixels(), PixelDQNAgent, PixelReplay,
           "DQN with a CNN encoder learned end to end from the BEV (no VAE)"),
    Method("sac_ae", Pixels(learned_by="critic loss + RAE reconstruction"), SACAEAgent, PixelReplay,
           "SAC-AE (Yarats et al. 2019): discrete SAC, encoder trained by the critic and a regularised auto-encoder"),
    Method("curl", Pixels(learned_by="critic loss + contrastive InfoNCE on random crops"), CURLAgent, PixelReplay,
           "CURL (Laskin et al. 2020): discrete SAC on random crops, encoder trained by the critic and InfoNCE"),
    Method("sac_ae_continuous", Pixels(learned_by="critic loss + RAE reconstruction"), SACAEContinuousAgent,
           PixelReplay, "SAC-AE as its authors run it: continuous SAC on control 'accel' (one longitudinal command), "
           "encoder trained by the critic and a regularised auto-encoder", controls=("accel",), paper_row="sac_ae"),
    Method("curl_continuous", Pixels(learned_by="critic loss + contrastive InfoNCE on random crops"),
           CURLContinuousAgent, PixelReplay, "CURL as its authors run it: continuous SAC on control 'accel' on random "
           "crops, encoder trained by the critic and InfoNCE", controls=("accel",), paper_row="curl"),
)}

DEFAULT_METHOD = "ours"
"""The method of a trainer config that names none (the paper's agent)."""

KINDS = ("frozen_vae", "pixels")
"""The representation kinds (``Method.representation.kind``)."""


def get(name: str) -> Method:
    """The method called ``name``; ValueError listing the known ones."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}: known methods are {', '.join(METHODS)}")
    return METHODS[name]


def names(kind: str | None = None) -> list[str]:
    """The methods' names in table order (the registry's: the paper's agent, its ablations, then the pixel
    baselines); with ``kind`` ('frozen_vae' or 'pixels') only those whose representation is of that kind."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"unknown representation kind {kind!r}: choose one of {', '.join(KINDS)}")
    return [n for n, m in METHODS.items() if kind is None or m.representation.kind == kind]


def vae_heads(method_names) -> list[tuple[str, ...]]:
    """The VAE head sets the methods ``method_names`` need (frozen-VAE methods only), in order, without repeats."""
    out = []
    for n in method_names:
        rep = get(n).representation
        if rep.kind == "frozen_vae" and rep.heads not in out:
            out.append(rep.heads)
    return out


LEGACY_AGENT_KEYS: tuple[str, ...] = tuple(dict.fromkeys(
    k for m in METHODS.values() for k in m.agent_config.LEGACY_KEYS))
"""The top-level keys of an old flat trainer config that were agent settings (lr, hidden, double_dqn,
target_update, eps_start, eps_end, eps_fraction, cnn, sac): each agent config says which were its own."""


def upgrade_config(data: dict | None, method: str | None = None) -> dict:
    """A trainer config mapping in the current form (a new dict; the input is left as it is).

    Before the ``agent:`` section the agent settings stood flat beside the loop's, every method's at once
    (``lr``, ``hidden``, ``double_dqn``, ``target_update``, ``eps_*`` of the DQN methods, ``cnn`` of
    dqn_cnn_e2e, the ``sac`` section of sac_ae and curl). They move under ``agent:``, keeping those the
    method's agent takes (its config's ``from_legacy``) and dropping the rest, which that method never used.
    ``method``: the method whose agent they are (default: the mapping's ``method``, else
    :data:`DEFAULT_METHOD`); for an unknown method they move as they are (validation then names the method).
    A mapping in the current form comes back unchanged; one with an ``agent:`` section and flat agent keys
    beside it gets both, a key given both ways with different values is a ConfigError.
    """
    data = dict(data or {})
    flat = {k: data.pop(k) for k in LEGACY_AGENT_KEYS if k in data}
    if not flat:
        return data
    name = method or data.get("method", DEFAULT_METHOD)
    moved = METHODS[name].agent_config.from_legacy(flat) if name in METHODS else flat
    agent = dict(data.get("agent") or {})
    clash = [k for k in moved if k in agent and agent[k] != moved[k]]
    if clash:
        raise ConfigError(f"agent.{clash[0]}: given both under agent: ({agent[clash[0]]!r}) and as the old flat "
                          f"key {clash[0]!r} ({moved[clash[0]]!r}); keep one")
    data["agent"] = {**agent, **moved}
    return data
