"""Bad input is refused with an error whose type is documented and whose message names the
offending field, value or file."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gymnasium as gym
import sumo_bev
from sumo_bev import scenario
from sumo_bev.scenario import cli as scenario_cli
from sumo_bev.config import ConfigError, EnvConfig, TrafficConfig, from_dict, merge
from sumo_bev.bridge import SimulationError
from sumo_bev.scenario import ScenarioError

pytestmark = pytest.mark.usefixtures("one_simulation")

NETS = scenario.NETS_DIR
I4_NODES = NETS / "intersection4" / "intersection4.nod.xml"
I4_EDGES = NETS / "intersection4" / "intersection4.edg.xml"

GOOD = f"""\
name: {{name}}
net:
  nodes: {{nodes}}
  edges: {{edges}}
ego:
  starts:
    - {{{{edge: {{start}}, pos: 200.0, jitter: 10.0}}}}
  goals:
    - {{{{edge: a3_out, pos: 40.0}}}}
traffic:
  entries: [a0_in, a1_in, a2_in, a3_in]
  exits: [a0_out, a1_out, a2_out, a3_out]
episode: {{{{length_s: 10.0, warmup_s: 1.0}}}}
"""


def _yaml(tmp_path, text, name="user.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _scenario_yaml(tmp_path, name="user", nodes=I4_NODES, edges=I4_EDGES, start="a1_in", drop=None):
    text = GOOD.format(name=name, nodes=nodes, edges=edges, start=start)
    if drop:  # remove a top-level section
        lines, out, skip = text.splitlines(), [], False
        for line in lines:
            if line.startswith(drop + ":"):
                skip = True
                continue
            if skip and line.startswith(" "):
                continue
            skip = False
            out.append(line)
        text = "\n".join(out) + "\n"
    return _yaml(tmp_path, text, f"{name}.yaml")


@pytest.fixture
def own_cache(tmp_path, monkeypatch):
    """Nets built from user scenarios go to a throw-away cache."""
    monkeypatch.setenv("SUMO_BEV_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


# ---- scenarios ---------------------------------------------------------------------------------

def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="no_such_place") as e:
        scenario.load("no_such_place")
    assert "intersection5" in str(e.value)  # and it says what exists
    with pytest.raises(ScenarioError, match="no_such_place"):
        sumo_bev.make("no_such_place", vehicles=0)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match="absent.yaml"):
        scenario.load(tmp_path / "absent.yaml")


def test_user_scenario_yaml_loads_and_runs(tmp_path, own_cache):
    """The template used below is valid: the errors come from the one thing each test breaks."""
    sc = scenario.load(_scenario_yaml(tmp_path, name="fine"))
    assert sc.name == "fine" and sc.net_file.is_relative_to(own_cache)
    env = sumo_bev.make(sc, vehicles=3)
    try:
        env.reset(seed=0)
        env.step(4)
    finally:
        env.close()


def test_malformed_yaml_names_the_file(tmp_path):
    p = _yaml(tmp_path, "name: broken\nnet: [nodes: a.xml\nego: {\n", "broken.yaml")
    with pytest.raises(ScenarioError, match="broken.yaml") as e:
        scenario.load(p)
    assert "malformed YAML" in str(e.value)


def test_yaml_that_is_not_a_mapping(tmp_path):
    p = _yaml(tmp_path, "- just\n- a list\n", "listy.yaml")
    with pytest.raises(ScenarioError, match="listy.yaml"):
        scenario.load(p)


@pytest.mark.parametrize("section", ["traffic", "ego", "net"])
def test_yaml_missing_a_section_names_it(tmp_path, own_cache, section):
    p = _scenario_yaml(tmp_path, name=f"no_{section}", drop=section)
    with pytest.raises(ScenarioError) as e:
        scenario.load(p)
    msg = str(e.value)
    assert p.name in msg and f"'{section}'" in msg and "missing" in msg


def test_yaml_missing_a_nested_field_names_its_path(tmp_path, own_cache):
    text = GOOD.format(name="noedge", nodes=I4_NODES, edges=I4_EDGES, start="a1_in").replace(
        "{edge: a1_in, pos: 200.0, jitter: 10.0}", "{pos: 200.0}")
    p = _yaml(tmp_path, text, "noedge.yaml")
    with pytest.raises(ScenarioError) as e:
        scenario.load(p)
    assert "noedge.yaml" in str(e.value) and "ego.starts[0].edge" in str(e.value)


def test_yaml_unknown_and_mistyped_fields(tmp_path, own_cache):
    text = GOOD.format(name="typo", nodes=I4_NODES, edges=I4_EDGES, start="a1_in")
    p = _yaml(tmp_path, text.replace("episode: {length_s", "episode: {lenght_s"), "typo.yaml")
    with pytest.raises(ScenarioError, match="episode.lenght_s"):
        scenario.load(p)
    p = _yaml(tmp_path, text.replace("pos: 200.0", "pos: far"), "mistyped.yaml")
    with pytest.raises(ScenarioError, match=r"ego\.starts\[0\]\.pos.*far"):
        scenario.load(p)


def test_net_source_file_missing(tmp_path, own_cache):
    p = _scenario_yaml(tmp_path, name="nofile", nodes=tmp_path / "gone.nod.xml")
    with pytest.raises(ScenarioError, match="gone.nod.xml") as e:
        scenario.load(p)
    assert "net.nodes" in str(e.value)


@pytest.mark.timeout(60)
def test_malformed_net_xml_fails_in_netconvert_naming_the_file(tmp_path, own_cache):
    bad = tmp_path / "broken.nod.xml"
    bad.write_text('<nodes>\n    <node id="C" x="0" y="0" type="traffic_light"\n</nodes>\n')
    p = _scenario_yaml(tmp_path, name="badxml", nodes=bad)
    with pytest.raises(ScenarioError) as e:
        scenario.load(p)
    msg = str(e.value)
    assert "badxml.yaml" in msg and "netconvert" in msg
    assert "broken.nod.xml" in msg, f"the message does not name the broken file: {msg}"
    # nothing half-built is left in the cache
    assert not list(own_cache.glob("nets/badxml-*/*.net.xml"))


@pytest.mark.timeout(60)
def test_net_xml_naming_an_unknown_node(tmp_path, own_cache):
    edges = tmp_path / "e.edg.xml"
    edges.write_text('<edges>\n    <edge id="a1_in" from="a1" to="nowhere" numLanes="1"/>\n</edges>\n')
    p = _scenario_yaml(tmp_path, name="nonode", edges=edges)
    with pytest.raises(ScenarioError, match="nowhere"):
        scenario.load(p)


def test_malformed_built_net_file(tmp_path):
    net = tmp_path / "junk.net.xml"
    net.write_text("<net><edge id='x'></net>")
    text = GOOD.format(name="junknet", nodes="x", edges="y", start="a1_in").replace(
        "  nodes: x\n  edges: y\n", f"  net_file: {net}\n")
    p = _yaml(tmp_path, text, "junknet.yaml")
    with pytest.raises(ScenarioError, match="junk.net.xml"):
        scenario.load(p)


@pytest.mark.timeout(60)
def test_edge_not_in_the_net(tmp_path, own_cache):
    p = _scenario_yaml(tmp_path, name="noedge2", start="b7_in")
    with pytest.raises(ScenarioError) as e:
        scenario.load(p)
    msg = str(e.value)
    assert "noedge2.yaml" in msg and "'b7_in'" in msg and "ego.starts[0].edge" in msg


@pytest.mark.timeout(60)
def test_spot_outside_its_edge(tmp_path, own_cache):
    text = GOOD.format(name="far", nodes=I4_NODES, edges=I4_EDGES, start="a1_in").replace("pos: 40.0", "pos: 900.0")
    p = _yaml(tmp_path, text, "far.yaml")
    with pytest.raises(ScenarioError, match=r"ego\.goals\[0\].*a3_out"):
        scenario.load(p)


# ---- configuration -----------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,field", [
    ({"vehicles": -1}, "traffic.vehicles"),
    ({"vehicles": 2.5}, "traffic.vehicles"),
    ({"vehicles": "ten"}, "traffic.vehicles"),
    ({"aggressive": 1.5}, "traffic.aggressive"),
    ({"aggressive": -0.1}, "traffic.aggressive"),
    ({"control": "steer"}, "control"),
    ({"bev": {"heigth": 3}}, "bev.heigth"),
    ({"bev": {"height": 4, "width": 4}}, "bev.height"),
    ({"bev": {"height": 128}}, "side_m"),  # pixels would not be square
    ({"sim": {"step_length": 0}}, "sim.step_length"),
    ({"sim": {"warmup_s": -1}}, "sim.warmup_s"),
    ({"ego": {"accel_levels": [2.0]}}, "ego.accel_levels"),
    ({"reward": {"speed": 1.0}}, "reward.speed"),
    ({"traffic": {"ignore_foe_prob": 2}}, "traffic.ignore_foe_prob"),
    ({"colour": "red"}, "colour"),
])
def test_bad_env_config_names_the_field(kwargs, field):
    kw = {"vehicles": 0, **kwargs}
    with pytest.raises(ConfigError) as e:
        sumo_bev.make("intersection5", **kw)
    assert field in str(e.value)


def test_bad_config_through_gymnasium_make():
    with pytest.raises(ConfigError, match="traffic.vehicles"):
        gym.make("sumo_bev/Intersection5-v0", vehicles=-3)
    with pytest.raises(ConfigError, match="bev.heigth"):
        gym.make("sumo_bev/Intersection5-v0", bev={"heigth": 3})


def test_config_from_dict_and_merge():
    with pytest.raises(ConfigError, match="traffic.vehicles"):
        merge(EnvConfig(), {"traffic": {"vehicles": -5}})
    with pytest.raises(ConfigError, match="unknown field 'traffic.cars'"):
        from_dict(EnvConfig, {"traffic": {"cars": 3}})
    with pytest.raises(ConfigError, match="traffic: expected a mapping"):
        from_dict(EnvConfig, {"traffic": 3})
    ok = merge(EnvConfig(), {"bev": {"height": 128, "width": 128}})
    assert ok.bev.height == 128 and ok.bev.ahead_m == 37.5 and ok.bev.metres_per_pixel == pytest.approx(50 / 128)
    assert from_dict(TrafficConfig, {"vehicles": 3.0}).vehicles == 3


def test_missing_required_field_is_a_config_error():
    from sumo_bev.scenario import ScenarioSpec

    with pytest.raises(ConfigError, match=r"missing field 'ego\.goals'"):
        from_dict(ScenarioSpec, {"name": "x", "net": {}, "ego": {"starts": []}, "traffic": {"entries": [], "exits": []}})


# ---- actions and call order ----------------------------------------------------------------------

@pytest.fixture
def env0(make_env):
    return make_env("intersection5", vehicles=0, sim={"warmup_s": 0.0})


def test_step_before_reset(env0):
    with pytest.raises(RuntimeError, match=r"before reset\(\)"):
        env0.step(4)


@pytest.mark.parametrize("action", [9, -1, 1.5, np.float32(2.0), "4", None, [1, 2], True])
def test_action_outside_the_space(env0, action):
    env0.reset(seed=0)
    with pytest.raises(ValueError, match="action") as e:
        env0.step(action)
    assert repr(action) in str(e.value) or str(action) in str(e.value)
    env0.step(4)  # a bad action does not break the episode


def test_action_outside_the_speed_space(make_env):
    env = make_env("intersection5", control="speed", sim={"warmup_s": 0.0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"Discrete\(3\)"):
        env.step(3)
    for ok in (0, np.int64(2), np.array([1])):
        env.step(ok)


def test_bad_reset_options(env0):
    with pytest.raises(ValueError, match="vehicle"):
        env0.reset(options={"vehicle": 3})
    with pytest.raises(ValueError, match="vehicles"):
        env0.reset(options={"vehicles": -3})
    with pytest.raises(ValueError, match="aggressive"):
        env0.reset(options={"aggressive": 2})
    env0.reset(seed=0, options={"vehicles": 2})  # and good ones still work afterwards
    env0.step(4)


# ---- hardening: spots, episode timing, SUMO options, capacity, cache, CLIs ----------------------


@pytest.mark.parametrize("spot, field", [("{edge: a1_in, pos: 200.0, jitter: -5.0}", r"ego.starts\[0\].jitter: must be >= 0"),
                                         ("{edge: a1_in, pos: 3.0, jitter: 5.0}", r"ego.starts\[0\].jitter: pos - jitter"),
                                         ("{edge: a1_in, pos: .nan}", r"ego.starts\[0\].pos: must be a finite")])
def test_bad_spot_names_its_field(tmp_path, own_cache, spot, field):
    p = _scenario_yaml(tmp_path)
    p.write_text(p.read_text().replace("{edge: a1_in, pos: 200.0, jitter: 10.0}", spot))
    with pytest.raises(ScenarioError, match=field):
        scenario.load(p)


@pytest.mark.parametrize("value", [".inf", "-1.0", "1.0e+9"])
def test_infinite_or_bad_episode_length_names_the_field(tmp_path, own_cache, value):
    p = _scenario_yaml(tmp_path)
    p.write_text(p.read_text().replace("length_s: 10.0", f"length_s: {value}"))
    with pytest.raises(ScenarioError, match=r"user.yaml: episode.length_s: must be in \(0, 1e6\) seconds"):
        scenario.load(p)


def test_sumo_option_it_rejects_is_named():
    env = sumo_bev.make("intersection4", vehicles=0, sim={"extra_args": ["--no-such-option", "1"]})
    try:
        with pytest.raises(SimulationError, match="No option with the name 'no-such-option' exists"):
            env.reset(seed=0)
    finally:
        env.close()


def test_more_vehicles_than_the_net_holds_is_refused_with_its_capacity():
    from sumo_bev.netmap import NetMap
    from sumo_bev.traffic import network_capacity

    cap = network_capacity(NetMap.load(scenario.load("intersection4").net_file))
    assert 300 < cap < 2000  # 4 arms x 2 directions x 2 lanes x ~200 m at 7 m per car
    with pytest.raises(ConfigError, match=rf"traffic.vehicles: 100000 vehicles do not fit .* at most {cap}"):
        sumo_bev.make("intersection4", vehicles=100000)
    env = sumo_bev.make("intersection4", vehicles=0)
    try:
        with pytest.raises(ConfigError, match="do not fit"):
            env.set_traffic(vehicles=cap + 1)
        assert env.set_traffic(vehicles=cap)
    finally:
        env.close()


@pytest.mark.parametrize("value, message", [
    ("", "SUMO_BEV_CACHE is set but empty"),
    ("file", r"cache folder .*/file/nets is not a writable directory \(cannot create it: .*SUMO_BEV_CACHE"),
    ("/proc/sumo-bev-cache", r"cache folder /proc/sumo-bev-cache/nets is not a writable directory \(cannot create it"),
])
def test_unusable_cache_location_is_named(tmp_path, monkeypatch, value, message):
    if value == "file":
        (tmp_path / "file").write_text("x")
        value = str(tmp_path / "file")
    monkeypatch.setenv("SUMO_BEV_CACHE", value)
    with pytest.raises(ScenarioError, match=message):
        scenario.build_net(scenario.load_spec(scenario.resolve("intersection4")), scenario.resolve("intersection4"))
    monkeypatch.chdir(tmp_path)
    scenario._load.cache_clear()  # loads are memoised per YAML path
    try:
        assert scenario_cli.main(["build", "intersection4"]) == 2
    finally:
        scenario._load.cache_clear()
    assert not (tmp_path / "nets").exists()


def test_read_only_cache_folder_is_named_by_the_write_probe(monkeypatch):
    # tests run as root, for whom chmod does not stop a write: /proc/self/fd is a directory no one can create files in
    monkeypatch.setenv("SUMO_BEV_CACHE", "/proc/self")
    with pytest.raises(ScenarioError, match=r"cache folder /proc/self/fd is not a writable directory \(cannot create a "
                                            r"file in it: .*\): set SUMO_BEV_CACHE to a writable directory"):
        scenario.cache_subdir("fd")


@pytest.mark.parametrize("damage", ["garbage", "other_scenario", "no_stamp"])
def test_damaged_cached_net_is_rebuilt(tmp_path, own_cache, damage):
    yaml_path = scenario.resolve("intersection4")
    spec = scenario.load_spec(yaml_path)
    net = scenario.build_net(spec, yaml_path)
    good = net.read_bytes()
    if damage == "garbage":
        net.write_bytes(good[: len(good) // 2])
    elif damage == "other_scenario":
        other = scenario.resolve("roundabout")
        net.write_bytes(scenario.build_net(scenario.load_spec(other), other).read_bytes())
    else:
        (net.parent / scenario.STAMP).unlink()
    scenario._load.cache_clear()
    try:
        sc = scenario.load("intersection4")
    finally:
        scenario._load.cache_clear()
    # load() checked the scenario's edges against the (rebuilt) net; its stamp matches it again
    key, sha = (net.parent / scenario.STAMP).read_text().split()
    assert sc.net_file == net and net.parent.name.endswith(key) and sha == scenario._file_sha(net)
    assert len(net.read_bytes()) == len(good)


def test_export_into_a_file_is_a_named_error(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert scenario_cli.main(["export", "intersection4", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {tmp_path / 'f'}: the output path exists and is not a directory\n"


@pytest.mark.parametrize("seed", ["abc", -1, 1.5, True])
def test_a_bad_seed_is_refused_at_make_naming_the_field(seed):
    with pytest.raises(ConfigError, match="seed: expected a non-negative integer"):
        sumo_bev.make("intersection5", vehicles=0, seed=seed)


def test_a_damaged_model_file_is_named_without_torchs_unpickling_advice(tmp_path, capsys):
    """Garbage and truncated policy.pt / vae.pt / checkpoint.pt: one named error, no advice to use weights_only=False."""
    import torch

    from training.policy_file import read_policy_file
    from training.train import main as train_main
    from training.vae.checkpoint import load_checkpoint

    garbage = tmp_path / "policy.pt"
    garbage.write_bytes(b"not a checkpoint" * 64)
    torch.save({"w": torch.zeros(4096)}, tmp_path / "full.pt")
    data = (tmp_path / "full.pt").read_bytes()
    truncated = tmp_path / "vae.pt"
    truncated.write_bytes(data[: len(data) // 2])
    for load, path in ((read_policy_file, garbage), (load_checkpoint, truncated), (load_checkpoint, garbage)):
        with pytest.raises(ValueError) as e:
            load(path)
        assert str(path) in str(e.value) and "unreadable" in str(e.value) and "weights_only" not in str(e.value)
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(data[: len(data) // 3])  # a resume finds a truncated checkpoint
    assert train_main(["--out", str(run), "--method", "dqn_cnn_e2e", "--steps", "10"]) == 2
    err = capsys.readouterr().err
    assert "checkpoint.pt: unreadable training checkpoint (truncated" in err and "Traceback" not in err
