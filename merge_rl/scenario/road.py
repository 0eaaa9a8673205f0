"""The road as data: a frozen :class:`Road` read with sumolib from any SUMO network and its routes.

Everything that reads geometry reads it here: which lanes *end* (no onward connection along their
route) or *join* (two lanes feed one successor lane: a junction merge), the merge points, the
lane change that merges (toward the lane that continues, either side) or moves over (away from a
merging lane), the controlled zone, and the route coordinate ``s``: the distance along the
routes, from lane positions and lane lengths, never x / y. Routes converge: ``s`` is aligned on
their shared exit and shifted so that the furthest entry is 0; an edge's lanes share one ``s``
(a lane's position is scaled to the mean lane length of its edge, so a bend's inner and outer
lanes line up). A connection through a junction adds its internal lane's length, except SUMO's
0.1 m stand-in for a zero-length connection, which counts 0 (so a straight road's ``s`` is its
lane lengths' sum).

``lateral`` numbers the lanes across the road, 0 the rightmost of any edge, equal along a
connection: the observation's lane offsets. A lane that must merge (it ends or joins, or feeds
one that does) is *merging*; a vehicle is merged once on a lane that is not.

A bad road raises :class:`RoadError` in one line saying what to fix, before SUMO starts. No
SUMO here, only sumolib (pure Python).
"""

from __future__ import annotations

import functools
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

ZERO_LENGTH_M = 0.1 + 1e-6  # SUMO's length of a zero-length internal lane (POSITION_EPS)
#: columns of :attr:`Road.table`, one row per lane of the routes (internal lanes included)
LANE_COLUMNS = (
    "s0",
    "length",
    "scale",
    "lateral",
    "merging",
    "merge_s",
    "in_zone",
    "merge_dir",
    "move_dir",
    "adjacent",
)


class RoadError(ValueError):
    """The network or the routes do not describe a merge the env can control."""


@dataclass(frozen=True)
class Lane:
    id: str
    edge: str
    index: int  # SUMO's lane index on its edge (0 = rightmost)
    s0: float  # route coordinate of the lane's start [m]
    length: float  # counted length along the route [m]
    scale: float  # s = s0 + lane position x scale
    lateral: int  # lane across the road, 0 = rightmost of any edge
    kind: str  # "ends" | "joins" | "continues" | "internal"
    merging: bool  # must still merge (ends / joins, or leads to such a lane)
    merge_s: float  # s of the merge point its vehicles drive toward
    in_zone: bool  # AVs on it are agents
    merge_dir: int  # merging lanes: the lane change toward the continuing lane (+1 left, -1 right, 0 none here)
    move_dir: int  # continuing lanes beside (or leading beside) a merging lane: the change away from it (0 none)
    adjacent: int  # the lateral lane that the leader / follower view calls adjacent


@dataclass(frozen=True, eq=False)
class Road:
    net_file: str
    routes: tuple[tuple[str, ...], ...]
    route_shares: tuple[float, ...]
    lanes: Mapping[str, Lane]
    merge_points: tuple[float, ...]  # s of every merge point, ascending
    zone_end_s: float  # AVs remain agents up to here: the last merge point + zone_downstream_m
    approach_length_m: float  # the longest distance from a lane's start in the zone to its merge point
    length_m: float  # s of the exit's end
    merge_side: int  # +1: merging traffic comes from the right (changes left), -1 from the left
    merge_xy: tuple[float, float] = (0.0, 0.0)  # the network's x / y of the first merge point (sumo-gui's view only)
    merge_sections: Mapping[str, float] = field(default_factory=dict)  # ending lane -> metres it may merge over
    entry_lanes: tuple[tuple[int, int, bool], ...] = ()  # (route, lane index on its first edge, merging)
    table: np.ndarray = field(default=None, repr=False)  # [lanes, LANE_COLUMNS] float64
    lane_row: Mapping[str, int] = field(default_factory=dict, repr=False)  # lane id -> row of table

    @property
    def zone_lanes(self) -> list[Lane]:
        return [lane for lane in self.lanes.values() if lane.in_zone and lane.kind != "internal"]

    def s(self, lane_id: str, position_m: float) -> float:
        """The route coordinate of a vehicle at ``position_m`` on lane ``lane_id``."""
        lane = self.lanes[lane_id]
        return lane.s0 + min(position_m * lane.scale, lane.length)

    def merge_point_near(self, s: float) -> float:
        """The merge point at or ahead of ``s`` (the last one past them all)."""
        ahead = [m for m in self.merge_points if m >= s - 1e-6]
        return ahead[0] if ahead else self.merge_points[-1]


def car_lanes(edge) -> list:
    """The lanes of ``edge`` that cars may use (a real network's sidewalks and bike lanes are not the road's)."""
    return [lane for lane in edge.getLanes() if lane.allows("passenger")]


def _edge_length(edge) -> float:
    return float(np.mean([lane.getLength() for lane in car_lanes(edge) or edge.getLanes()]))


def _counted(length: float) -> float:
    return 0.0 if length <= ZERO_LENGTH_M else length


def _side_of_join(direction: str) -> int:
    """+1 when a joining lane comes in from the right (it turns left or goes straight into the road)."""
    return -1 if direction in ("r", "R") else +1


@functools.lru_cache(maxsize=16)
def _read_net(path: str, mtime: float):
    import sumolib  # pure Python, no SUMO binary

    try:
        return sumolib.net.readNet(path, withInternal=True)
    except Exception as exc:  # noqa: BLE001 - sumolib raises whatever its XML parser raises
        raise RoadError(f"is not a readable SUMO network ({type(exc).__name__}: {exc})") from None


def read_network(path: str | Path):
    p = Path(path)
    if not p.exists():
        raise RoadError("does not exist")
    if not p.is_file():
        raise RoadError("is not a file")
    try:  # the root element, without reading a large network twice
        _, root = next(ET.iterparse(p, events=("start",)))
    except ET.ParseError as e:
        raise RoadError(f"is not valid XML ({e})") from None
    except StopIteration:
        raise RoadError("is empty") from None
    if root.tag != "net":
        raise RoadError(f"is not a SUMO network (.net.xml): its root element is <{root.tag}>, not <net>")
    return _read_net(str(p.resolve()), os.path.getmtime(p))


def build_road(
    net_file: str | Path,
    routes: Sequence[Sequence[str]],
    route_shares: Sequence[float] | None = None,
    zone_downstream_m: float = 0.0,
) -> Road:
    """The :class:`Road` of ``net_file`` driven along ``routes`` (see the module docstring)."""
    net_file = str(net_file)
    net = read_network(net_file)
    routes = tuple(tuple(str(e) for e in r) for r in routes)
    _check_routes(net, routes)
    if route_shares is None:
        counts = [len(car_lanes(net.getEdge(r[0]))) for r in routes]
        shares = tuple(c / sum(counts) for c in counts)
    else:
        if len(route_shares) != len(routes):
            raise RoadError(
                f"road.route_shares has {len(route_shares)} entries for {len(routes)} routes: give one per route"
            )
        if any(not math.isfinite(s) or s < 0 for s in route_shares) or sum(route_shares) <= 0:
            raise RoadError(f"road.route_shares must be >= 0 with a positive sum, got {list(route_shares)}")
        shares = tuple(float(s) / sum(route_shares) for s in route_shares)
    return _Builder(net, net_file, routes, shares, float(zone_downstream_m)).road()


def _check_routes(net, routes) -> None:
    if not routes:
        raise RoadError("road.routes is empty: give at least one route, a list of edge ids from an entry to the exit")
    edges = sorted(e.getID() for e in net.getEdges(withInternal=False))
    for k, route in enumerate(routes):
        if not route:
            raise RoadError(f"road.routes[{k}] is empty: give the edge ids from an entry to the exit")
        for e in route:
            if not net.hasEdge(e) or e.startswith(":"):
                near = ", ".join(edges[:12]) + (", ..." if len(edges) > 12 else "")
                raise RoadError(f"road.routes[{k}] names edge {e!r}, which is not in the network (edges: {near})")
        for a, b in zip(route, route[1:]):
            if net.getEdge(b) not in net.getEdge(a).getOutgoing():
                raise RoadError(f"road.routes[{k}] is not connected: no lane of edge {a!r} leads to edge {b!r}")
    exits = {r[-1] for r in routes}
    if len(exits) > 1:
        raise RoadError(
            f"road.routes end on different edges {sorted(exits)}: every route must end on the same exit edge"
        )


class _Builder:
    """One pass over the routes' edges, from the exit upstream (see the module docstring)."""

    def __init__(self, net, net_file, routes, shares, zone_downstream_m):
        self.net, self.net_file, self.routes, self.shares = net, net_file, routes, shares
        self.zone_downstream_m = zone_downstream_m
        self.next_edge: dict[str, str | None] = {}
        for r in routes:
            for a, b in zip(r, (*r[1:], None)):
                if self.next_edge.setdefault(a, b) != b:
                    raise RoadError(
                        f"edge {a!r} leads to {self.next_edge[a]!r} on one route and to {b!r} on "
                        "another: routes may join but not split"
                    )
        # edges from the exit upstream: each after every edge it leads to
        self.order: list[str] = []
        seen = set()
        for r in routes:
            for e in reversed(r):
                if e not in seen:
                    seen.add(e)
                    self.order.append(e)
        self.order.sort(key=self._hops_to_exit)

    def _hops_to_exit(self, edge: str) -> int:
        n, e = 0, edge
        while self.next_edge.get(e) is not None:
            e, n = self.next_edge[e], n + 1
        return n

    def _conns(self, lane, to_edge: str | None):
        if to_edge is None:
            return []
        return [
            c
            for c in lane.getOutgoing()
            if c.getToLane().getEdge().getID() == to_edge and c.getToLane().allows("passenger")
        ]

    def road(self) -> Road:
        net = self.net
        # -- s: edge starts, from the exit upstream
        s0: dict[str, float] = {}
        for e in self.order:
            nxt = self.next_edge[e]
            edge = net.getEdge(e)
            if nxt is None:
                s0[e] = 0.0
                continue
            vias = [
                _counted(net.getLane(c.getViaLaneID()).getLength()) if c.getViaLaneID() else 0.0
                for lane in car_lanes(edge)
                for c in self._conns(lane, nxt)
            ]
            gap = float(np.mean(vias)) if vias else 0.0
            s0[e] = s0[nxt] - gap - _edge_length(edge)
        shift = -min(s0.values())
        s0 = {e: v + shift for e, v in s0.items()}
        # -- lane kinds: ends / joins / continues
        feeders: dict[str, list] = {}  # successor lane id -> lanes of route edges that connect into it
        for e in self.order:
            for lane in car_lanes(net.getEdge(e)):
                for c in self._conns(lane, self.next_edge[e]):
                    feeders.setdefault(c.getToLane().getID(), []).append((lane, c))
        kind: dict[str, str] = {}
        join_side: dict[str, int] = {}
        for e in self.order:
            for lane in car_lanes(net.getEdge(e)):
                if self.next_edge[e] is None:
                    kind[lane.getID()] = "continues"
                elif not self._conns(lane, self.next_edge[e]):
                    kind[lane.getID()] = "ends"
                else:
                    kind.setdefault(lane.getID(), "continues")
        for target, fed in feeders.items():
            if len(fed) < 2:
                continue
            main = max(
                fed,
                key=lambda lc: (
                    lc[0].getEdge().getPriority(),
                    len(car_lanes(lc[0].getEdge())),
                    lc[1].getDirection() == "s",
                    lc[0].getIndex(),
                ),
            )
            for lane, c in fed:
                if lane is not main[0]:
                    kind[lane.getID()] = "joins"
                    same_edge = lane.getEdge() is main[0].getEdge()
                    join_side[lane.getID()] = (
                        (1 if lane.getIndex() < main[0].getIndex() else -1)
                        if same_edge
                        else _side_of_join(c.getDirection())
                    )
        if not any(k in ("ends", "joins") for k in kind.values()):
            raise RoadError(
                "has no lane that ends or joins another on any route: there is no merge to control "
                "(a merge is a lane without onward connection, or two lanes feeding one)"
            )
        # -- merging lanes and their merge points, from the exit upstream
        merging: dict[str, bool] = {}
        merge_s: dict[str, float] = {}
        for e in self.order:
            edge, nxt = net.getEdge(e), self.next_edge[e]
            for lane in car_lanes(edge):
                lid, conns = lane.getID(), self._conns(lane, nxt)
                if kind[lid] == "ends":
                    merging[lid], merge_s[lid] = True, s0[e] + _edge_length(edge)
                elif kind[lid] == "joins":
                    merging[lid], merge_s[lid] = True, s0[nxt]
                elif conns and all(merging.get(c.getToLane().getID(), False) for c in conns):
                    merging[lid] = True  # leads only to a lane that must merge
                    merge_s[lid] = min(merge_s[c.getToLane().getID()] for c in conns)
                else:
                    merging[lid] = False
        points = sorted({round(v, 6) for lid, v in merge_s.items() if kind[lid] in ("ends", "joins")})
        for e in self.order:
            for lane in car_lanes(net.getEdge(e)):
                if not merging[lane.getID()]:
                    ahead = [m for m in points if m >= s0[e] - 1e-6]
                    merge_s[lane.getID()] = ahead[0] if ahead else points[-1]
        # -- lateral numbering, from the exit upstream
        base: dict[str, int] = {}
        for e in self.order:
            edge, nxt = net.getEdge(e), self.next_edge[e]
            if nxt is None:
                base[e] = 0
                continue
            lateral_of = {}
            for lane in car_lanes(edge):
                for c in self._conns(lane, nxt):
                    t = c.getToLane()
                    lat = base[nxt] + t.getIndex()
                    if kind[lane.getID()] == "joins" and lane.getEdge() is not t.getEdge():
                        lat -= join_side[lane.getID()]
                        if any(kind[x.getID()] == "continues" for x in car_lanes(edge)):
                            continue  # an edge with a continuing lane is placed by it
                    lateral_of.setdefault(lat - lane.getIndex(), 0)
                    lateral_of[lat - lane.getIndex()] += 1
            base[e] = max(lateral_of, key=lateral_of.get) if lateral_of else base[nxt]
        low = min(base[e] + min(x.getIndex() for x in car_lanes(net.getEdge(e))) for e in base)
        base = {e: b - low for e, b in base.items()}  # lateral 0: the rightmost car lane
        # -- merge and move-over directions
        merge_dir: dict[str, int] = {}
        move_dir: dict[str, int] = {}
        beside: dict[str, int] = {}  # continuing lane -> side (+1 left / -1 right) of a merging lane beside it
        for e in self.order:
            edge, nxt = net.getEdge(e), self.next_edge[e]
            lanes = car_lanes(edge)
            at = {x.getIndex(): x for x in lanes}
            for lane in lanes:
                lid, i = lane.getID(), lane.getIndex()
                if merging[lid]:
                    cont = [x.getIndex() for x in lanes if not merging[x.getID()]]
                    merge_dir[lid] = int(np.sign(min(cont, key=lambda j: (abs(j - i), j)) - i)) if cont else 0
                    continue
                side = next((d for d in (-1, 1) if i + d in at and merging[at[i + d].getID()]), 0)
                if side == 0:  # a joining lane feeds its successor (a junction merge): that side
                    joined = [
                        -join_side[x.getID()]
                        for c in self._conns(lane, nxt)
                        for x, _ in feeders.get(c.getToLane().getID(), [])
                        if kind[x.getID()] == "joins"
                    ]
                    side = joined[0] if joined else 0
                if side == 0:  # beside a merging lane further on?
                    ahead = [beside.get(c.getToLane().getID(), 0) for c in self._conns(lane, nxt)]
                    side = next((d for d in ahead if d), 0)
                beside[lid] = side
                away = i - side
                ok = side != 0 and away in at and not merging[at[away].getID()]
                move_dir[lid] = -side if ok else 0
        sides = [merge_dir[lid] for lid in merge_dir if kind[lid] == "ends" and merge_dir[lid]]
        sides += list(join_side.values())
        merge_side = 1 if not sides or sum(sides) >= 0 else -1
        # -- the zone and the lanes
        zone_end = points[-1] + self.zone_downstream_m
        lanes_out: dict[str, Lane] = {}
        for e in self.order:
            edge, nxt = net.getEdge(e), self.next_edge[e]
            length = _edge_length(edge)
            for lane in car_lanes(edge):
                lid = lane.getID()
                lat = base[e] + lane.getIndex()
                if merging[lid]:
                    adjacent = lat + (merge_dir[lid] or merge_side)
                else:
                    adjacent = lat - merge_side
                lanes_out[lid] = Lane(
                    lid,
                    e,
                    lane.getIndex(),
                    s0[e],
                    length,
                    length / lane.getLength(),
                    lat,
                    kind[lid],
                    merging[lid],
                    merge_s[lid],
                    s0[e] < zone_end - 1e-6,
                    merge_dir.get(lid, 0),
                    move_dir.get(lid, 0),
                    adjacent,
                )
                for c in self._conns(lane, nxt):  # the internal lanes of its connections
                    via, start = c.getViaLaneID(), s0[e] + length
                    while via:
                        v = net.getLane(via)
                        counted = _counted(v.getLength())
                        frm = lanes_out[lid]
                        lanes_out.setdefault(
                            via,
                            Lane(
                                via,
                                v.getEdge().getID(),
                                v.getIndex(),
                                start,
                                counted,
                                counted / max(v.getLength(), 1e-9),
                                frm.lateral,
                                "internal",
                                frm.merging,
                                frm.merge_s,
                                start < zone_end - 1e-6,
                                0,
                                0,
                                frm.adjacent,
                            ),
                        )
                        start += counted
                        nxt_via = [o.getViaLaneID() for o in v.getOutgoing() if o.getViaLaneID()]
                        via = nxt_via[0] if nxt_via else ""
        zone = [lane for lane in lanes_out.values() if lane.in_zone and lane.kind != "internal"]
        approach = max(lane.merge_s - lane.s0 for lane in zone)
        sections = {}
        for lid, lane in lanes_out.items():
            if lane.kind == "ends":  # the metres over which it has a lane to merge into
                sections[lid] = self._merge_section(lid, lanes_out)
        entries = []
        for k, r in enumerate(self.routes):
            for lane in car_lanes(net.getEdge(r[0])):
                entries.append((k, lane.getIndex(), merging[lane.getID()]))
        exit_edge = self.routes[0][-1]
        first = min((lane for lane in lanes_out.values() if lane.kind in ("ends", "joins")), key=lambda x: x.merge_s)
        merge_xy = tuple(float(c) for c in net.getEdge(first.edge).getToNode().getCoord()[:2])
        rows = list(lanes_out)
        table = np.array([[getattr(lanes_out[lid], c) for c in LANE_COLUMNS] for lid in rows], dtype=np.float64)
        return Road(
            net_file=self.net_file,
            routes=self.routes,
            route_shares=self.shares,
            lanes=lanes_out,
            merge_points=tuple(points),
            zone_end_s=zone_end,
            approach_length_m=approach,
            length_m=s0[exit_edge] + _edge_length(net.getEdge(exit_edge)),
            merge_side=merge_side,
            merge_xy=merge_xy,
            merge_sections=sections,
            entry_lanes=tuple(entries),
            table=table,
            lane_row={lid: i for i, lid in enumerate(rows)},
        )

    def _merge_section(self, lane_id: str, lanes: dict[str, Lane]) -> float:
        """Metres of the merging path ending at ``lane_id`` along which a merge is possible."""
        total, frontier = 0.0, {lane_id}
        while frontier:
            lid = frontier.pop()
            lane = lanes[lid]
            if lane.merge_dir:
                total += lane.length
            up = [
                x
                for x in lanes.values()
                if x.kind != "internal"
                and x.merging
                and x.merge_s == lane.merge_s
                and self.next_edge.get(x.edge) == lane.edge
                and any(c.getToLane().getID() == lid for c in self.net.getLane(x.id).getOutgoing())
            ]
            frontier.update(x.id for x in up if x.merge_dir)
        return total
