"""Scenarios: a YAML file naming a SUMO network (plain XML sources or a built .net.xml),
ego start/goal sets, background spawn/exit edges and episode timing.

Paths inside a scenario YAML are relative to the YAML file (or start with ``${SUMO_HOME}``, the
installed SUMO package). Built networks are cached
under ``$SUMO_BEV_CACHE`` (default ``~/.cache/sumo-bev``), keyed by a hash of the sources,
netconvert options and SUMO version, and written atomically.

CLI::

    python -m sumo_bev.scenario list
    python -m sumo_bev.scenario build NAME|PATH
    python -m sumo_bev.scenario export NAME|PATH DIR [--vehicles N] [--aggressive P]
    python -m sumo_bev.scenario new (--net X.net.xml | --osm X.osm) --out PATH.yaml [--junction ID]
        [--through IN,OUT] [--tls keep|fixed] [--crop M] [--list]
"""
from __future__ import annotations

import hashlib
import math
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from ..config import ConfigError, from_dict, load_yaml, need

import sumo_nets

NETS_DIR = Path(sumo_nets.__file__).resolve().parent

OSM_NETCONVERT_ARGS = ["--geometry.remove", "--ramps.guess", "--junctions.join", "--tls.guess-signals",
                       "--tls.discard-simple", "--tls.join", "--roundabouts.guess", "--remove-edges.isolated",
                       "--remove-edges.by-vclass", "pedestrian,bicycle,tram,rail_urban,rail,rail_electric,rail_fast,ship",
                       "--no-turnarounds"]
"""netconvert options for an OSM file: SUMO's recommendation for OSM imports (geometry cleaned, ramps, signals
and junction clusters guessed and joined), edges only walkers, cycles, trains or ships may use dropped."""


class ScenarioError(ValueError):
    """A scenario name, file or network is invalid; the message names it."""


@dataclass
class NetSpec:
    """Network sources. Either `net_file` (an already built SUMO net) or plain XML sources.

    With `net_file`, a `tls` file or `netconvert_args` rebuild the net through netconvert
    (``--sumo-net-file``; cached like a plain build): `tls` then replaces the net's signal programs.
    """

    net_file: str | None = None
    osm: str | None = None
    """An OpenStreetMap file, built with OSM_NETCONVERT_ARGS (+ netconvert_args)."""
    nodes: str | None = None
    edges: str | None = None
    connections: str | None = None
    tls: str | None = None
    """Signal programs (.tll.xml): one state character per link index."""
    netconvert_args: list[str] = field(default_factory=list)


EdgeId = str | int
"""An edge id in a scenario YAML: OSM-derived ids such as 23204862 may be written unquoted (read as text)."""


@dataclass
class Spot:
    """A position on an edge: `pos` metres from the edge start, drawn uniformly in ±`jitter`."""

    edge: EdgeId
    pos: float
    jitter: float = 0.0

    def __post_init__(self):
        self.edge = str(self.edge)

    def validate(self, where=""):
        need(math.isfinite(self.pos) and self.pos >= 0, where, "pos", f"must be a finite number of metres >= 0, got {self.pos}")
        need(math.isfinite(self.jitter) and self.jitter >= 0, where, "jitter", f"must be >= 0 metres, got {self.jitter}")
        need(self.pos - self.jitter >= 0, where, "jitter", f"pos - jitter = {self.pos - self.jitter:g} m is before the edge start")


@dataclass
class EgoSpec:
    starts: list[Spot]
    goals: list[Spot]


@dataclass
class SpawnSpec:
    """Background vehicles enter on `entries` and leave on `exits` (routes between every routable pair)."""

    entries: list[EdgeId]
    exits: list[EdgeId]

    def __post_init__(self):
        self.entries, self.exits = [str(e) for e in self.entries], [str(e) for e in self.exits]


@dataclass
class EpisodeSpec:
    length_s: float = 60.0
    """Episode time limit, seconds."""
    warmup_s: float = 30.0
    """Traffic runs this long before the ego enters, so the net is in a steady state."""

    def validate(self, where=""):
        need(0 < self.length_s < 1e6, where, "length_s", f"must be in (0, 1e6) seconds, got {self.length_s}")
        need(0 <= self.warmup_s < 1e6, where, "warmup_s", f"must be in [0, 1e6) seconds, got {self.warmup_s}")


@dataclass
class ScenarioSpec:
    name: str
    net: NetSpec
    ego: EgoSpec
    traffic: SpawnSpec
    episode: EpisodeSpec = field(default_factory=EpisodeSpec)
    description: str = ""


@dataclass
class Scenario:
    """A loaded scenario: its spec, the YAML it came from and the built network file."""

    spec: ScenarioSpec
    yaml_path: Path
    net_file: Path

    @property
    def name(self) -> str:
        return self.spec.name


def sumo_home() -> str:
    import sumo

    return sumo.SUMO_HOME


def sumo_binary(name: str) -> str:
    exe = Path(sumo_home()) / "bin" / name
    if not exe.exists():
        raise ScenarioError(f"SUMO binary {name!r} not found under {exe.parent}; is eclipse-sumo installed?")
    return str(exe)


def sumo_env() -> dict:
    env = dict(os.environ)
    env["SUMO_HOME"] = sumo_home()
    return env


def cache_dir() -> Path:
    """``$SUMO_BEV_CACHE`` (default ``~/.cache/sumo-bev``); an empty value is refused, not the current directory."""
    v = os.environ.get("SUMO_BEV_CACHE")
    if v is None:
        return Path.home() / ".cache" / "sumo-bev"
    if not v.strip():
        raise ScenarioError("SUMO_BEV_CACHE is set but empty: set it to a writable directory or unset it "
                            "(default ~/.cache/sumo-bev)")
    return Path(v)


def cache_subdir(name: str) -> Path:
    """A writable folder ``name`` inside the cache, created if needed; ScenarioError names SUMO_BEV_CACHE otherwise."""
    d = cache_dir() / name
    step = "cannot create it"
    try:
        d.mkdir(parents=True, exist_ok=True)
        step = "cannot create a file in it"   # the write probe: read-only even where permissions say writable (root)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=d)
        os.close(fd)
        Path(probe).unlink()
    except OSError as e:
        raise ScenarioError(f"cache folder {d} is not a writable directory ({step}: {e.strerror or e}): set "
                            f"SUMO_BEV_CACHE to a writable directory") from None
    return d


def available() -> dict[str, Path]:
    """Shipped scenario names -> YAML paths."""
    return {p.stem: p for p in sorted(NETS_DIR.glob("*.yaml"))}


def resolve(name_or_path) -> Path:
    """Path of a scenario YAML from a shipped name or a file path."""
    s = str(name_or_path)
    names = available()
    if s in names:
        return names[s]
    p = Path(s)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file not found: {p}")
        return p.resolve()
    raise ScenarioError(f"unknown scenario {s!r}: known scenarios are {', '.join(names)}, or give a path to a scenario YAML")


SUMO_HOME_VAR = "${SUMO_HOME}"
"""A source path may start with this: the installed SUMO package's folder (its example nets, ``tools/game/...``)."""


def _source(yaml_path: Path, rel: str | None, what: str) -> Path | None:
    if rel is None:
        return None
    if rel.startswith(SUMO_HOME_VAR):
        rel = sumo_home() + rel[len(SUMO_HOME_VAR):]
    p = (yaml_path.parent / rel).resolve()
    if not p.is_file():
        raise ScenarioError(f"{yaml_path}: net.{what} file not found: {p}")
    return p


def _hash_key(parts: list[bytes]) -> str:
    h = hashlib.sha1()
    for part in parts:
        h.update(hashlib.sha1(part).digest())
    return h.hexdigest()[:12]


def _sources(spec: ScenarioSpec, yaml_path: Path) -> dict[str, Path]:
    """The network source files a scenario names (net_file, or nodes/edges/connections/tls), checked to exist."""
    ns = spec.net
    for base in ("net_file", "osm"):
        if getattr(ns, base) is None:
            continue
        clash = [k for k in ("net_file", "osm", "nodes", "edges", "connections") if k != base and getattr(ns, k) is not None]
        if clash:
            raise ScenarioError(f"{yaml_path}: net.{base} and net.{clash[0]} exclude each other: give one built net, "
                                f"one OSM file or plain XML sources")
        files = {base: _source(yaml_path, getattr(ns, base), base), "tls": _source(yaml_path, ns.tls, "tls")}
        return {k: f for k, f in files.items() if f is not None}
    if ns.nodes is None or ns.edges is None:
        raise ScenarioError(f"{yaml_path}: net needs either 'net_file' or both 'nodes' and 'edges'")
    files = {k: _source(yaml_path, getattr(ns, k), k) for k in ("nodes", "edges", "connections", "tls")}
    return {k: f for k, f in files.items() if f is not None}


def identity(name_or_path) -> dict:
    """{"name", "sha"}: a scenario's name and a hash of its YAML and network sources.

    The same whichever way the scenario is spelled (shipped name, relative or absolute path);
    it changes when the YAML or a source file changes. Loads (and checks) the scenario.
    """
    sc = load(name_or_path)
    parts = [sc.yaml_path.read_bytes()]
    for k, f in sorted(_sources(sc.spec, sc.yaml_path).items()):
        parts += [k.encode(), f.read_bytes()]
    return {"name": sc.name, "sha": _hash_key(parts)}


def build_net(spec: ScenarioSpec, yaml_path: Path) -> Path:
    """The built .net.xml of a scenario (netconvert once, cached, deterministic)."""
    files = _sources(spec, yaml_path)
    if "net_file" in files:
        if len(files) == 1 and not spec.net.netconvert_args:
            return files["net_file"]
        args = ["--offset.disable-normalization", *spec.net.netconvert_args]   # keep the built net's options
    elif "osm" in files:

        args = [*OSM_NETCONVERT_ARGS, *spec.net.netconvert_args]
    else:
        args = ["--offset.disable-normalization", "--no-turnarounds", *spec.net.netconvert_args]
    import sumo

    key = _hash_key([f.read_bytes() for f in files.values()] + [k.encode() for k in files]
                    + [" ".join(args).encode(), str(getattr(sumo, "__version__", "")).encode()])
    nets = cache_subdir("nets")
    out_dir = nets / f"{spec.name}-{key}"
    out = out_dir / f"{spec.name}.net.xml"
    if _cached_net_ok(out_dir, out, key):
        return out
    flags = {"net_file": "--sumo-net-file", "osm": "--osm-files", "nodes": "--node-files", "edges": "--edge-files", "connections": "--connection-files", "tls": "--tllogic-files"}
    tmp = Path(tempfile.mkdtemp(prefix=f".{spec.name}-", dir=nets))
    try:
        cmd = [sumo_binary("netconvert")]
        for k, f in files.items():
            cmd += [flags[k], str(f)]
        cmd += args + ["--output-file", str(tmp / out.name)]
        r = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env())
        if r.returncode != 0 or not (tmp / out.name).is_file():
            msg = error_lines(r.stderr + r.stdout) or r.stderr.strip()
            raise ScenarioError(f"{yaml_path}: netconvert failed on the net sources:\n{msg}")
        if "net_file" in files and "tls" in files:
            _only_given_programs(tmp / out.name, files["tls"])
        (tmp / STAMP).write_text(f"{key} {_file_sha(tmp / out.name)}\n")
        if out_dir.exists():  # a damaged or stale entry: move it aside, then publish
            trash = Path(tempfile.mkdtemp(prefix=f".old-{spec.name}-", dir=nets))
            try:
                os.replace(out_dir, trash / "entry")
            except OSError:
                pass  # somebody else moved it first
            shutil.rmtree(trash, ignore_errors=True)
        try:
            os.replace(tmp, out_dir)  # atomic publish of the whole folder
        except OSError:
            if not _cached_net_ok(out_dir, out, key):  # nobody else published a good one either
                raise
    except OSError as e:
        raise ScenarioError(f"cannot write the network cache {nets} (SUMO_BEV_CACHE): {e}") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


_TL_LOGIC = re.compile(r'[ \t]*<tlLogic\b[^>]*?\bid="([^"]*)"[^>]*?\bprogramID="([^"]*)".*?</tlLogic>[ \t]*\n?', re.S)


def _only_given_programs(net: Path, tls: Path) -> None:
    """Drop from a rebuilt net the signal programs of the signals that `tls` defines, other than those it
    defines (SUMO runs a signal's last program, so the net's own extra programs would win otherwise)."""
    given = {(m.group(1), m.group(2)) for m in _TL_LOGIC.finditer(tls.read_text())}
    ids = {i for i, _ in given}
    text = net.read_text()
    net.write_text(_TL_LOGIC.sub(lambda m: m.group(0) if m.group(1) not in ids or (m.group(1), m.group(2)) in given
                                 else "", text))


STAMP = "net.sha1"
"""File in a cached net's folder: its cache key and the SHA-1 of the .net.xml, checked on every use."""


def _file_sha(p: Path) -> str:
    return hashlib.sha1(p.read_bytes()).hexdigest()


def _cached_net_ok(out_dir: Path, out: Path, key: str) -> bool:
    """True if the cached net exists, belongs to `key` and is byte-identical to what was built (else rebuild)."""
    try:
        k, sha = (out_dir / STAMP).read_text().split()
        return k == key and out.is_file() and _file_sha(out) == sha
    except (OSError, ValueError):
        return False


def error_lines(text: str) -> str:
    """A SUMO tool's (netconvert, sumo) error lines with their indented details (" In file '...'", " At line/column ...")."""
    out, keep = [], False
    for line in text.splitlines():
        if line.startswith("Error"):
            keep = True
        elif not line.startswith((" ", "\t")) or not line.strip():
            keep = False
        if keep:
            out.append(line)
    return "\n".join(out)


def from_dict_spec(data: dict) -> ScenarioSpec:
    """A ScenarioSpec from a mapping (ConfigError on a bad field)."""
    return from_dict(ScenarioSpec, data)


def load_spec(yaml_path: Path) -> ScenarioSpec:
    data = load_yaml(yaml_path)
    try:
        return from_dict_spec(data)
    except ConfigError as e:
        raise ScenarioError(f"{yaml_path}: {e}") from None
    except TypeError as e:  # missing required fields
        raise ScenarioError(f"{yaml_path}: {e}") from None


@lru_cache(maxsize=32)
def _load(path: Path) -> Scenario:
    spec = load_spec(path)
    net_file = build_net(spec, path)
    sc = Scenario(spec=spec, yaml_path=path, net_file=net_file)
    _check_against_net(sc)
    return sc


def load(name_or_path) -> Scenario:
    """Load (and build if needed) a scenario by shipped name or YAML path."""
    try:
        return _load(resolve(name_or_path))
    except ConfigError as e:
        raise ScenarioError(str(e)) from None


def _check_against_net(sc: Scenario) -> None:
    from ..netmap import NetMap

    where = sc.yaml_path
    try:
        nm = NetMap.load(sc.net_file)
    except ValueError as e:  # unreadable network file: name the scenario too
        raise ScenarioError(f"{where}: {e}") from None

    def edge(e, field_name):
        if not nm.has_edge(e):
            raise ScenarioError(f"{where}: {field_name} names edge {e!r}, which is not in the network {sc.net_file.name}")

    for grp in ("starts", "goals"):
        spots = getattr(sc.spec.ego, grp)
        if not spots:
            raise ScenarioError(f"{where}: ego.{grp} is empty")
        for i, s in enumerate(spots):
            edge(s.edge, f"ego.{grp}[{i}].edge")
            length = nm.edge_length(s.edge)
            if not (0 <= s.pos - s.jitter and s.pos + s.jitter <= length):
                raise ScenarioError(f"{where}: ego.{grp}[{i}] pos {s.pos}±{s.jitter} m is outside edge {s.edge!r} (length {length:.1f} m)")
    for grp in ("entries", "exits"):
        es = getattr(sc.spec.traffic, grp)
        if not es:
            raise ScenarioError(f"{where}: traffic.{grp} is empty")
        for i, e in enumerate(es):
            edge(e, f"traffic.{grp}[{i}]")
    check_classes(sc, nm)


def check_classes(sc: Scenario, nm, ego_vclass: str = "passenger", traffic_vclass: str = "passenger") -> None:
    """ScenarioError naming the edge unless the ego's starts and goals admit `ego_vclass`, every start routes to
    every goal for it, the traffic entries and exits admit `traffic_vclass` and each entry reaches an exit and
    each exit is reached from an entry (U-turns back the same arm do not count)."""
    where = sc.yaml_path

    def admits(e: str, vc: str, what: str):
        if not nm.edge_allows(e, vc):
            cls = ", ".join(sorted(nm.edge_classes(e))) or "no class"
            raise ScenarioError(f"{where}: {what} is edge {e!r}, whose lanes admit no {vc} vehicle (they admit: {cls}); "
                                f"choose an edge a {vc} may drive on")

    ego, tr = sc.spec.ego, sc.spec.traffic
    for grp in ("starts", "goals"):
        for i, s in enumerate(getattr(ego, grp)):
            admits(s.edge, ego_vclass, f"ego.{grp}[{i}]")
    for grp in ("entries", "exits"):
        for i, e in enumerate(getattr(tr, grp)):
            admits(e, traffic_vclass, f"traffic.{grp}[{i}]")
    for s in ego.starts:
        for g in ego.goals:
            if not nm.shortest_route(s.edge, g.edge, ego_vclass):
                raise ScenarioError(f"{where}: no route for a {ego_vclass} vehicle from ego start edge {s.edge!r} to "
                                    f"goal edge {g.edge!r}")

    def routes(a, b):
        return a != b and not nm.is_reverse(a, b) and nm.shortest_route(a, b, traffic_vclass)

    for i, a in enumerate(tr.entries):
        if not any(routes(a, b) for b in tr.exits):
            raise ScenarioError(f"{where}: traffic.entries[{i}] edge {a!r} reaches none of the exits for a "
                                f"{traffic_vclass} vehicle")
    for i, b in enumerate(tr.exits):
        if not any(routes(a, b) for a in tr.entries):
            raise ScenarioError(f"{where}: traffic.exits[{i}] edge {b!r} is reached from none of the entries by a "
                                f"{traffic_vclass} vehicle")


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------


def export(name_or_path, out_dir, vehicles: int = 100, aggressive: float = 0.2, seed: int = 0,
           duration_s: float = 600.0) -> Path:
    """Write a .sumocfg (net, vehicle types, sample background demand) for sumo / sumo-gui."""
    from ..atomic import write_text
    from ..config import TrafficConfig
    from ..netmap import NetMap
    from ..traffic import demand_routes, vtypes_xml

    sc = load(name_or_path)
    tc = TrafficConfig(vehicles=vehicles, aggressive=aggressive)
    tc.validate()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"{out}: the output path exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    net_name = f"{sc.name}.net.xml"
    shutil.copyfile(sc.net_file, out / net_name)
    nm = NetMap.load(sc.net_file)
    routes = demand_routes(nm, sc.spec.traffic.entries, sc.spec.traffic.exits)
    import numpy as np

    rng = np.random.default_rng(seed)
    # the sample demand: a flow rate that keeps ~`vehicles` in the net at the mean travel time
    mean_len = float(np.mean([nm.route_length(r) for r in routes])) if routes else 1.0
    travel_s = mean_len / 10.0
    rate = vehicles / max(travel_s, 1.0)  # vehicles per second
    lines = ['<routes>', vtypes_xml(tc, indent="    ")]
    for i, r in enumerate(routes):
        lines.append(f'    <route id="bg_route_{i}" edges="{" ".join(r)}"/>')
    t, k = 0.0, 0
    while t < duration_s and rate > 0:
        t += float(rng.exponential(1.0 / rate))
        typ = "bg_aggressive" if rng.random() < aggressive else "bg_normal"
        lines.append(f'    <vehicle id="bg{k}" type="{typ}" route="bg_route_{int(rng.integers(len(routes)))}" '
                     f'depart="{t:.1f}" departLane="best" departSpeed="max"/>')
        k += 1
    lines.append('</routes>')
    write_text(out / f"{sc.name}.rou.xml", "\n".join(lines) + "\n")
    cfg = f"""<configuration>
    <input>
        <net-file value="{net_name}"/>
        <route-files value="{sc.name}.rou.xml"/>
    </input>
    <time>
        <begin value="0"/>
        <end value="{duration_s:.0f}"/>
        <step-length value="0.1"/>
    </time>
    <random_number>
        <seed value="{seed}"/>
    </random_number>
    <processing>
        <collision.action value="remove"/>
        <collision.check-junctions value="true"/>
        <collision.mingap-factor value="0"/>
    </processing>
</configuration>
"""
    cfg_path = out / f"{sc.name}.sumocfg"
    write_text(cfg_path, cfg)
    return cfg_path
