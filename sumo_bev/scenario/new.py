"""``python -m sumo_bev.scenario new``: a scenario YAML for one junction of any SUMO net or OSM file.

From a built net (``--net X.net.xml``) or an OpenStreetMap file (``--osm X.osm``, built with
:data:`OSM_NETCONVERT_ARGS`) and a junction (``--junction ID``; default the signalised junction
with the most approaches a car may use) it writes a scenario YAML (``--out PATH``) that names
the sources relative to the YAML, or to ``${SUMO_HOME}`` for files of the SUMO package (nothing
is copied):

- ego: one start ~:data:`START_BEFORE_M` before the stop line of one approach, and one goal
  ~:data:`GOAL_BEYOND_M` past the junction per turn direction (straight, left, right) of that
  approach, or exactly the pair ``--through IN,OUT``;
- traffic: an entry ~:data:`ENTRY_BEFORE_M` up every approach and an exit ~:data:`EXIT_BEYOND_M`
  down every leaving road;
- episode: long enough for SUMO's own driver at :data:`PLANNED_SPEED` plus a full signal cycle
  and :data:`SPARE_S` (see :func:`episode_length`);
- signals: the net's own programs, or ``--tls fixed`` rebuilds fixed-time ones (netconvert
  ``--tls.rebuild``), for nets whose programs never change (game nets hold one phase 1000 s).

``--crop M`` (built nets) keeps only the edges within M metres of the junction (netconvert
``--keep-edges.in-boundary``), for city extracts. ``--list`` prints the junctions with their
approaches instead. Distances are measured along edges (metres, internal lanes not counted).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from ..netmap import DEFAULT_VCLASS
from ..config import from_dict
from ..region import ego_span
from . import SUMO_HOME_VAR, ScenarioError, Spot, sumo_home

START_BEFORE_M = 150.0
"""Ego start: metres before the stop line (less where the approach is shorter)."""
START_JITTER_M = 5.0
"""Ego start: drawn uniformly within ± this many metres (less near an edge end)."""
GOAL_BEYOND_M = 100.0
"""Ego goal: metres past the junction along the leaving road (less where it is shorter)."""
ENTRY_BEFORE_M = 250.0
"""Background entries: the edge this far up each approach (or the farthest one the approach has)."""
EXIT_BEYOND_M = 150.0
"""Background exits: the edge this far down each leaving road (or the farthest one)."""
PLANNED_SPEED = 5.0
"""m/s: the average speed the episode length plans for (city driving with a stop)."""
SPARE_S = 30.0
"""Seconds the episode length leaves beyond the planned drive and one signal cycle."""
WARMUP_S = 40.0
"""Seconds of background traffic before the ego enters."""
EDGE_END_M = 5.0
"""Spots stay this many metres inside their edge."""
LONG_PHASE_S = 300.0
"""A signal phase at least this long (s) gets a note suggesting --tls fixed."""
SIGNAL_TYPES = ("traffic_light", "traffic_light_right_on_red", "traffic_light_unregulated")
TLS_FIXED_ARGS = ["--tls.rebuild", "--tls.default-type", "static"]
"""netconvert options of ``--tls fixed``: every signal gets a new fixed-time programme (SUMO's default phases)."""
TURNS = {"s": "straight", "l": "left", "r": "right", "L": "left", "R": "right"}


class NewScenarioError(ScenarioError):
    """No scenario can be made from the given net and junction; the message says why."""


@dataclass
class Approach:
    """One road into the junction: its last edge and where cars may go from it."""

    edge: str
    lanes: int
    name: str
    outs: dict[str, str]
    """Leaving edge -> turn direction ('straight', 'left', 'right')."""


def approaches(nm, node_id: str, vclass: str = DEFAULT_VCLASS) -> list[Approach]:
    """The edges into junction `node_id` a `vclass` vehicle may drive through it from, with their turns."""
    net = nm.sumolib_net
    node = net.getNode(node_id)
    out = []
    for e in node.getIncoming():
        if e.getFunction() != "" or not e.allows(vclass):
            continue
        outs = {}
        for nxt, conns in e.getAllowedOutgoing(vclass).items():
            for c in conns:
                d = TURNS.get(c.getDirection())
                if d is not None and nxt.getID() not in outs:
                    outs[nxt.getID()] = d
        if outs:
            out.append(Approach(e.getID(), sum(ln.allows(vclass) for ln in e.getLanes()), e.getName() or "", outs))
    return sorted(out, key=lambda a: a.edge)


def junctions(nm, vclass: str = DEFAULT_VCLASS) -> list[tuple[str, str, list[Approach]]]:
    """(junction id, type, approaches) of every junction where roads to 3+ other junctions meet for `vclass` and
    some approach leads through; signalised ones first, then by number of approaches (most first), then id."""
    rows = []
    for n in nm.sumolib_net.getNodes():
        arms = {e.getFromNode().getID() for e in n.getIncoming() if e.getFunction() == "" and e.allows(vclass)}
        arms |= {e.getToNode().getID() for e in n.getOutgoing() if e.getFunction() == "" and e.allows(vclass)}
        if len(arms - {n.getID()}) < 3:
            continue
        aps = approaches(nm, n.getID(), vclass)
        if aps:
            rows.append((n.getID(), n.getType(), aps))
    return sorted(rows, key=lambda r: (r[1] not in SIGNAL_TYPES, -len(r[2]), r[0]))


def _chain(nm, edge: str, length_m: float, upstream: bool, vclass: str) -> list[str]:
    """Edges from `edge` along the road (up- or downstream) until `length_m` metres are covered: the straightest
    connection for `vclass` at each junction, never back the same road, never an edge twice."""
    net = nm.sumolib_net
    chain, cur, acc = [edge], net.getEdge(edge), nm.edge_length(edge)
    while acc < length_m:
        if upstream:
            cands = [(p, c) for p, conns in cur.getIncoming().items() for c in conns
                     if p.getFunction() == "" and c.getFromLane().allows(vclass) and c.getToLane().allows(vclass)
                     and c.allows(vclass)]
        else:
            cands = [(n, c) for n, conns in cur.getAllowedOutgoing(vclass).items() for c in conns]
        cands = [(e, c) for e, c in cands if e.getID() not in chain and not nm.is_reverse(e.getID(), cur.getID())
                 and c.getDirection() in TURNS]
        if not cands:
            break
        nxt = min(cands, key=lambda ec: (ec[1].getDirection() != "s", ec[0].getID()))[0]
        chain.append(nxt.getID())
        acc += nxt.getLength()
        cur = nxt
    return chain


def _spot_before(nm, chain: list[str], dist_m: float) -> dict:
    """The spot `dist_m` metres before the end of chain[0], walking up the chain (chain[0] is nearest)."""
    acc = 0.0
    for e in chain:
        length = nm.edge_length(e)
        if acc + length >= dist_m or e == chain[-1]:
            pos = min(max(length - (dist_m - acc), EDGE_END_M), max(length - EDGE_END_M, 0.0))
            jitter = min(START_JITTER_M, pos, max(length - pos, 0.0)) if length > 2 * EDGE_END_M else 0.0
            return {"edge": e, "pos": round(pos, 1), "jitter": round(jitter, 1)}
        acc += length
    raise AssertionError("unreachable")


def _spot_beyond(nm, chain: list[str], dist_m: float) -> dict:
    """The spot `dist_m` metres after the start of chain[0], walking down the chain."""
    acc = 0.0
    for e in chain:
        length = nm.edge_length(e)
        if acc + length >= dist_m or e == chain[-1]:
            pos = min(max(dist_m - acc, EDGE_END_M), max(length - EDGE_END_M, 0.0))
            return {"edge": e, "pos": round(pos, 1), "jitter": 0.0}
        acc += length
    raise AssertionError("unreachable")


def _far_edge(nm, chain: list[str], dist_m: float) -> str:
    """The first edge of `chain` at which `dist_m` metres are covered (or the last one)."""
    acc = 0.0
    for e in chain:
        acc += nm.edge_length(e)
        if acc >= dist_m:
            return e
    return chain[-1]


def cycle_s(net_file: Path, tls_ids: list[str]) -> tuple[float, float]:
    """(longest signal cycle, longest single phase), seconds, among `tls_ids` in the net's programmes (0, 0 without)."""
    import sumolib

    net = sumolib.net.readNet(str(net_file), withPrograms=True)
    cycle = phase = 0.0
    for t in tls_ids:
        for prog in net.getTLS(t).getPrograms().values():
            durations = [float(p.duration) for p in prog.getPhases()]
            cycle, phase = max(cycle, sum(durations)), max([phase, *durations])
    return cycle, phase


def episode_length(route_m: float, cycle: float) -> float:
    """Seconds: the route at PLANNED_SPEED, one full signal cycle of waiting (capped at 120 s) and SPARE_S,
    rounded up to 10 s."""
    return float(10 * math.ceil((route_m / PLANNED_SPEED + min(cycle, 120.0) + SPARE_S) / 10))


def no_car_reason(nm, vclass: str) -> str:
    """Why no junction of the net serves `vclass`: how many lanes admit it and what the other lanes admit."""
    counts: dict[frozenset, int] = {}
    for ln in nm.lanes.values():
        if not ln.internal:
            counts[ln.allowed] = counts.get(ln.allowed, 0) + 1
    car = sum(n for k, n in counts.items() if vclass in k)
    other = sorted(((k, n) for k, n in counts.items() if vclass not in k), key=lambda kv: -kv[1])[:3]
    seen = "; ".join(f"{n} lane(s) admit only {', '.join(sorted(k)) or 'no class'}" for k, n in other)
    return (f"{car} of its {sum(counts.values())} lanes admit {vclass} vehicles and no junction joins three or more "
            f"roads a {vclass} may drive" + (f" (of the others, {seen})" if seen else ""))


def pick_junction(nm, junction: str | None, vclass: str, net_label: str) -> str:
    """`junction` checked to exist, or the signalised junction with the most `vclass` approaches."""
    if junction is not None:
        if not nm.sumolib_net.hasNode(junction):
            raise NewScenarioError(f"{net_label}: no junction {junction!r} in the net (see --list)")
        return junction
    rows = junctions(nm, vclass)
    signalised = [r for r in rows if r[1] in SIGNAL_TYPES]
    if signalised:
        return signalised[0][0]
    if not rows:
        raise NewScenarioError(f"{net_label}: no car scenario can be made: {no_car_reason(nm, vclass)}")
    raise NewScenarioError(f"{net_label}: no signalised junction a {vclass} vehicle may drive through "
                           f"({len(rows)} unsignalised ones, e.g. {rows[0][0]!r}): pass --junction ID to "
                           f"use one of them (see --list)")


def make_spec(nm, name: str, net: dict, junction: str | None = None, through: tuple[str, str] | None = None,
              vclass: str = DEFAULT_VCLASS, net_label: str = "") -> tuple[dict, float]:
    """(the scenario as a YAML-ready dict (see the module docstring), the longest phase (s) of its signals);
    NewScenarioError says why none can be made."""
    junction = pick_junction(nm, junction, vclass, net_label)
    aps = approaches(nm, junction, vclass)
    if len(aps) < 2:
        raise NewScenarioError(f"{net_label}: junction {junction!r} has {len(aps)} approach(es) a {vclass} vehicle "
                               f"may drive through; a scenario needs 2 or more (see --list)")
    by_edge = {a.edge: a for a in aps}
    if through is not None:
        a_in, a_out = through
        if a_in not in by_edge:
            raise NewScenarioError(f"{net_label}: --through: edge {a_in!r} is not an approach of junction {junction!r} "
                                   f"(approaches: {', '.join(by_edge)})")
        if a_out not in by_edge[a_in].outs:
            raise NewScenarioError(f"{net_label}: --through: from {a_in!r} a {vclass} vehicle cannot go on to "
                                   f"{a_out!r} (it may take: {', '.join(by_edge[a_in].outs)})")
        ego_in, goals_out = a_in, [a_out]
    else:
        def score(a):
            reach = sum(nm.edge_length(e) for e in _chain(nm, a.edge, START_BEFORE_M, True, vclass))
            return (-len(set(a.outs.values())), -min(reach, START_BEFORE_M), -a.lanes, a.edge)

        ap = min(aps, key=score)
        ego_in = ap.edge
        per_dir: dict[str, str] = {}
        for out_edge, d in sorted(ap.outs.items()):
            per_dir.setdefault(d, out_edge)
        goals_out = [per_dir[d] for d in ("straight", "left", "right") if d in per_dir]
    start = _spot_before(nm, _chain(nm, ego_in, START_BEFORE_M, True, vclass), START_BEFORE_M)
    goals = []   # (spot, route, turn)
    for g in goals_out:
        spot = _spot_beyond(nm, _chain(nm, g, GOAL_BEYOND_M, False, vclass), GOAL_BEYOND_M)
        route = nm.shortest_route(start["edge"], spot["edge"], vclass)
        if route and ego_in in route and g in route:   # the route goes through the junction
            goals.append((spot, route, by_edge[ego_in].outs[g]))
    if not goals:
        raise NewScenarioError(f"{net_label}: from approach {ego_in!r} of junction {junction!r} no shortest route "
                               f"leads through the junction to {', '.join(goals_out)}; try --through IN,OUT")
    outs = sorted({o for a in aps for o in a.outs})
    entries = sorted({_far_edge(nm, _chain(nm, a.edge, ENTRY_BEFORE_M, True, vclass), ENTRY_BEFORE_M) for a in aps})
    exits = sorted({_far_edge(nm, _chain(nm, o, EXIT_BEYOND_M, False, vclass), EXIT_BEYOND_M) for o in outs})
    st = from_dict(Spot, start)
    route_m = max(span[2] - span[1] for span in (ego_span(nm, st, from_dict(Spot, g), vclass) for g, _, _ in goals))
    tls_ids = sorted({ln.tls for ln in nm.tls_links if nm.lanes[ln.from_lane].edge in by_edge})
    cycle, phase = cycle_s(nm.net_file, tls_ids) if tls_ids else (0.0, 0.0)
    length = episode_length(route_m, cycle)
    return {
        "name": name,
        "description": f"junction {junction} of {net_label} ({len(aps)} approaches, "
                       f"{'no signals' if not tls_ids else 'signalised' if tls_ids == [junction] else 'signals ' + ', '.join(tls_ids)}"
                       f"); ego from {ego_in} "
                       f"({', '.join(t for _, _, t in goals)})",
        "net": net,
        "ego": {"starts": [start], "goals": [s for s, _, _ in goals]},
        "traffic": {"entries": entries, "exits": exits},
        "episode": {"length_s": length, "warmup_s": WARMUP_S},
    }, phase


def crop_args(nm, junction: str, radius_m: float) -> list[str]:
    """netconvert options keeping the edges within `radius_m` metres (a square) of a junction's centre."""
    x, y = nm.sumolib_net.getNode(junction).getCoord()[:2]
    return ["--keep-edges.in-boundary", f"{x - radius_m:.1f},{y - radius_m:.1f},{x + radius_m:.1f},{y + radius_m:.1f}",
            "--remove-edges.isolated"]


def list_junctions(nm, vclass: str = DEFAULT_VCLASS) -> str:
    """One block per junction with 2+ approaches: id, type, and each approach with its turns."""
    lines = []
    for jid, typ, aps in junctions(nm, vclass):
        lines.append(f"{jid!r:24s} {typ} ({len(aps)} approaches)")
        for a in aps:
            turns = ", ".join(f"{d} -> {o!r}" for o, d in sorted(a.outs.items()))
            lines.append(f"    from {a.edge!r} ({a.lanes} lane(s){', ' + a.name if a.name else ''}): {turns}")
    return "\n".join(lines)


def new(out: Path, net: str | None = None, osm: str | None = None, junction: str | None = None,
        through: str | None = None, tls: str = "keep", crop_m: float | None = None, list_only: bool = False,
        vclass: str = DEFAULT_VCLASS) -> str:
    """Write the scenario YAML to `out` (or, list_only, return the junction list); returns what to print."""
    from ..atomic import write_text
    from ..netmap import NetMap
    from . import Scenario, _check_against_net, build_net, from_dict_spec

    if (net is None) == (osm is None):
        raise NewScenarioError("give exactly one of --net X.net.xml or --osm X.osm")
    src = Path(net or osm).resolve()
    if not src.is_file():
        raise NewScenarioError(f"{'--net' if net else '--osm'}: file not found: {src}")
    if tls not in ("keep", "fixed"):
        raise NewScenarioError(f"--tls: expected 'keep' or 'fixed', got {tls!r}")
    out = Path(out).resolve()
    if out.suffix not in (".yaml", ".yml"):
        raise NewScenarioError(f"--out: {out} must end in .yaml")
    home = Path(sumo_home()).resolve()
    rel = (SUMO_HOME_VAR + "/" + src.relative_to(home).as_posix() if src.is_relative_to(home)
           else os.path.relpath(src, out.parent))
    netspec: dict = {"net_file": rel} if net else {"osm": rel}
    args = list(TLS_FIXED_ARGS) if tls == "fixed" else []
    name = out.stem

    def built(netspec_: dict) -> NetMap:
        spec = from_dict_spec({"name": name, "net": netspec_, "ego": {"starts": [], "goals": []},
                               "traffic": {"entries": [], "exits": []}})
        try:
            return NetMap.load(build_net(spec, out))
        except ScenarioError as e:
            raise NewScenarioError(str(e)) from None

    if args:
        netspec["netconvert_args"] = args
    nm = built(netspec)
    label = src.name
    if list_only:
        return list_junctions(nm, vclass) or f"{label}: {no_car_reason(nm, vclass)}"
    if crop_m is not None:
        if osm is not None:
            raise NewScenarioError("--crop works on a built net: build the OSM file first (scenario new --osm ... "
                                   "writes a YAML; `scenario build` prints its net) and pass that net with --net")
        if not crop_m > 0:
            raise NewScenarioError(f"--crop: expected metres > 0, got {crop_m}")
        junction = pick_junction(nm, junction, vclass, label)
        netspec["netconvert_args"] = args + crop_args(nm, junction, crop_m)
        nm = built(netspec)
    pair = None
    if through is not None:
        parts = [p.strip() for p in through.split(",")]
        if len(parts) != 2 or not all(parts):
            raise NewScenarioError(f"--through: expected IN,OUT (two edge ids), got {through!r}")
        pair = (parts[0], parts[1])
    spec, phase = make_spec(nm, name, netspec, junction, pair, vclass, label)
    import yaml

    opts = [("--junction", junction), ("--through", through), ("--tls", "fixed" if tls == "fixed" else None),
            ("--crop", f"{crop_m:g}" if crop_m is not None else None)]
    header = (f"# written by: python -m sumo_bev.scenario new {'--net' if net else '--osm'} {rel}"
              + "".join(f" {k} {v}" for k, v in opts if v is not None) + f" --out {out.name}\n")
    text = header + yaml.safe_dump(spec, sort_keys=False, width=1000)
    check = Scenario(from_dict_spec(yaml.safe_load(text)), out, nm.net_file)
    _check_against_net(check)   # what load() will check, before anything is written
    write_text(out, text)
    note = (f"\nnote: a signal of this junction holds one phase for {phase:.0f} s, so episodes may never see it "
            f"change: consider --tls fixed" if tls == "keep" and phase >= LONG_PHASE_S else "")
    return f"wrote {out}" + note
