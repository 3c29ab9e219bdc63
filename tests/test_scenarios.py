"""Shipped scenarios: the nets build, every ego and background route exists, signal plans
match netconvert's link order, and the scenario CLI (list / build / export) works with the
`sumo` binary."""
from __future__ import annotations

import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from sumo_bev import scenario
from sumo_bev.channels import TL_CHANNEL
from sumo_bev.netmap import NetMap
from sumo_bev.traffic import demand_routes

SCENARIOS = ["roundabout", "intersection5", "intersection4"]
SIGNALISED = {"intersection5": 26, "intersection4": 16}  # controlled links netconvert makes


def test_shipped_scenarios_are_listed():
    assert set(scenario.available()) == set(SCENARIOS)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", SCENARIOS)
def test_net_builds_and_names_only_existing_edges(name):
    sc = scenario.load(name)
    assert sc.name == name
    assert sc.net_file.is_file() and sc.net_file.suffix == ".xml"
    nm = NetMap.load(sc.net_file)
    spec = sc.spec
    for spot in spec.ego.starts + spec.ego.goals:
        assert nm.has_edge(spot.edge)
        assert 0 <= spot.pos - spot.jitter and spot.pos + spot.jitter <= nm.edge_length(spot.edge)
    for e in spec.traffic.entries + spec.traffic.exits:
        assert nm.has_edge(e)
    assert nm.tls_ids == (["C"] if name in SIGNALISED else [])
    assert len(nm.tls_links) == SIGNALISED.get(name, 0)


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_ego_start_goal_pair_is_routable(name):
    sc = scenario.load(name)
    nm = NetMap.load(sc.net_file)
    for start in sc.spec.ego.starts:
        for goal in sc.spec.ego.goals:
            edges = nm.shortest_route(start.edge, goal.edge)
            assert edges, f"{name}: no route {start.edge} -> {goal.edge}"
            assert edges[0] == start.edge and edges[-1] == goal.edge
            # the centre line the ego follows exists, goes through the junction and is long enough
            line, lanes = nm.route_centreline(edges)
            assert len(lanes) == len(edges)
            assert line.length >= nm.edge_length(edges[0]) + nm.edge_length(edges[-1])
            for i in range(len(edges) - 1):  # it runs through each junction, lane end to next lane start
                for point in (nm.lanes[lanes[i]].shape[-1], nm.lanes[lanes[i + 1]].shape[0]):
                    assert line.project(point[None])[0] < 0.5
            goal_xy, _ = nm.edge_point(lanes[-1], goal.pos)
            d, s, _ = line.project(goal_xy)
            assert d < 0.5 and s > nm.edge_length(edges[0])


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_traffic_entry_and_exit_has_a_route(name):
    sc = scenario.load(name)
    nm = NetMap.load(sc.net_file)
    entries, exits = sc.spec.traffic.entries, sc.spec.traffic.exits
    for a in entries:
        assert any(nm.shortest_route(a, b) for b in exits if a != b and not nm.is_reverse(a, b)), f"entry {a} reaches no exit"
    for b in exits:
        assert any(nm.shortest_route(a, b) for a in entries if a != b and not nm.is_reverse(a, b)), f"exit {b} is reached by no entry"
    routes = demand_routes(nm, entries, exits)
    # every entry/exit pair except the U-turn back up the same arm is served
    pairs = {(r[0], r[-1]) for r in routes}
    expected = {(a, b) for a in entries for b in exits if not nm.is_reverse(a, b)}
    assert pairs == expected


@pytest.mark.parametrize("name", sorted(SIGNALISED))
def test_signal_plan_matches_netconverts_link_order(name):
    """Each phase has one state character per link index, every approach gets green, and
    an approach's links always show one colour (the plans give whole approaches green)."""
    import sumolib

    sc = scenario.load(name)
    nm = NetMap.load(sc.net_file)
    n = SIGNALISED[name]
    assert sorted(link.index for link in nm.tls_links) == list(range(n))
    approach = {link.index: nm.lanes[link.from_lane].edge for link in nm.tls_links}
    net = sumolib.net.readNet(str(sc.net_file), withPrograms=True)
    (tl,) = net.getTrafficLights()
    phases = [ph.state for prog in tl.getPrograms().values() for ph in prog.getPhases()]
    assert phases
    green_somewhere = set()
    for state in phases:
        assert len(state) == n, f"{name}: phase {state!r} has {len(state)} characters for {n} links"
        by_approach = {}
        for i, ch in enumerate(state):
            by_approach.setdefault(approach[i], set()).add(TL_CHANNEL[ch])
            if TL_CHANNEL[ch] == "tl_green":
                green_somewhere.add(approach[i])
        for edge, colours in by_approach.items():
            assert len(colours) == 1, f"{name}: phase {state!r} shows {colours} on approach {edge}"
    assert green_somewhere == set(sc.spec.traffic.entries)


def test_intersection5_gives_one_protected_phase_per_approach():
    sc = scenario.load("intersection5")
    nm = NetMap.load(sc.net_file)
    import sumolib

    net = sumolib.net.readNet(str(sc.net_file), withPrograms=True)
    (tl,) = net.getTrafficLights()
    approach = {link.index: nm.lanes[link.from_lane].edge for link in nm.tls_links}
    for ph in next(iter(tl.getPrograms().values())).getPhases():
        green = {approach[i] for i, ch in enumerate(ph.state) if ch in "Gg"}
        assert len(green) <= 1, f"phase {ph.state} gives green to {green}"


@pytest.mark.timeout(120)
def test_build_is_cached_and_deterministic(tmp_path, monkeypatch):
    """Two independent builds (fresh caches) give the same network; a second build reuses the cache."""
    path = scenario.resolve("intersection4")
    spec = scenario.load_spec(path)
    outs = []
    for k in range(2):
        monkeypatch.setenv("SUMO_BEV_CACHE", str(tmp_path / f"cache{k}"))
        out = scenario.build_net(spec, path)
        assert str(out).startswith(str(tmp_path / f"cache{k}"))
        outs.append(out)
    strip = lambda p: re.sub(r"<!--.*?-->", "", p.read_text(), flags=re.S)
    assert strip(outs[0]) == strip(outs[1])
    mtime = outs[1].stat().st_mtime_ns
    assert scenario.build_net(spec, path) == outs[1]
    assert outs[1].stat().st_mtime_ns == mtime


# ---- CLI ------------------------------------------------------------------------------

def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "sumo_bev.scenario", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


@pytest.mark.timeout(120)
def test_cli_list():
    r = _cli("list")
    assert r.returncode == 0, r.stderr
    names = [line.split()[0] for line in r.stdout.splitlines() if line.strip()]
    assert sorted(names) == sorted(SCENARIOS)
    assert "roundabout" in r.stdout and "signalised" in r.stdout


@pytest.mark.timeout(120)
def test_cli_build_prints_the_net_file():
    r = _cli("build", "intersection4")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(scenario.load("intersection4").net_file)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", ["intersection4", "roundabout"])
def test_cli_export_runs_in_sumo(name, tmp_path):
    out = tmp_path / "export"
    r = _cli("export", name, str(out), "--vehicles", "20", "--aggressive", "0.5", "--duration", "60", "--seed", "1")
    assert r.returncode == 0, r.stderr
    cfg = out / f"{name}.sumocfg"
    assert cfg.is_file() and (out / f"{name}.net.xml").is_file() and (out / f"{name}.rou.xml").is_file()
    routes = ET.parse(out / f"{name}.rou.xml").getroot()
    types = {v.get("type") for v in routes.iter("vehicle")}
    assert types == {"bg_normal", "bg_aggressive"}
    summary = tmp_path / "summary.xml"
    run = subprocess.run([scenario.sumo_binary("sumo"), "-c", str(cfg), "--end", "20", "--no-step-log", "true",
                          "--summary-output", str(summary)], capture_output=True, text=True, timeout=120,
                         env=scenario.sumo_env())
    assert run.returncode == 0, run.stdout + run.stderr
    steps = ET.parse(summary).getroot().findall("step")
    assert float(steps[-1].get("time")) >= 19.9
    assert int(steps[-1].get("inserted")) > 0, "the exported demand put no vehicle into the network in 20 s"


def test_cli_export_unknown_scenario_fails_with_its_name(tmp_path):
    r = _cli("export", "no_such_scenario", str(tmp_path / "x"))
    assert r.returncode == 2
    assert "no_such_scenario" in r.stderr
    assert not (tmp_path / "x").exists()
