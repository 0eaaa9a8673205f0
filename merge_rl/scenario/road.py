"""The road as data: a frozen :class:`Road` read with sumolib from any SUMO network and its routes.

Everything that reads geometry reads it here: which lanes *end* (no onward connection along
their routes) or *join* (two lanes feed one successor lane: a junction merge), the merge points, the
lane change that merges or moves over (away from a merging lane), the controlled zone, and the
route coordinate ``s``: the distance along the routes, from lane positions and lane lengths, never
x / y. Routes may join (several entries) and split (different exits); ``s`` is aligned along every
pair of consecutive route edges from the first route's exit and shifted so that the furthest entry
is 0; an edge's lanes share one ``s`` (a lane's position is scaled to the mean lane length of its
edge, so a bend's inner and outer lanes line up). A connection through a junction adds its
internal lane's length, except SUMO's 0.1 m stand-in for a zero-length connection, which counts 0
(so a straight road's ``s`` is its lane lengths' sum).

A route's vehicles can be on its first edge's lanes that do not leave it, on the lanes connections
lead into from those, and on lanes beside those that carry the route on; a lane of a route edge
that no route reaches is not the road's (:attr:`Road.unreached`). A lane whose onward connections
all leave the routes is an *exit*, not a merge: its vehicles keep their route by SUMO's own lane
changes. Merges come in stages: a lane merges toward the nearest lane of its edge that outlasts it
(one that continues, or one that merges later), so a two-lane ramp narrowing to one, or a 4 -> 2 -> 1
lane drop, merges lane by lane, each stage with its own merge point.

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
    "stop_s",
    "junction_s",
    "junction_end_s",
    "lanes_left",
    "lanes_right",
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
    kind: str  # "ends" | "joins" | "exit" (leads only off the routes) | "continues" | "internal"
    merging: bool  # must still merge (ends / joins, or leads to such a lane)
    merge_s: float  # s of the merge point its vehicles drive toward
    in_zone: bool  # AVs on it are agents
    merge_dir: int  # merging lanes: the lane change toward the continuing lane (+1 left, -1 right, 0 none here)
    move_dir: int  # continuing lanes beside (or leading beside) a merging lane: the change away from it (0 none)
    adjacent: int  # the lateral lane that the leader / follower view calls adjacent
    # merging lanes: s of the line its unmerged vehicles queue at: an ending lane's end (its merge point), a
    # joining lane's end before the junction (its merge point lies after it); others: their merge point
    stop_s: float = 0.0
    # s where its way on enters a junction through a link that has foes there (a minor link that yields, or
    # a major one others yield to), and where that link's internal lanes end; inf: no such junction ahead
    junction_s: float = math.inf
    junction_end_s: float = math.inf
    # car lanes beside it on its edge, to the left and to the right (an internal lane: its way on's)
    lanes_left: int = 0
    lanes_right: int = 0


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
    unreached: tuple[str, ...] = ()  # lanes of route edges that no route's vehicle can be on (not the road's)
    route_lane_changes: bool = False  # routes split or a lane leads off them: keeping a route takes lane changes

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
    shares = None  # by entry lanes (the builder counts them)
    if route_shares is not None:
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
        raise RoadError("road.routes is empty: give at least one route, a list of edge ids from an entry to an exit")
    edges = sorted(e.getID() for e in net.getEdges(withInternal=False))
    for k, route in enumerate(routes):
        if not route:
            raise RoadError(f"road.routes[{k}] is empty: give the edge ids from an entry to an exit")
        for e in route:
            if not net.hasEdge(e) or e.startswith(":"):
                near = ", ".join(edges[:12]) + (", ..." if len(edges) > 12 else "")
                raise RoadError(f"road.routes[{k}] names edge {e!r}, which is not in the network (edges: {near})")
        for a, b in zip(route, route[1:]):
            if net.getEdge(b) not in net.getEdge(a).getOutgoing():
                raise RoadError(f"road.routes[{k}] is not connected: no lane of edge {a!r} leads to edge {b!r}")
        if len(set(route)) < len(route):
            raise RoadError(f"road.routes[{k}] passes an edge twice: give a route without a loop")


class _Builder:
    """One pass over the routes' edges, from the exits upstream (see the module docstring)."""

    def __init__(self, net, net_file, routes, shares, zone_downstream_m):
        self.net, self.net_file, self.routes, self.shares = net, net_file, routes, shares
        self.zone_downstream_m = zone_downstream_m
        self.succ: dict[str, list[str]] = {}  # edge -> the edges routes take after it (several: a diverge)
        self.ends_here: set[str] = {r[-1] for r in routes}  # some route leaves the network at its end
        for r in routes:
            for a, b in zip(r, (*r[1:], None)):
                nxt = self.succ.setdefault(a, [])
                if b is not None and b not in nxt:
                    nxt.append(b)
        depth: dict[str, int] = {}

        def hops(e: str, path: tuple = ()) -> int:  # the most edges from e to an exit
            if e in path:
                raise RoadError(f"road.routes form a loop through edge {e!r}: routes may join and split, not loop")
            if e not in depth:
                depth[e] = 1 + max((hops(n, (*path, e)) for n in self.succ[e]), default=-1)
            return depth[e]

        # edges from the exits upstream: each after every edge it leads to
        self.order: list[str] = []
        for r in routes:
            for e in reversed(r):
                if e not in self.order:
                    self.order.append(e)
        self.order.sort(key=hops)

    def _conns(self, lane, to_edges, reached=None):
        """``lane``'s connections into car lanes of ``to_edges`` (and of ``reached`` lanes, if given)."""
        return [
            c
            for c in lane.getOutgoing()
            if c.getToLane().getEdge().getID() in to_edges
            and c.getToLane().allows("passenger")
            and (reached is None or c.getToLane().getID() in reached)
        ]

    def _reach(self) -> list[set[str]]:
        """Per route, the lanes its vehicles can be on: its first edge's lanes that do not leave it, the
        lanes connections lead into from those, and lanes beside them that carry the route on."""
        out = []
        for r in self.routes:
            mine: set[str] = set()
            here: set[str] = set()
            for k, e in enumerate(r):
                nxt = r[k + 1] if k + 1 < len(r) else None
                lanes = car_lanes(self.net.getEdge(e))
                on = {x.getID() for x in lanes if nxt is None or self._conns(x, (nxt,))}  # lead on along r
                if k == 0:
                    here = {
                        x.getID()
                        for x in lanes
                        if x.getID() in on or not any(c.getToLane().allows("passenger") for c in x.getOutgoing())
                    }
                else:
                    here = {c.getToLane().getID() for lid in here for c in self._conns(self.net.getLane(lid), (e,))}
                grown = True
                while grown:  # lane changes onto lanes that carry the route on
                    grown = False
                    for i, x in enumerate(lanes):
                        near = {y.getID() for y in lanes[max(0, i - 1) : i + 2]}
                        if x.getID() not in here and x.getID() in on and near & here:
                            here.add(x.getID())
                            grown = True
                mine |= here
            out.append(mine)
        return out

    def road(self) -> Road:
        net = self.net
        reach = self._reach()
        reached = set().union(*reach)
        lanes_of = {e: [x for x in car_lanes(net.getEdge(e)) if x.getID() in reached] for e in self.order}
        unreached = tuple(x.getID() for e in self.order for x in car_lanes(net.getEdge(e)) if x.getID() not in reached)
        # -- s: edge starts, aligned along every pair of consecutive route edges from the first exit
        length = {e: _edge_length(net.getEdge(e)) for e in self.order}
        pairs = [(e, n) for e in self.order for n in self.succ[e]]

        def gap(e: str, n: str) -> float:  # the mean internal length from e into n
            vias = [
                _counted(net.getLane(c.getViaLaneID()).getLength()) if c.getViaLaneID() else 0.0
                for lane in car_lanes(net.getEdge(e))
                for c in self._conns(lane, (n,))
            ]
            return float(np.mean(vias)) if vias else 0.0

        s0 = _align({self.routes[0][-1]: 0.0}, pairs, lambda e, n: -(gap(e, n) + length[e]))
        apart = [k for k, r in enumerate(self.routes) if r[0] not in s0]
        if apart:
            raise RoadError(
                f"road.routes[{apart[0]}] shares no edge with road.routes[0]: routes must meet (join or split) "
                "to be one road"
            )
        shift = -min(s0.values())
        s0 = {e: v + shift for e, v in s0.items()}
        # -- lane kinds: ends / joins / exit / continues
        feeders: dict[str, list] = {}  # successor lane id -> lanes of route edges that connect into it
        for e in self.order:
            for lane in lanes_of[e]:
                for c in self._conns(lane, self.succ[e], reached):
                    feeders.setdefault(c.getToLane().getID(), []).append((lane, c))
        kind: dict[str, str] = {}
        join_side: dict[str, int] = {}
        join_edge: dict[str, str] = {}
        for e in self.order:
            for lane in lanes_of[e]:
                on_it = [r for r, mine in zip(self.routes, reach) if lane.getID() in mine]
                if self._conns(lane, self.succ[e], reached) or all(r[-1] == e for r in on_it):
                    kind[lane.getID()] = "continues"  # onward, or where every route on it arrives
                elif any(c.getToLane().allows("passenger") for c in lane.getOutgoing()):
                    kind[lane.getID()] = "exit"  # it leads off the routes: not a merge
                else:
                    kind[lane.getID()] = "ends"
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
                    join_edge[lane.getID()] = c.getToLane().getEdge().getID()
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
        # -- merging lanes and their merge points, from the exits upstream
        merging: dict[str, bool] = {}
        merge_s: dict[str, float] = {}
        stop_s: dict[str, float] = {}
        for e in self.order:
            for lane in lanes_of[e]:
                lid, conns = lane.getID(), self._conns(lane, self.succ[e], reached)
                if kind[lid] == "ends":
                    merging[lid], merge_s[lid] = True, s0[e] + length[e]
                    stop_s[lid] = merge_s[lid]
                elif kind[lid] == "joins":
                    merging[lid], merge_s[lid] = True, s0[join_edge[lid]]
                    stop_s[lid] = s0[e] + length[e]  # the junction's stop line, before the merge point
                elif kind[lid] != "exit" and conns and all(merging[c.getToLane().getID()] for c in conns):
                    merging[lid] = True  # leads only to a lane that must merge
                    merge_s[lid] = min(merge_s[c.getToLane().getID()] for c in conns)
                    stop_s[lid] = min(stop_s[c.getToLane().getID()] for c in conns)
                else:
                    merging[lid] = False
        points = sorted({round(v, 6) for lid, v in merge_s.items() if kind[lid] in ("ends", "joins")})
        met: dict[str, set[float]] = {}  # edge -> the merge points on it and on the edges after it
        for e in self.order:
            met[e] = {merge_s[x.getID()] for x in lanes_of[e] if merging[x.getID()]}.union(
                *(met[n] for n in self.succ[e])
            )
        for e in self.order:
            for lane in lanes_of[e]:
                if not merging[lane.getID()]:  # the first merge its traffic meets, else the next one ahead
                    ahead = sorted(m for m in met[e] if m >= s0[e] - 1e-6) or [m for m in points if m >= s0[e] - 1e-6]
                    merge_s[lane.getID()] = ahead[0] if ahead else points[-1]

        # -- lateral numbering, aligned along the route edges from the first exit
        def offset(e: str, n: str) -> int:  # lateral of e's lane 0 minus n's, by vote of the connections
            votes: dict[int, int] = {}
            edge_continues = any(kind[x.getID()] == "continues" for x in lanes_of[e])
            for lane in lanes_of[e]:
                for c in self._conns(lane, (n,), reached):
                    d = c.getToLane().getIndex() - lane.getIndex()
                    if kind[lane.getID()] == "joins":
                        d -= join_side[lane.getID()]
                        if edge_continues:
                            continue  # an edge with a continuing lane is placed by it
                    votes[d] = votes.get(d, 0) + 1
            return max(votes, key=votes.get) if votes else 0

        base = _align({self.routes[0][-1]: 0}, pairs, offset)
        low = min(base[e] + min(x.getIndex() for x in lanes_of[e]) for e in base)
        base = {e: b - low for e, b in base.items()}  # lateral 0: the rightmost car lane
        # -- merge and move-over directions
        merge_dir: dict[str, int] = {}
        move_dir: dict[str, int] = {}
        beside: dict[str, int] = {}  # continuing lane -> side (+1 left / -1 right) of a merging lane beside it
        for e in self.order:
            lanes = lanes_of[e]
            at = {x.getIndex(): x for x in lanes}
            for lane in lanes:
                lid, i = lane.getID(), lane.getIndex()
                if merging[lid]:  # toward the nearest lane that outlasts it: continues, or merges later
                    on = [
                        x
                        for x in lanes
                        if kind[x.getID()] != "exit"
                        and (not merging[x.getID()] or merge_s[x.getID()] > merge_s[lid] + 1e-6)
                    ]
                    to = min(on, key=lambda x: (abs(x.getIndex() - i), merging[x.getID()], x.getIndex()), default=None)
                    merge_dir[lid] = int(np.sign(to.getIndex() - i)) if to is not None else 0
                    if to is None and kind[lid] == "ends":
                        raise RoadError(
                            f"has lane {lid!r} ending {lane.getLength():.0f} m along edge {e!r} (no connection "
                            f"onward along the routes) with no lane of that edge beside it that continues or "
                            "ends later: its vehicles have nowhere to merge (connect it to the next edge, or "
                            "give the edge a lane that goes on)"
                        )
                    continue
                if kind[lid] == "exit":
                    beside[lid], move_dir[lid] = 0, 0
                    continue
                side = next((d for d in (-1, 1) if i + d in at and merging[at[i + d].getID()]), 0)
                if side == 0:  # a joining lane feeds its successor (a junction merge): that side
                    joined = [
                        -join_side[x.getID()]
                        for c in self._conns(lane, self.succ[e], reached)
                        for x, _ in feeders.get(c.getToLane().getID(), [])
                        if kind[x.getID()] == "joins"
                    ]
                    side = joined[0] if joined else 0
                if side == 0:  # beside a merging lane further on?
                    ahead = [beside.get(c.getToLane().getID(), 0) for c in self._conns(lane, self.succ[e], reached)]
                    side = next((d for d in ahead if d), 0)
                beside[lid] = side
                away = i - side
                ok = side != 0 and away in at and not merging[at[away].getID()] and kind[at[away].getID()] != "exit"
                move_dir[lid] = -side if ok else 0
        sides = [merge_dir[lid] for lid in merge_dir if kind[lid] == "ends" and merge_dir[lid]]
        sides += list(join_side.values())
        merge_side = 1 if not sides or sum(sides) >= 0 else -1
        # -- the zone and the lanes
        zone_end = points[-1] + self.zone_downstream_m
        lanes_out: dict[str, Lane] = {}
        beside_ids = {e: [x.getID() for x in car_lanes(net.getEdge(e))] for e in self.order}
        for e in self.order:
            for lane in lanes_of[e]:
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
                    length[e],
                    length[e] / lane.getLength(),
                    lat,
                    kind[lid],
                    merging[lid],
                    merge_s[lid],
                    s0[e] < zone_end - 1e-6,
                    merge_dir.get(lid, 0),
                    move_dir.get(lid, 0),
                    adjacent,
                    stop_s.get(lid, merge_s[lid]),
                    *self._foe_junction(lane, s0[e] + length[e], self.succ[e], reached),
                    lanes_left=len(beside_ids[e]) - 1 - beside_ids[e].index(lid),
                    lanes_right=beside_ids[e].index(lid),
                )
                for c in self._conns(lane, self.succ[e], reached):  # the internal lanes of its connections
                    via, start = c.getViaLaneID(), s0[e] + length[e]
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
                                frm.stop_s,
                                frm.junction_s,
                                frm.junction_end_s,
                                frm.lanes_left,
                                frm.lanes_right,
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
                if lane.getID() in reach[k]:
                    entries.append((k, lane.getIndex(), merging[lane.getID()]))
        shares = self.shares
        if shares is None:  # by entry lanes
            counts = [sum(1 for k2, _, _ in entries if k2 == k) for k in range(len(self.routes))]
            shares = tuple(c / sum(counts) for c in counts)
        first = min((lane for lane in lanes_out.values() if lane.kind in ("ends", "joins")), key=lambda x: x.merge_s)
        merge_xy = tuple(float(c) for c in net.getEdge(first.edge).getToNode().getCoord()[:2])
        rows = list(lanes_out)
        table = np.array([[getattr(lanes_out[lid], c) for c in LANE_COLUMNS] for lid in rows], dtype=np.float64)
        return Road(
            net_file=self.net_file,
            routes=self.routes,
            route_shares=shares,
            lanes=lanes_out,
            merge_points=tuple(points),
            zone_end_s=zone_end,
            approach_length_m=approach,
            length_m=max(s0[e] + length[e] for e in self.ends_here),
            merge_side=merge_side,
            merge_xy=merge_xy,
            merge_sections=sections,
            entry_lanes=tuple(entries),
            table=table,
            lane_row={lid: i for i, lid in enumerate(rows)},
            unreached=unreached,
            route_lane_changes=any(len(n) > 1 for n in self.succ.values()) or "exit" in kind.values(),
        )

    def _foe_junction(self, lane, end_s: float, to_edges, reached) -> tuple[float, float]:
        """``(junction_s, junction_end_s)`` of ``lane`` (see :class:`Lane`): its end, and the end of the
        longest internal path of its connections that have foes at their junction; ``inf`` if none has."""
        longest = None
        for c in self._conns(lane, to_edges, reached):
            foes = c.getJunction()._foes.get(c.getJunctionIndex(), "") if c.getJunction() is not None else ""
            if "1" not in foes:
                continue
            total, via = 0.0, c.getViaLaneID()
            while via:
                v = self.net.getLane(via)
                total += _counted(v.getLength())
                nxt = [o.getViaLaneID() for o in v.getOutgoing() if o.getViaLaneID()]
                via = nxt[0] if nxt else ""
            longest = total if longest is None else max(longest, total)
        if longest is None:
            return math.inf, math.inf
        return end_s, end_s + longest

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
                and lane.edge in self.succ.get(x.edge, ())
                and any(c.getToLane().getID() == lid for c in self.net.getLane(x.id).getOutgoing())
            ]
            frontier.update(x.id for x in up if x.merge_dir)
        return total


def _align(known: dict, pairs, delta) -> dict:
    """Values per edge from ``known`` along ``pairs`` ``(e, n)`` of consecutive route edges, where
    ``value[e] = value[n] + delta(e, n)``: each edge from the first neighbour that has one."""
    out = dict(known)
    grown = True
    while grown:
        grown = False
        for e, n in pairs:
            if n in out and e not in out:
                out[e], grown = out[n] + delta(e, n), True
            elif e in out and n not in out:
                out[n], grown = out[e] - delta(e, n), True
    return out
