"""Pipeline profiles: the sizes of one run of the paper's experiments, one YAML file each.

The shipped profiles are ``profiles/<name>.yaml`` beside this module (``demo``, ``cpu``, ``paper``);
:func:`load_profile` takes one of those names or the path of any YAML file with the same fields,
and validates it like every other config (:func:`sumo_bev.config.from_dict`: unknown and missing
fields, bad types; :meth:`Profile.validate`: method names the registry does not know), each error a
:class:`~sumo_bev.config.ConfigError` naming the field and the file. A run writes the profile it ran
to ``<root>/profile.yaml``, which loads the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from sumo_bev.config import ConfigError, from_dict, load_yaml, need

PROFILE_DIR = Path(__file__).with_name("profiles")
"""Where the shipped profiles are (``<name>.yaml``)."""


@dataclass
class Profile:
    """Sizes of one pipeline run (every field is reported in ``<root>/profile.yaml``)."""

    name: str
    frames: int
    """Dataset frames (paper: ~200k)."""
    vae_profile: str
    """'cpu' or 'paper' (training/vae/config.py PROFILES)."""
    vae_max_steps: int
    """Cap on VAE optimisation steps (0 = the profile's epochs)."""
    table_methods: list[str]
    """The methods of Tables I-IV and of the state-of-the-art curves (paper Fig. 6)."""
    scenarios: list[str]
    """Training scenarios of the agents (the VAE sees roundabout + intersection5)."""
    seeds: list[int]
    rl_steps: int
    """Agent decisions per run, the same for every method."""
    curriculum: list[dict]
    ablation_methods: list[str] = field(default_factory=list)
    """The head ablation (paper Fig. 5): learning curves only."""
    fractions: dict = field(default_factory=dict)
    """Dataset-size ablation (paper Fig. 8): name -> share of the training episodes of a full-head VAE; the agent
    ``<fraction_method>_<name>`` is ``fraction_method`` on it (curves beside ``fraction_method`` and
    ``fraction_baselines`` on the full dataset)."""
    fraction_method: str = ""
    """The method trained on each of ``fractions``' VAEs (the paper: ``ours``); needed when ``fractions`` is set."""
    fraction_baselines: list[str] = field(default_factory=list)
    """The dataset-size figure's rows on the full dataset before ``fraction_method`` (the paper: ``dqn_rec``)."""
    control: str = "speed"
    """Control of the tables' agents (the paper's tables: DQN on acceleration, tracker on steering)."""
    curve_control: str = "speed"
    """Control of the curves' agents (the paper's charts: 'full'). When it differs from ``control`` the curves'
    methods are trained a second time under ``rl_<curve_control>/``."""
    num_envs: int = 2
    jobs: int = 1
    """Units at once (processes); an evaluation unit takes ``workers`` of them."""
    eval_vehicles: list[int] = field(default_factory=lambda: [10, 50, 100])
    eval_runs: int = 3
    """Runs per table cell; with several training seeds, run i is the agent of seed i (so runs = seeds)."""
    eval_episodes: int = 100
    aggressive: dict = field(default_factory=lambda: {"roundabout": 0.2, "intersection5": 0.5, "intersection4": 0.5})
    """Aggressive share in training and evaluation (the paper's 5-way tables use 50 %)."""
    generalise: bool = True
    """Evaluate intersection5 agents on intersection4 (paper Table IV)."""
    record: int = 1
    """Recorded evaluation episodes per table method and scenario (GIFs, 100 vehicles)."""
    workers: int = 2
    """Parallel processes of the dataset builder and of each evaluation."""
    snapshots: int = 5
    """Policy snapshots each table agent keeps (``TrainConfig.keep_snapshots``: the greedy networks of its last N
    checkpoints); a ``select/...`` unit then chooses one of them and ``policy.pt`` on validation seeds
    (:func:`evaluation.select.select`: the same rule for every method) and the tables evaluate the chosen
    ``policy_selected.pt``. 0 = no selection: the tables evaluate ``policy.pt`` (the ``cpu`` profile's published run
    was made so)."""
    select_episodes: int = 20
    """Validation episodes per candidate and vehicle count (``eval_vehicles``, one run) of the snapshot selection."""
    references: list[str] = field(default_factory=lambda: ["rule", "autopilot", "always_brake"])
    """Reference rows of every table (privileged drivers = ceiling, always_brake = floor)."""
    rl_config: str = ""
    """Trainer config YAML (training.loop.TrainConfig) the agents start from (before the fields the profile sets)."""
    method_overrides: dict = field(default_factory=dict)
    """TrainConfig fields per method on top of ``rl_config`` (e.g. the pixel methods' ``train_every``)."""
    dataset: dict = field(default_factory=dict)
    """DatasetConfig fields on top of its defaults (besides ``frames``)."""
    vae_overrides: dict = field(default_factory=dict)
    """VAEConfig fields on top of ``vae_profile``."""
    rl_overrides: dict = field(default_factory=dict)
    """TrainConfig fields for every agent, on top of ``rl_config`` (``method_overrides`` go on top of these)."""
    eval_env: dict = field(default_factory=dict)
    """EnvConfig overrides of every evaluation (on top of what the policies were trained with)."""
    latent_figures: bool = True
    """Paper Fig. 9 (latent violins and traversals) of the full-head VAE."""
    budgets: list[int] = field(default_factory=list)
    """The budget study (:mod:`evaluation.pipeline.budget`): agent decisions per run, one pipeline root
    ``<root>/b<k>k`` each, whose ``rl_steps`` is the budget and whose curriculum stages are scaled by budget /
    ``rl_steps`` (the same shape); the reference rows run in the first budget's tables only. Empty: one run of
    ``rl_steps``."""
    vae_from: str = ""
    """A folder of finished VAEs (``<heads>/vae.pt`` and ``summary.json``, e.g. ``models/vae``) copied into the
    root's ``vae/`` instead of building the dataset and training them; with ``budgets``, the first budget's
    VAEs serve every budget when it is empty."""
    description: str = ""
    """What this profile cuts from the paper's protocol, and why (copied into the report)."""

    def validate(self, where: str = ""):
        """Every method the profile names is one of the registry's (training.methods.METHODS)."""
        from training.methods import METHODS

        where = where or f"profile {self.name}"
        named = {"table_methods": self.table_methods, "ablation_methods": self.ablation_methods,
                 "fraction_baselines": self.fraction_baselines, "method_overrides": list(self.method_overrides),
                 "fraction_method": [self.fraction_method] if self.fraction_method else []}
        for key, methods in named.items():
            unknown = [m for m in methods if m not in METHODS]
            need(not unknown, where, key, f"unknown method(s) {unknown} (known: {', '.join(METHODS)})")
        need(self.snapshots >= 0 and self.select_episodes >= 1, where, "snapshots/select_episodes",
             "snapshots must be >= 0 and select_episodes >= 1")
        need(all(isinstance(b, int) and b > 0 for b in self.budgets) and len(set(self.budgets)) == len(self.budgets),
             where, "budgets", f"expected distinct positive decision counts, got {self.budgets}")
        need(not (self.vae_from and self.fractions), where, "vae_from",
             "the dataset-size ablation trains its own VAEs: leave vae_from empty with fractions")
        need(bool(self.fraction_method) or not (self.fractions or self.fraction_baselines), where, "fraction_method",
             "names the method trained on each of `fractions`' VAEs: set it with `fractions`")


def profile_names() -> list[str]:
    """The shipped profiles (``profiles/<name>.yaml``), sorted."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def load_profile(name_or_path) -> Profile:
    """The shipped profile ``name`` (demo, cpu, paper) or the profile in the YAML file at a path, validated.

    A name that is neither a shipped profile nor a file raises ConfigError naming the choices."""
    text = str(name_or_path)
    path = PROFILE_DIR / f"{text}.yaml" if text in profile_names() else Path(text)
    if not path.is_file():
        raise ConfigError(f"unknown profile {text!r}: choose one of {', '.join(profile_names())} or a YAML file")
    return from_dict(Profile, load_yaml(path), str(path))
