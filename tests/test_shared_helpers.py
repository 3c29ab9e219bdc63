"""The one home of shared plumbing: config overrides (deep merge, --set), CSV logs, torch devices."""
from __future__ import annotations

import pytest
import torch

from sumo_bev.config import ConfigError, EnvConfig, deep_merge, merge, parse_sets
from sumo_bev.csvio import CSVLog, read_csv, write_csv_atomic
from training.device import resolve_device


def test_deep_merge_merges_nested_sections_and_leaves_its_inputs_alone():
    base = {"sim": {"step_length": 0.1, "warmup_s": 5.0}, "traffic": {"vehicles": 10}, "seed": 1}
    upd = {"sim": {"warmup_s": 0.0}, "seed": {"a": 1}}
    out = deep_merge(base, upd)
    assert out == {"sim": {"step_length": 0.1, "warmup_s": 0.0}, "traffic": {"vehicles": 10}, "seed": {"a": 1}}
    assert base["sim"]["warmup_s"] == 5.0 and upd == {"sim": {"warmup_s": 0.0}, "seed": {"a": 1}}
    replaced = deep_merge(base, {"sim": {"preset": "x"}}, lambda v: "preset" in v)
    assert replaced["sim"] == {"preset": "x"}


def test_merge_with_a_preset_replaces_the_section():
    tuned = merge(EnvConfig(), {"reward": {"collision": -1.0}})
    assert tuned.reward.collision == -1.0 and tuned.reward.preset == "default"
    paper = merge(tuned, {"reward": {"preset": "paper"}})   # the old -1.0 does not survive the preset
    assert paper.reward.collision == -200.0 and paper.reward.speed_weight == 10.0


def test_parse_sets_nests_dotted_keys_and_reads_yaml_values():
    assert parse_sets(["sim.episode_length_s=20", "vehicles=3", "heads=[rec, pred]", "name=a=b"]) == \
        {"sim": {"episode_length_s": 20}, "vehicles": 3, "heads": ["rec", "pred"], "name": "a=b"}
    assert parse_sets(None) == {}
    with pytest.raises(ConfigError, match=r"--set 'vehicles': expected KEY=VALUE, e\.g\. sim\.x=1"):
        parse_sets(["vehicles"], "sim.x=1")
    with pytest.raises(ConfigError, match=r"--set '=3': the KEY before '=' is empty"):
        parse_sets(["=3"])


def test_csv_log_keeps_rows_up_to_the_resume_step(tmp_path):
    path = tmp_path / "log.csv"
    log = CSVLog(path, ["step", "loss"], None, float_format=".3g")
    for s in range(1, 5):
        log.write({"step": s, "loss": 1.0 / s, "ignored": 7})
    assert read_csv(path) == [{"step": str(s), "loss": format(1.0 / s, ".3g")} for s in range(1, 5)]
    CSVLog(path, ["step", "loss"], 2)                      # resumed from a checkpoint at step 2
    assert [r["step"] for r in read_csv(path)] == ["1", "2"]
    CSVLog(path, ["step", "loss", "lr"], 2)                # a column added since: the rows stay, it is empty
    assert read_csv(path) == [{"step": s, "loss": format(1.0 / int(s), ".3g"), "lr": ""} for s in ("1", "2")]
    CSVLog(path, ["step", "td"], 2)                        # other columns: the old rows cannot be kept
    assert read_csv(path) == [] and path.read_text().strip() == "step,td"
    raw = CSVLog(path, ["step", "loss"], None)
    raw.write({"step": 1, "loss": 1 / 3})
    assert read_csv(path) == [{"step": "1", "loss": str(1 / 3)}]


def test_write_csv_atomic_replaces_the_whole_table(tmp_path):
    path = tmp_path / "sub" / "t.csv"
    write_csv_atomic(path, ["a", "b"], [{"a": 1, "b": 2, "c": 3}])
    write_csv_atomic(path, ["a", "b"], [{"a": 4}])
    assert read_csv(path) == [{"a": "4", "b": ""}]
    assert sorted(p.name for p in path.parent.iterdir()) == ["t.csv"]
    assert read_csv(tmp_path / "missing.csv") == []


def test_resolve_device_names_the_field():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match=r"--device: 'gpu' is not a device"):
        resolve_device("gpu", "--device")
    if torch.cuda.is_available():
        assert resolve_device("cuda:0") == torch.device("cuda:0")
    else:
        with pytest.raises(ConfigError, match=r"device: 'cuda:0' requested but CUDA is not available"):
            resolve_device("cuda:0")
