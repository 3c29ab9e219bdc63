"""The trainer's config (training/loop.py TrainConfig + the agent's ``agent:`` section), the one migration of old
flat configs (training.methods.upgrade_config), the policy file's reading of both forms, and the trainer's flags."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from sumo_bev.config import ConfigError, from_dict, to_dict, write_yaml
from training.agents.curl import CURLAgentConfig
from training.agents.dqn import DQNAgentConfig
from training.agents.pixel_dqn import CNNConfig, PixelDQNAgentConfig
from training.agents.sac_ae import SACAEAgentConfig
from training.loop import TrainConfig, changed_settings
from training.methods import LEGACY_AGENT_KEYS, METHODS, get, names, upgrade_config
from training.policy_file import read_policy_file
from training.train import build_parser, main, make_config

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_ALL = sorted(ROOT.glob("models/*/*/seed*/config.yaml"))
SHIPPED = [p for p in SHIPPED_ALL if "agent" not in yaml.safe_load(p.read_text())]
"""The shipped agents the old trainer wrote (flat configs, before the ``agent:`` section)."""
SHIPPED_NEW = [p for p in SHIPPED_ALL if p not in SHIPPED]
DQN_KEYS = ("lr", "hidden", "double_dqn", "target_update", "eps_start", "eps_end", "eps_fraction")


def _old_flat(cfg: TrainConfig) -> dict:
    """``cfg`` as the trainer wrote it before the ``agent:`` section: every agent's settings flat beside the loop's
    (the DQN's, dqn_cnn_e2e's ``cnn``, and one ``sac`` section with both SAC variants' parts)."""
    agent = cfg.agent
    flat = {k: v for k, v in to_dict(cfg).items() if k != "agent"}
    dqn = agent if cfg.method not in ("sac_ae", "curl") else to_dict(DQNAgentConfig())
    flat.update({k: dqn[k] for k in DQN_KEYS})
    flat["cnn"] = agent.get("cnn", to_dict(CNNConfig())) if cfg.method == "dqn_cnn_e2e" else to_dict(CNNConfig())
    sac = {**to_dict(SACAEAgentConfig()), **to_dict(CURLAgentConfig())}
    if cfg.method in ("sac_ae", "curl"):
        sac.update(agent)
    flat["sac"] = sac
    return flat


def test_agent_settings_are_the_methods_agent_config_not_the_loops():
    loop_fields = set(to_dict(TrainConfig()))
    assert not loop_fields & set(LEGACY_AGENT_KEYS) and "agent" in loop_fields
    assert set(LEGACY_AGENT_KEYS) == set(DQN_KEYS) | {"cnn", "sac"}
    for name, m in METHODS.items():
        cfg = from_dict(TrainConfig, {"method": name, "control": m.controls[0]})  # the continuous ones need 'accel'
        assert cfg.agent == to_dict(m.agent_config()), name  # resolved: every field of the method's agent config
    assert get("ours").agent_config is DQNAgentConfig and get("dqn_cnn_e2e").agent_config is PixelDQNAgentConfig
    with pytest.raises(ConfigError, match="agent.lr"):  # a DQN setting is not the SAC agent's
        from_dict(TrainConfig, {"method": "sac_ae", "agent": {"lr": 1e-3}})
    with pytest.raises(ConfigError, match="agent.eps_\\*"):
        from_dict(TrainConfig, {"agent": {"eps_end": 0.5, "eps_start": 0.1}})


@pytest.mark.parametrize("name", ["ours", "dqn_cnn_e2e", "sac_ae", "curl"])
def test_an_old_flat_config_upgrades_to_the_same_config(name):
    new = from_dict(TrainConfig, {"method": name, "seed": 3, "agent": {"hidden": [32, 16]}})
    old = _old_flat(new)
    assert set(LEGACY_AGENT_KEYS) <= set(old)
    assert from_dict(TrainConfig, upgrade_config(old)) == new and make_config(**old) == new
    assert old["lr"] == 1e-4 and "agent" not in old  # the input is left as it is
    assert upgrade_config(to_dict(new)) == to_dict(new)  # the current form comes back unchanged


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT / "models")))
def test_shipped_model_configs_and_policies_load_in_the_new_form(path):
    flat = yaml.safe_load(path.read_text())
    assert "agent" not in flat and "lr" in flat  # written by the old trainer
    cfg = make_config(path)
    assert cfg.agent == {k: flat[k] for k in DQN_KEYS}  # the shipped agents are DQN methods
    loop = {k: v for k, v in flat.items() if k not in LEGACY_AGENT_KEYS}
    assert {k: to_dict(cfg)[k] for k in loop if k != "curriculum"} == {k: v for k, v in loop.items() if k != "curriculum"}
    assert [(s.vehicles, s.steps) for s in cfg.curriculum] == [(s["vehicles"], s["steps"]) for s in loop["curriculum"]]
    meta = read_policy_file(path.parent / "policy.pt")
    assert meta["config"]["agent"] == cfg.agent and "lr" not in meta["config"]
    assert from_dict(TrainConfig, meta["config"]) == cfg  # what evaluation.rerun reads back
    assert changed_settings(from_dict(TrainConfig, meta["config"]), cfg) == []  # resuming such a run is allowed


@pytest.mark.parametrize("path", SHIPPED_NEW, ids=lambda p: str(p.relative_to(ROOT / "models")))
def test_shipped_configs_in_the_current_form_are_their_policies_configs(path):
    cfg = make_config(path)
    meta = read_policy_file(path.parent / "policy.pt")
    assert from_dict(TrainConfig, meta["config"]) == cfg and meta["method"] == cfg.method
    assert changed_settings(from_dict(TrainConfig, meta["config"]), cfg) == []


def test_every_shipped_config_file_loads_for_every_method():
    files = sorted((ROOT / "training" / "configs").glob("*.yaml")) + sorted(
        (ROOT / "experiments" / "configs").glob("*.yaml"))
    assert len(files) >= 4
    for f in files:
        flat = yaml.safe_load(f.read_text())
        for name, m in METHODS.items():
            cfg = make_config(f, method=name, control="accel" if m.continuous else None)
            default = to_dict(m.agent_config())
            if "lr" in default:
                assert cfg.agent == {**default, "lr": flat["lr"]}, (f, name)
            else:  # the SAC agents: the old trainer ignored the DQN's lr for them
                assert cfg.agent == default, (f, name)


def test_vae_arch_configs_load():
    from training.vae.config import make_config as vae_config

    files = sorted((ROOT / "docs" / "results" / "vae" / "arch").glob("*.yaml"))
    assert files
    for f in files:
        vae_config(None, f)


def test_flat_keys_beside_an_agent_section_merge_and_a_clash_is_named():
    assert upgrade_config({"agent": {"lr": 1e-3}, "eps_end": 0.1})["agent"] == {"lr": 1e-3, "eps_end": 0.1}
    assert upgrade_config({"agent": {"lr": 1e-3}, "lr": 1e-3})["agent"] == {"lr": 1e-3}
    with pytest.raises(ConfigError, match="agent.lr"):
        upgrade_config({"agent": {"lr": 1e-3}, "lr": 2e-3})
    # the method the config ends with decides which old keys are the agent's (a file's keys, the command's method)
    assert make_config(method="curl", lr=0.5, sac={"init_alpha": 0.2}).agent["init_alpha"] == 0.2
    # an unknown method is named as such, not as an unknown agent key
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        make_config(method="nope", lr=1e-3)


def test_new_runs_write_the_new_form_and_read_it_back(tmp_path):
    cfg = make_config(ROOT / "training" / "configs" / "cpu_drive.yaml", method="dqn_cnn_e2e", double_dqn=False)
    write_yaml(cfg, tmp_path / "c.yaml")
    text = yaml.safe_load((tmp_path / "c.yaml").read_text())
    assert not set(LEGACY_AGENT_KEYS) & set(text) and text["agent"]["double_dqn"] is False
    assert make_config(tmp_path / "c.yaml") == cfg
    # a new-form file with agent overrides: each agent key given replaces the file's
    over = make_config(tmp_path / "c.yaml", agent={"cnn": {"features": 8}})
    assert over.agent["cnn"] == to_dict(CNNConfig(features=8)) and over.agent["lr"] == cfg.agent["lr"]


def test_a_checkpoint_with_an_old_flat_config_reads_as_its_agent(tmp_path):
    """policy_file reads the online network of a trainer checkpoint.pt; its sizes come from the agent's config, in
    the old flat form (``cnn`` / ``sac``) as in the new."""
    from training.agents.pixel_dqn import PixelDQNAgent
    from training.agents.sac_ae import SACAEAgent

    for name, agent_cls, agent_cfg in (
            ("dqn_cnn_e2e", PixelDQNAgent, {"cnn": {"channels": [4, 4, 4], "features": 8}, "hidden": [8]}),
            ("sac_ae", SACAEAgent, {"cnn": {"channels": [4, 4, 4], "features": 8}, "hidden": [8, 8]})):
        cfg = from_dict(TrainConfig, {"method": name, "agent": agent_cfg})
        m = get(name)
        agent = m.agent.from_config((11, 64, 64), 3, m.parse_agent(cfg.agent), cfg.loop_settings(), "cpu")
        for form, config in (("new", to_dict(cfg)), ("old", _old_flat(cfg))):
            path = tmp_path / f"{name}_{form}.pt"
            torch.save({"agent": agent.state_dict(), "config": config, "method": name, "n_actions": 3,
                        "control": "speed", "hidden": list(cfg.agent["hidden"]), "encoder": "", "state_dim": 11 * 64 * 64,
                        "obs_shape": [11, 64, 64]}, path)
            meta = read_policy_file(path)
            assert meta["config"] == to_dict(cfg), form
            net = agent_cls.greedy_network(meta["export"], meta["state_dim"], 3)
            x = torch.zeros(2, 11, 64, 64, dtype=torch.uint8)
            ref = agent.q(x) if name == "dqn_cnn_e2e" else agent.policy(x)
            assert torch.allclose(net(x), ref), (name, form)


def test_registry_lists_methods_by_representation_in_table_order():
    assert names() == list(METHODS) and names()[0] == "ours"
    assert names("pixels") == ["dqn_cnn_e2e", "sac_ae", "curl", "sac_ae_continuous", "curl_continuous"]
    assert set(names("frozen_vae")) | set(names("pixels")) == set(METHODS)
    with pytest.raises(ValueError, match="representation kind"):
        names("voxels")


def test_trainer_flags_are_the_config_fields_and_keep_their_old_names(tmp_path, capsys):
    ap = build_parser()
    text = " ".join(ap.format_help().split())
    assert "Agent steps = decisions" in text and "--steps N" in text  # the field's docstring is the help
    a = ap.parse_args(["--out", "x", "--steps", "500", "--vae-dir", "v", "--num-envs", "1", "--double",
                       "--keep-snapshots", "2", "--method", "dqn_rec", "--seed", "4", "--aggressive", "0.5",
                       "--resume", "--device", "cpu", "--scenario", "roundabout", "--control", "speed",
                       "--encoder", "e.pt", "--config", "c.yaml"])
    assert (a.total_steps, a.vae_dir, a.num_envs, a.double_dqn, a.keep_snapshots, a.resume) == (500, "v", 1, True, 2, True)
    assert main(["--out", str(tmp_path / "o"), "--steps", "abc"]) == 2
    assert "total_steps" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "o"), "--set", "agent.lr=-1"]) == 2
    assert "agent.lr" in capsys.readouterr().err


def test_a_fresh_checkout_trains_on_the_shipped_vae_and_says_so(tmp_path, monkeypatch, capsys):
    from training.train import SHIPPED_VAE_DIR, with_shipped_vae

    monkeypatch.chdir(tmp_path)  # no runs/vae here
    cfg = with_shipped_vae(make_config(method="ours"))
    assert cfg.encoder == str(SHIPPED_VAE_DIR / "rec_plan_pred" / "vae.pt") and Path(cfg.encoder).is_file()
    assert "using the shipped" in capsys.readouterr().err
    assert with_shipped_vae(cfg) == cfg                                   # the same at every start (resume)
    assert with_shipped_vae(make_config(method="dqn_cnn_e2e")).encoder == ""  # no VAE to read
    assert with_shipped_vae(make_config(method="ours", vae_dir="elsewhere")).encoder == ""  # the user's choice stands
    (tmp_path / "runs" / "vae" / "rec_plan_pred").mkdir(parents=True)
    (tmp_path / "runs" / "vae" / "rec_plan_pred" / "vae.pt").write_bytes(b"x")
    assert with_shipped_vae(make_config(method="ours")).encoder == ""     # a VAE trained here wins


def test_a_continuous_method_under_a_discrete_config_takes_its_own_control_unless_one_is_named(capsys):
    from training.train import with_method_control

    drive = ROOT / "training" / "configs" / "cpu_drive.yaml"   # control: speed
    over = with_method_control(drive, {"method": "curl_continuous"})
    assert over["control"] == "accel" and make_config(drive, **over).control == "accel"
    assert "curl_continuous acts under control 'accel', not the config's 'speed'" in capsys.readouterr().err
    assert with_method_control(drive, {"method": "ours"}) == {"method": "ours"}  # a discrete method keeps the config's
    assert with_method_control(None, {"method": "sac_ae_continuous"})["control"] == "accel"  # the default 'full' too
    named = with_method_control(drive, {"method": "curl_continuous", "control": "speed"})
    assert named["control"] == "speed"  # an explicit control stays, and the config's validation names it
    with pytest.raises(ConfigError, match="control"):
        make_config(drive, **named)
    assert with_method_control(drive, {"method": "no_such"}) == {"method": "no_such"}  # make_config names it
