"""Static geometry of a SUMO network (world frame, metres), read once per net with sumolib.

Holds lane shapes and widths, junction polygons, signal-controlled stop lines and the
paths of controlled links through junctions, and turns an edge route into the centre
line the ego should follow (through internal lanes).

Routes, lane choice and the drawn road are for one SUMO vehicle class (``vclass``,
default :data:`DEFAULT_VCLASS`): a lane that class may not use (sidewalk, cycleway, rail,
bus lane) is neither routed over nor drawn.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .geometry import Polyline, offset_polyline

SHORT_EDGE_M = 100.0
"""A route's lane change on an edge shorter than this (m, e.g. the last stretch before a city junction)
is moved to the edge before, where a connection allows (the change then happens there)."""
DEFAULT_VCLASS = "passenger"
"""SUMO vehicle class of the ego and the background traffic unless configured otherwise."""


@dataclass
class Lane:
    id: str
    edge: str
    index: int
    shape: np.ndarray  # (K,2)
    width: float
    internal: bool
    allowed: frozenset = frozenset()
    """SUMO vehicle classes permitted on the lane."""

    def allows(self, vclass: str) -> bool:
        return vclass in self.allowed


@dataclass
class TLSLink:
    """One signal-controlled link: state index `index` of signal `tls`."""

    tls: str
    index: int
    from_lane: str
    to_lane: str
    via_lane: str
    path: np.ndarray  # (K,2) stop line centre -> through the junction


class NetMap:
    """Geometry and topology of one network; build with :meth:`load` (cached per file)."""

    def __init__(self, net_file: Path):
        import sumolib

        self.net_file = Path(net_file)
        try:
            net = sumolib.net.readNet(str(net_file), withInternal=True, withPrograms=False)
        except Exception as e:  # sumolib raises various XML errors
            raise ValueError(f"cannot read SUMO network {net_file}: {e}") from None
        self._net = net
        self.lanes: dict[str, Lane] = {}
        for edge in net.getEdges(withInternal=True):
            internal = edge.getFunction() == "internal"
            for ln in edge.getLanes():
                shape = np.asarray(ln.getShape(), dtype=np.float64)
                if len(shape) < 2:
                    continue
                self.lanes[ln.getID()] = Lane(ln.getID(), edge.getID(), ln.getIndex(), shape, float(ln.getWidth()), internal,
                                                 frozenset(ln.getPermissions()))
        nodes = [n for n in net.getNodes() if len(n.getShape()) >= 3]
        self.junction_shapes = [np.asarray(n.getShape(), dtype=np.float64) for n in nodes]
        self._junction_classes = [frozenset().union(*(ln.getPermissions() for e in n.getIncoming() + n.getOutgoing()
                                                      for ln in e.getLanes())) for n in nodes]
        xmin, ymin, xmax, ymax = net.getBoundary()
        self.bounds = (float(xmin), float(ymin), float(xmax), float(ymax))
        self.tls_links: list[TLSLink] = []
        self._link_of_lane_pair: dict[tuple[str, str], TLSLink] = {}
        for edge in net.getEdges(withInternal=False):
            for conns in edge.getOutgoing().values():
                for c in conns:
                    tls = c.getTLSID()
                    if not tls or c.getTLLinkIndex() < 0:
                        continue
                    from_lane = c.getFromLane().getID()
                    via = c.getViaLaneID()
                    path = [self.lanes[from_lane].shape[-1]]
                    if via:
                        path.extend(self._internal_path(via))
                    path.append(c.getToLane().getShape()[0])
                    link = TLSLink(tls, int(c.getTLLinkIndex()), from_lane, c.getToLane().getID(), via,
                                   np.asarray(path, dtype=np.float64))
                    self.tls_links.append(link)
                    self._link_of_lane_pair[(from_lane, via or link.to_lane)] = link
        self.tls_ids = sorted({ln.tls for ln in self.tls_links})
        self._build_stop_lines()

    @staticmethod
    @lru_cache(maxsize=16)
    def load(net_file) -> "NetMap":
        return NetMap(Path(net_file))

    # ---- topology -------------------------------------------------------------------
    def has_edge(self, edge_id: str) -> bool:
        return self._net.hasEdge(edge_id)

    def edge_length(self, edge_id: str) -> float:
        return float(self._net.getEdge(edge_id).getLength())

    def edge_lanes(self, edge_id: str) -> list[Lane]:
        return [self.lanes[ln.getID()] for ln in self._net.getEdge(edge_id).getLanes()]

    def edge_allows(self, edge_id: str, vclass: str = DEFAULT_VCLASS) -> bool:
        """Whether some lane of the edge admits `vclass`."""
        return self._net.getEdge(edge_id).allows(vclass)

    def edge_classes(self, edge_id: str) -> set[str]:
        """The vehicle classes some lane of the edge admits."""
        return set().union(*(ln.getPermissions() for ln in self._net.getEdge(edge_id).getLanes()))

    @property
    def sumolib_net(self):
        """The sumolib network (read with internal edges); for topology queries this class does not wrap."""
        return self._net

    def is_reverse(self, a: str, b: str) -> bool:
        """Whether edge b runs between the same nodes as edge a, the other way."""
        ea, eb = self._net.getEdge(a), self._net.getEdge(b)
        return ea.getFromNode() == eb.getToNode() and ea.getToNode() == eb.getFromNode()

    def route_length(self, edges: list[str]) -> float:
        return float(sum(self.edge_length(e) for e in edges))

    def shortest_route(self, a: str, b: str, vclass: str = DEFAULT_VCLASS) -> list[str] | None:
        """Edge ids (normal edges only) of the shortest path from edge a to edge b over lanes and connections
        `vclass` may use (None if unreachable)."""
        path, _ = self._net.getShortestPath(self._net.getEdge(a), self._net.getEdge(b), vClass=vclass)
        return [e.getID() for e in path] if path else None

    def link_for(self, from_lane: str, next_lane: str) -> TLSLink | None:
        """The controlled link a vehicle uses when moving from `from_lane` onto `next_lane` (internal or normal)."""
        return self._link_of_lane_pair.get((from_lane, next_lane))

    def _internal_path(self, via: str) -> list[np.ndarray]:
        pts, lane, guard = [], via, 0
        while lane and lane.startswith(":") and guard < 8:
            pts.extend(self.lanes[lane].shape) if lane in self.lanes else None
            outs = self._net.getLane(lane).getOutgoing()
            if not outs:
                break
            nxt = outs[0].getViaLaneID() or outs[0].getToLane().getID()
            lane, guard = nxt, guard + 1
        return pts

    # ---- stop lines -----------------------------------------------------------------
    def _build_stop_lines(self):
        """One stop line per controlled incoming lane, across the lane at its end."""
        by_lane: dict[str, list[TLSLink]] = {}
        for link in self.tls_links:
            by_lane.setdefault(link.from_lane, []).append(link)
        self.stop_lanes = sorted(by_lane)
        self.stop_links = [by_lane[ln] for ln in self.stop_lanes]
        a, b, d = [], [], []
        for ln in self.stop_lanes:
            lane = self.lanes[ln]
            p1, p0 = lane.shape[-1], lane.shape[-2]
            t = (p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-9)
            n = np.array([-t[1], t[0]])
            a.append(p1 + n * lane.width / 2)
            b.append(p1 - n * lane.width / 2)
            d.append(t)
        self.stop_a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        self.stop_b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        self.stop_dir = np.asarray(d, dtype=np.float64).reshape(-1, 2)
        self.stop_edge = [self.lanes[ln].edge for ln in self.stop_lanes]

    def links_toward(self, stop_index: int, next_edge: str | None) -> list[TLSLink]:
        """Links used by a vehicle that crosses stop line `stop_index` heading for `next_edge`.

        The links of that lane toward the edge; if the lane has none (the vehicle is in the
        wrong lane), the links of any lane of the same edge toward it; failing that, all
        links of the crossed lane.
        """
        links = self.stop_links[stop_index]
        if next_edge is not None:
            own = [ln for ln in links if self.lanes[ln.to_lane].edge == next_edge]
            if own:
                return own
            edge = self.stop_edge[stop_index]
            same_edge = [ln for ln in self.tls_links
                         if self.lanes[ln.from_lane].edge == edge and self.lanes[ln.to_lane].edge == next_edge]
            if same_edge:
                return same_edge
        return links

    # ---- drawing primitives (world frame) --------------------------------------------
    def lane_polygons(self, internal: bool | None = None, vclass: str | None = DEFAULT_VCLASS):
        """Per lane that admits `vclass` (None: every lane), the quads of its segments (each (4,2), world
        frame, metres), the lane's area as convex pieces."""
        for lane in self.lanes.values():
            if (internal is not None and lane.internal != internal) or (vclass is not None and not lane.allows(vclass)):
                continue
            left = offset_polyline(lane.shape, lane.width / 2)
            right = offset_polyline(lane.shape, -lane.width / 2)
            for i in range(len(lane.shape) - 1):
                yield np.stack([left[i], left[i + 1], right[i + 1], right[i]])

    def junction_polygons(self, vclass: str | None = DEFAULT_VCLASS) -> list[np.ndarray]:
        """Junction outlines (world frame) of the nodes that some lane admitting `vclass` (None: any) enters or leaves."""
        return [p for p, cls in zip(self.junction_shapes, self._junction_classes) if vclass is None or vclass in cls]

    def lane_boundaries(self, vclass: str | None = DEFAULT_VCLASS):
        """Lane boundary polylines of normal lanes admitting `vclass` (None: every lane), both sides of each lane."""
        out = []
        for lane in self.lanes.values():
            if lane.internal or (vclass is not None and not lane.allows(vclass)):
                continue
            out.append(offset_polyline(lane.shape, lane.width / 2))
            out.append(offset_polyline(lane.shape, -lane.width / 2))
        return out

    def lane_centres(self, vclass: str | None = DEFAULT_VCLASS):
        """Centre lines (world frame) of the lanes, internal ones included, admitting `vclass` (None: every lane)."""
        return [lane.shape for lane in self.lanes.values() if vclass is None or lane.allows(vclass)]

    # ---- routes ---------------------------------------------------------------------
    def route_centreline(self, edges: list[str], start_lane: int | None = None,
                         vclass: str = DEFAULT_VCLASS) -> tuple[Polyline, list[str]]:
        """Centre line of the lanes a `vclass` vehicle takes along `edges`, through junctions.

        Returns the polyline and the lane ids used on each normal edge (the lane the
        vehicle must be in to make its next connection). Where the arriving lane differs
        from the lane needed for the next connection, the line changes lane halfway along
        the edge.
        """
        if not edges:
            raise ValueError("empty route")
        # pick the connections: prefer one whose from-lane equals the arriving lane
        conns = []
        arrive = None
        for i in range(len(edges) - 1):
            e = self._net.getEdge(edges[i])
            nxt = self._net.getEdge(edges[i + 1])
            options = e.getAllowedOutgoing(vclass).get(nxt, [])
            if not options:
                raise ValueError(f"route is not connected for {vclass} vehicles: {edges[i]} -> {edges[i + 1]}")
            pick = None
            if arrive is not None:
                pick = next((c for c in options if c.getFromLane().getIndex() == arrive), None)
            if pick is None and i == 0 and start_lane is not None:
                pick = next((c for c in options if c.getFromLane().getIndex() == start_lane), None)
            if pick is None:
                pick = min(options, key=lambda c: c.getFromLane().getIndex())
            conns.append(pick)
            arrive = pick.getToLane().getIndex()
        for i in range(len(conns) - 1, 0, -1):   # a lane change due on a short edge moves to the edge before
            need = conns[i].getFromLane().getIndex()
            if conns[i - 1].getToLane().getIndex() == need or self.edge_length(edges[i]) >= SHORT_EDGE_M:
                continue
            options = [c for c in self._net.getEdge(edges[i - 1]).getAllowedOutgoing(vclass).get(self._net.getEdge(edges[i]), [])
                       if c.getToLane().getIndex() == need]
            if options:
                was = conns[i - 1].getFromLane().getIndex()
                conns[i - 1] = min(options, key=lambda c: (abs(c.getFromLane().getIndex() - was), c.getFromLane().getIndex()))
        pts: list[np.ndarray] = []
        lanes_used = []
        for i, edge_id in enumerate(edges):
            dep_lane = conns[i].getFromLane().getID() if i < len(conns) else None
            arr_lane = conns[i - 1].getToLane().getID() if i > 0 else None
            if dep_lane is None and arr_lane is None:  # single-edge route
                lanes = self.edge_lanes(edge_id)
                idx = min(start_lane, len(lanes) - 1) if start_lane is not None else 0
                if not lanes[idx].allows(vclass):
                    idx = next((ln.index for ln in lanes if ln.allows(vclass)), idx)
                dep_lane = f"{edge_id}_{idx}"
            a = self.lanes[arr_lane or dep_lane].shape
            d = self.lanes[dep_lane or arr_lane].shape
            lanes_used.append(dep_lane or arr_lane)
            if arr_lane is None or dep_lane is None or arr_lane == dep_lane:
                pts.extend(a if arr_lane is not None else d)
            else:  # lane change: first half on the arriving lane, second half on the departing one
                pa, pd = Polyline(a), Polyline(d)
                s0, s1 = 0.4 * pa.length, 0.6 * pd.length
                pts.extend([p for p, s in zip(pa.points, pa.cum) if s < s0])
                pts.extend([pa.point_at(s0)[0], pd.point_at(s1)[0]])
                pts.extend([p for p, s in zip(pd.points, pd.cum) if s > s1])
            if i < len(conns) and conns[i].getViaLaneID():
                pts.extend(self._internal_path(conns[i].getViaLaneID()))
        return Polyline(np.asarray(pts)), lanes_used

    def edge_point(self, lane_id: str, pos: float):
        """World point and yaw `pos` metres along a lane."""
        return Polyline(self.lanes[lane_id].shape).point_at(pos)
