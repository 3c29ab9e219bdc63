"""Flags made from dataclass fields (sumo_bev/cli.py): names, help from docstrings, values through from_dict."""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest

from sumo_bev.cli import add_config_args, config_overrides, field_docs, flag_fields
from sumo_bev.config import ConfigError, from_dict


@dataclass
class Base:
    seed: int = 0
    """Seed of everything (a 100% reproducible run)."""


@dataclass
class Cfg(Base):
    scenario: str = "intersection5"
    """Scenario name or YAML path."""
    lr: float = 1e-4
    hidden: list[int] = field(default_factory=lambda: [128, 64])
    """Hidden layers."""
    scale: float | None = None
    """None = automatic."""
    double: bool = True
    """Double DQN targets."""
    extra: dict = field(default_factory=dict)


def _parse(argv, **kw):
    ap = argparse.ArgumentParser()
    add_config_args(ap, Cfg, **kw)
    return ap, ap.parse_args(argv)


def test_docstrings_of_the_class_and_its_bases_are_the_help():
    docs = field_docs(Cfg)
    assert docs["seed"].startswith("Seed of everything") and docs["hidden"] == "Hidden layers." and "lr" not in docs
    ap, _ = _parse([])
    text = ap.format_help()
    assert "Scenario name or YAML path. [default: intersection5]" in " ".join(text.split())
    assert "100% reproducible" in text  # a % in a docstring does not break argparse


def test_only_scalar_and_list_fields_become_flags():
    assert flag_fields(Cfg) == ["seed", "scenario", "lr", "hidden", "scale", "double"]
    with pytest.raises(TypeError, match="extra"):
        _parse([], fields=["extra"])


def test_flags_left_out_stay_out_and_values_are_parsed():
    _, a = _parse([])
    assert config_overrides(a, Cfg) == {}
    _, a = _parse(["--scenario", "123", "--lr", "3e-4", "--hidden", "32,16", "--scale", "none", "--no-double",
                   "--seed", "7"])
    over = config_overrides(a, Cfg)
    assert over == {"scenario": "123", "lr": 3e-4, "hidden": [32, 16], "scale": None, "double": False, "seed": 7}
    assert from_dict(Cfg, over).hidden == [32, 16]


def test_renamed_and_prefixed_flags():
    ap, a = _parse(["--x-steps", "5"], fields=["seed"], prefix="x_", names={"seed": "steps"})
    assert a.x_seed == 5 and config_overrides(a, Cfg, ["seed"], prefix="x_") == {"seed": 5}


def test_a_bad_value_is_a_named_config_error():
    _, a = _parse(["--seed", "abc"])
    with pytest.raises(ConfigError, match="seed"):
        from_dict(Cfg, config_overrides(a, Cfg))


def test_one_list_item_without_a_comma_is_a_list():
    _, a = _parse(["--hidden", "32"])
    assert config_overrides(a, Cfg) == {"hidden": [32]}
