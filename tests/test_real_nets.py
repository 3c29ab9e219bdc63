"""Real networks as scenarios: the Braunschweig junction (``tools/game/bs3d/bs.net.xml``), the
Berlin OSM district (``tools/game/DRT/osm.net.xml``) and the raw Spreewaldring OSM file
(``tools/game/racing/spreewaldring.osm``), all found inside the installed SUMO package (skipped
with the reason where absent). Scenarios are written by ``python -m sumo_bev.scenario new``;
routes, drawing and loading go by vehicle class; every failure is a named error."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import sumo_bev
from sumo_bev import scenario
from sumo_bev.scenario import cli as scenario_cli
from sumo_bev.drivers import RuleDriver
from sumo_bev.netmap import NetMap
from sumo_bev.scenario import ScenarioError
from sumo_bev.traffic import demand_routes, network_capacity

pytestmark = pytest.mark.usefixtures("one_simulation")

GAME = Path(scenario.sumo_home()) / "tools" / "game"
BS = GAME / "bs3d" / "bs.net.xml"
DRT = GAME / "DRT" / "osm.net.xml"
RING = GAME / "racing" / "spreewaldring.osm"


def _need(p: Path) -> Path:
    if not p.is_file():
        pytest.skip(f"{p} is not in the installed SUMO package")
    return p


def _new(out: Path, *args) -> Path:
    assert scenario_cli.main(["new", *args, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def bs_yaml(tmp_path_factory):
    return _new(tmp_path_factory.mktemp("bs") / "bs.yaml", "--net", str(_need(BS)), "--tls", "fixed")


@pytest.fixture(scope="module")
def drt_yaml(tmp_path_factory):
    return _new(tmp_path_factory.mktemp("drt") / "drt.yaml", "--net", str(_need(DRT)))


@pytest.fixture(scope="module")
def drt_crop_yaml(tmp_path_factory):
    return _new(tmp_path_factory.mktemp("drtc") / "drt_crop.yaml", "--net", str(_need(DRT)), "--crop", "400")


def _episodes(path, driver: str, vehicles: int, n: int, **kw) -> int:
    """Goals reached in `n` episodes of a reference driver (seeds 1000...)."""
    env = sumo_bev.make(str(path), vehicles=vehicles, control="speed" if driver == "rule" else "full", **kw)
    goals = 0
    try:
        for k in range(n):
            env.reset(seed=1000 + k)
            d = None
            if driver == "rule":
                d = RuleDriver()
                d.attach(env)
            else:
                env.drive_by_sumo()
            while True:
                _, _, term, trunc, info = env.step(d.act(env) if d else 0)
                if term or trunc:
                    goals += bool(info["events"]["goal_reached"])
                    break
    finally:
        env.close()
    return goals


# ---- scenario new ---------------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_new_on_braunschweig_writes_a_scenario_the_rule_driver_finishes(bs_yaml):
    text = bs_yaml.read_text()
    spec = yaml.safe_load(text)
    assert "'23204862'" in text, "numeric OSM edge ids are quoted"
    assert spec["net"]["netconvert_args"][0] == "--tls.rebuild"
    assert spec["net"]["net_file"] == "${SUMO_HOME}/tools/game/bs3d/bs.net.xml"
    assert len(spec["ego"]["goals"]) == 3 and len(spec["traffic"]["entries"]) == 4
    assert _episodes(bs_yaml, "rule", 10, 5) == 5


@pytest.mark.timeout(120)
def test_new_on_a_crop_of_the_osm_district_drivers_reach_the_goal_at_50_vehicles(drt_crop_yaml):
    assert _episodes(drt_crop_yaml, "rule", 50, 2) == 2
    assert _episodes(drt_crop_yaml, "autopilot", 50, 2) == 2


def test_list_shows_junctions_with_their_approaches(capsys):
    assert scenario_cli.main(["new", "--net", str(_need(BS)), "--list"]) == 0
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert first.startswith("'cluster_104171179_28142770_28298581_28298587'") and "traffic_light (4 approaches)" in first
    assert "from '166445405' (2 lane(s)): " in out and "straight -> '23204862'" in out


@pytest.mark.timeout(60)
def test_raw_osm_raceway_for_vip_only_is_a_named_error(tmp_path, capsys):
    assert scenario_cli.main(["new", "--osm", str(_need(RING)), "--out", str(tmp_path / "ring.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: spreewaldring.osm: no car scenario can be made")
    assert "admit only vip" in err and "Traceback" not in err
    assert not (tmp_path / "ring.yaml").exists()


@pytest.mark.parametrize("args, message", [
    (["--junction", "nowhere"], "no junction 'nowhere'"),
    (["--through", "166445405,29136063#0"], "cannot go on to '29136063#0'"),
    (["--through", "23204862,x"], "is not an approach"),
    (["--through", "oops"], "expected IN,OUT"),
])
def test_new_bad_choices_are_named_errors(tmp_path, capsys, args, message):
    assert scenario_cli.main(["new", "--net", str(_need(BS)), *args, "--out", str(tmp_path / "x.yaml")]) == 2
    assert message in capsys.readouterr().err


# ---- vehicle classes --------------------------------------------------------------------------

def test_routes_use_only_lanes_cars_may_drive(drt_yaml):
    sc = scenario.load(drt_yaml)
    nm = NetMap.load(sc.net_file)
    for r in demand_routes(nm, sc.spec.traffic.entries, sc.spec.traffic.exits):
        assert all(not e.startswith(":") and nm.edge_allows(e) for e in r)
    # the pair from the issue: a car route must not run over walking areas
    if nm.has_edge("142575674#0"):
        r = nm.shortest_route("142575674#0", sc.spec.traffic.exits[0])
        assert r is None or all(nm.edge_allows(e) for e in r)


@pytest.mark.timeout(120)
def test_footpaths_are_not_drawn_and_not_counted(drt_crop_yaml):
    env = sumo_bev.make(str(drt_crop_yaml), vehicles=0)
    try:
        nm, static = env.nm, env.renderer.static
        car = np.concatenate([ln.shape for ln in nm.lanes.values() if ln.allows("passenger")])
        far_foot = []
        for ln in nm.lanes.values():
            if ln.internal or ln.allows("passenger") or "pedestrian" not in ln.allowed:
                continue
            mid = ln.shape[len(ln.shape) // 2]
            if np.min(np.hypot(*(car - mid).T)) > 15:
                far_foot.append(mid)
        h, w = static.road.shape
        inside = [p for p in far_foot if 0 <= (p[0] - static.x0) / static.mpp < w and 0 <= (static.y1 - p[1]) / static.mpp < h]
        assert inside, "the map holds footpaths away from car roads"
        assert not any(static.on_road(*p) for p in inside), "a footpath is drawn as road"
        every_lane = sum(float(np.sum(np.hypot(*np.diff(ln.shape, axis=0).T))) for ln in nm.lanes.values() if not ln.internal)
        assert network_capacity(nm) < every_lane // 7.0, "the capacity counts only the lanes cars may use"
    finally:
        env.close()


def _yaml(tmp_path, net_path: Path, **over) -> Path:
    data = {"name": "hand", "net": {"net_file": str(net_path)},
            "ego": {"starts": [{"edge": "166445405", "pos": 10.0}], "goals": [{"edge": "23204862", "pos": 50.0}]},
            "traffic": {"entries": ["166445405"], "exits": ["23204862"]}}
    for k, v in over.items():
        data[k] = v if not isinstance(v, dict) else {**data[k], **v}
    p = tmp_path / "hand.yaml"
    p.write_text(yaml.safe_dump(data).replace("'23204862'", "23204862").replace("'166445405'", "166445405"))
    return p


def test_numeric_edge_ids_may_be_unquoted(tmp_path):
    p = _yaml(tmp_path, _need(BS))
    assert "edge: 23204862" in p.read_text()
    sc = scenario.load(p)
    assert sc.spec.ego.goals[0].edge == "23204862" and sc.spec.traffic.entries == ["166445405"]


def test_a_start_on_a_sidewalk_is_a_named_error(tmp_path):
    nm = NetMap.load(_need(BS))
    walk = next(e for e in sorted({ln.edge for ln in nm.lanes.values() if not ln.internal})
                if not nm.edge_allows(e) and "pedestrian" in nm.edge_classes(e))
    p = _yaml(tmp_path, BS, ego={"starts": [{"edge": walk, "pos": 1.0}]})
    with pytest.raises(ScenarioError, match=rf"ego.starts\[0\] is edge '{walk}', whose lanes admit no passenger"):
        scenario.load(p)
    p = _yaml(tmp_path, BS, traffic={"exits": [walk]})
    with pytest.raises(ScenarioError, match=rf"traffic.exits\[0\] is edge '{walk}'"):
        scenario.load(p)


def test_tls_beside_net_file_is_used_and_a_missing_one_named(tmp_path):
    import sumolib

    p = _yaml(tmp_path, _need(BS), net={"tls": "missing.tll.xml"})
    with pytest.raises(ScenarioError, match="net.tls file not found"):
        scenario.load(p)
    tl = "cluster_104171179_28142770_28298581_28298587"
    (tmp_path / "fixed.tll.xml").write_text(
        f'<tlLogics>\n    <tlLogic id="{tl}" type="static" programID="mine" offset="0">\n'
        f'        <phase duration="20" state="rrrrrGGGggrrrrrGGGgg"/>\n        <phase duration="3" state="rrrrryyyyyrrrrryyyyy"/>\n'
        f'        <phase duration="20" state="GGGggrrrrrGGGggrrrrr"/>\n        <phase duration="3" state="yyyyyrrrrryyyyyrrrrr"/>\n'
        f'    </tlLogic>\n</tlLogics>\n')
    sc = scenario.load(_yaml(tmp_path, BS, net={"net_file": str(BS), "tls": "fixed.tll.xml"}))
    assert sc.net_file != BS
    progs = sumolib.net.readNet(str(sc.net_file), withPrograms=True).getTLS(tl).getPrograms()
    assert list(progs) == ["mine"] and [float(ph.duration) for ph in progs["mine"].getPhases()] == [20, 3, 20, 3]


def test_other_vehicle_class_is_checked_at_env_build(drt_crop_yaml):
    with pytest.raises(ScenarioError, match=r"ego.starts\[0\] is edge '40191606#0', whose lanes admit no rail vehicle"):
        sumo_bev.make(str(drt_crop_yaml), vehicles=0, ego={"vclass": "rail"})
    with pytest.raises(ScenarioError, match=r"traffic.entries\[0\] is edge '-152839428', whose lanes admit no rail"):
        sumo_bev.make(str(drt_crop_yaml), vehicles=0, traffic={"vclass": "rail"})


# ---- any size of network ----------------------------------------------------------------------

@pytest.mark.timeout(120)
@pytest.mark.parametrize("px", [64, 128])
def test_city_extract_static_map_is_cropped_to_the_ego_reach(drt_yaml, px):
    from sumo_bev.raster import MAX_STATIC_PIXELS
    from sumo_bev.region import CROP_ABOVE_PIXELS

    env = sumo_bev.make(str(drt_yaml), vehicles=0, bev={"height": px, "width": px})
    try:
        h, w = env.renderer.static.road.shape
        assert h * w <= max(CROP_ABOVE_PIXELS, MAX_STATIC_PIXELS)
        x0, y0, x1, y1 = env.nm.bounds
        mpp = env.renderer.static.mpp
        assert h * w < 0.25 * ((x1 - x0) / mpp) * ((y1 - y0) / mpp)
        obs, _ = env.reset(seed=3)
        assert obs[0].any(), "the road is drawn around the ego"
    finally:
        env.close()
    assert _episodes(drt_yaml, "rule", 10, 1, bev={"height": px, "width": px}) == 1


# ---- the pipeline on a real junction ------------------------------------------------------------

@pytest.mark.timeout(240)
def test_dataset_builds_on_real_junctions_and_the_vae_trains_on_it(bs_yaml, drt_crop_yaml, tmp_path):
    from sumo_bev.dataset import DatasetConfig, build
    from training.vae.config import make_config
    from training.vae.train import train

    cfg = DatasetConfig(scenarios=[str(bs_yaml), str(drt_crop_yaml)], episodes_per_shard=1, vehicles=10,
                        episode_s=8.0, warmup_s=5.0, frame_every=4, frames=1)
    man = build(tmp_path / "ds", cfg, workers=1, progress=False, max_shards=2)
    assert len(man["shards"]) == 2 and man["frames"] > 0
    summary = train(make_config("cpu", data=str(tmp_path / "ds"), channels=4, latent_dim=4, batch_size=4,
                                val_fraction=0.5, device="cpu", progress=False, sample_frames=1, val_max_frames=8,
                                log_every=1, amp="fp32", channels_last="off", threads=1, max_steps=2),
                    tmp_path / "vae")
    assert summary["steps"] == 2 and (tmp_path / "vae" / "vae.pt").is_file()


@pytest.mark.timeout(120)
def test_osm_file_to_first_episode(tmp_path):
    """A hand-written OSM crossing (tests/data/cross.osm: a signal node, four roads, a footway) through netconvert's
    OSM import: the footway is dropped, the signal kept, and the rule driver finishes the scenario."""
    osm = tmp_path / "cross.osm"
    osm.write_text((Path(__file__).parent / "data" / "cross.osm").read_text())
    y = _new(tmp_path / "cross.yaml", "--osm", str(osm))
    spec = yaml.safe_load(y.read_text())
    assert spec["net"] == {"osm": "cross.osm"} and "signalised" in spec["description"]
    sc = scenario.load(y)
    nm = NetMap.load(sc.net_file)
    assert nm.tls_ids == ["1"] and not any("pedestrian" in ln.allowed and not ln.allows("passenger")
                                           for ln in nm.lanes.values() if not ln.internal)
    assert _episodes(y, "rule", 10, 2) == 2
