"""Roads drawn from a seed over what motorways have, built with ``netconvert`` and read as any file's.

A road drawn by hand tests only what its author thought of; :func:`generate_road` draws one from a
seed over the parts real motorways are made of, and :mod:`merge_rl.scenario.road` then reads its
network like a user's (nothing here tells the env what the road is):

- a ``layout``: a *lane drop* (the approach's right lane ends, or the left one), an *on-ramp* whose
  ramp continues as an acceleration lane beside the motorway, or a *junction* merge (the ramp meets
  the motorway's right lane at a priority junction, no acceleration lane: it must yield);
- 1-5 through lanes, 1-2 ramp lanes (two narrow to one before the join: a merge in stages), a lane
  drop of one or two lanes (two: in stages over two sections);
- an acceleration lane that *ends* (no onward connection) or that *joins* the lane beside it at a
  priority junction through a *minor* link (``state="m"``), as netconvert draws many real ramps;
- merge sections of 50-400 m, speed limits 20-33 m/s, curves (a constant heading change along the
  road, radius 400 m and up), junction radii of 0-12 m, lanes 3.0-3.75 m wide spread from the right or
  the centre;
- an exit after the merge (an exit lane leading only to an off-ramp, so the routes split) on some.

:func:`generate_road` returns a :class:`GeneratedRoad`: the ``.net.xml`` (cached by its XML, as the
presets are), the routes and the speed limit; ``road.preset=generated road.seed=N`` selects one from
the command line. Everything is drawn from ``numpy.random.default_rng(seed)``: the same seed gives the
same road on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from merge_rl.scenario.network import build_plain

GENERATED = "generated"  # road.preset of a drawn road
LAYOUTS = ("lane_drop", "on_ramp", "junction")
LAYOUT_WEIGHTS = (0.3, 0.55, 0.15)


@dataclass(frozen=True)
class GeneratedRoad:
    """A drawn road: its network, the routes through it and what was drawn (for tables and names)."""

    seed: int
    net_file: str
    routes: tuple[tuple[str, ...], ...]
    speed_mps: float
    features: dict = field(default_factory=dict)  # layout, lanes, lengths, join kind, exit, curve, radius

    @property
    def overrides(self) -> list[str]:
        """Command-line overrides that select this road (``road.preset=generated road.seed=N``)."""
        return ["road.preset=generated", f"road.seed={self.seed}"]


class _Path:
    """Positions along a road that turns at a constant rate: ``xy(s, offset)``, left of the heading > 0."""

    def __init__(self, curvature: float, heading: float) -> None:
        self.k, self.h0 = curvature, heading

    def xy(self, s: float, offset: float = 0.0) -> tuple[float, float]:
        if abs(self.k) < 1e-9:
            x, y = s * math.cos(self.h0), s * math.sin(self.h0)
        else:
            r = 1.0 / self.k
            x = r * (math.sin(self.h0 + self.k * s) - math.sin(self.h0))
            y = -r * (math.cos(self.h0 + self.k * s) - math.cos(self.h0))
        h = self.h0 + self.k * s
        return round(x - offset * math.sin(h), 2), round(y + offset * math.cos(h), 2)

    def shape(self, a: float, b: float, offset: float = 0.0, step: float = 25.0) -> str:
        n = max(1, int(math.ceil((b - a) / step)))
        return " ".join("{},{}".format(*self.xy(a + (b - a) * i / n, offset)) for i in range(n + 1))


def _draw(rng: np.random.Generator) -> dict:
    layout = str(rng.choice(LAYOUTS, p=LAYOUT_WEIGHTS))
    f = {
        "layout": layout,
        "through_lanes": int(rng.integers(1, 6)),
        "speed_mps": round(float(rng.uniform(20.0, 33.0)), 1),
        "merge_section_m": round(float(rng.uniform(50.0, 400.0)), 0),
        "approach_m": round(float(rng.uniform(200.0, 600.0)), 0),
        "downstream_m": round(float(rng.uniform(300.0, 700.0)), 0),
        "curve_radius_m": None if rng.random() < 0.5 else round(float(rng.uniform(400.0, 3000.0)), 0),
        "curve_left": bool(rng.random() < 0.5),
        "junction_radius_m": float(rng.choice([0.0, 0.0, 4.0, 8.0, 12.0])),
        "spread": "center" if rng.random() < 0.3 else "right",
        "lane_width_m": round(float(rng.uniform(3.0, 3.75)), 2),
        "exit": bool(rng.random() < 0.3),
    }
    if layout == "lane_drop":
        f["dropped_lanes"] = 2 if rng.random() < 0.25 else 1
        f["drop_side"] = "left" if rng.random() < 0.15 else "right"
        f["through_lanes"] = max(1, min(f["through_lanes"], 4))
    else:
        f["ramp_lanes"] = 2 if rng.random() < 0.3 else 1
        f["ramp_m"] = round(float(rng.uniform(150.0, 350.0)), 0)
        f["accel_end"] = "joins" if rng.random() < 0.5 else "ends"
        if layout == "junction":  # no acceleration lane
            del f["accel_end"]
    return f


def _lane_line(left_of: int, lanes: int, width: float, spread: str) -> float:
    """The lateral offset from the road's line of the shape line a one-lane edge must have to run on
    lane ``lanes - 1 - left_of`` of an edge of ``lanes`` lanes (``left_of`` lanes left of it): netconvert
    puts an edge's lanes right of its line (``spreadType="right"``) or around it (``"center"``)."""
    if spread == "right":
        return -left_of * width
    return -(left_of - (lanes - 1) / 2.0) * width


def _node(i: str, xy, radius: float | None = None, kind: str = "priority") -> str:
    r = "" if radius is None else f' radius="{radius}"'
    return f'  <node id="{i}" x="{xy[0]}" y="{xy[1]}" type="{kind}"{r}/>'


def _edge_xml(i, a, b, lanes, speed, priority, spread, shape, width=3.2) -> str:
    return (
        f'  <edge id="{i}" from="{a}" to="{b}" numLanes="{lanes}" speed="{speed}" priority="{priority}" '
        f'spreadType="{spread}" width="{width}" shape="{shape}"/>'
    )


def _conn(a, b, i, j) -> str:
    return f'  <connection from="{a}" to="{b}" fromLane="{i}" toLane="{j}"/>'


def road_xml(f: dict) -> tuple[dict[str, str], list[list[str]]]:
    """The node / edge / connection XML and the routes of the road that ``f`` (drawn features) describes."""
    k = 0.0 if f["curve_radius_m"] is None else (1 if f["curve_left"] else -1) / f["curve_radius_m"]
    path = _Path(k, 0.0)
    v, n, rad, spread = f["speed_mps"], f["through_lanes"], f["junction_radius_m"], f["spread"]
    width = f.get("lane_width_m", 3.2)

    def _edge(*args) -> str:  # every edge of the road with its drawn lane width
        return _edge_xml(*args, width=width)

    nodes, edges, conns = [], [], []
    main: list[str] = []  # the motorway's edges, entry to the end of the merge
    ramp: list[str] = []
    s = 0.0
    nodes.append(_node("entry", path.xy(0.0)))

    def mainline(eid: str, to: str, length: float, lanes: int, radius=rad) -> None:
        nonlocal s
        frm = nodes[-1].split('"')[1] if not main else edges[-1].split('to="')[1].split('"')[0]
        nodes.append(_node(to, path.xy(s + length), radius))
        edges.append(_edge(eid, frm, to, lanes, v, 10, spread, path.shape(s, s + length)))
        main.append(eid)
        s += length

    if f["layout"] == "lane_drop":
        d, left = f["dropped_lanes"], f["drop_side"] == "left"
        L = f["merge_section_m"]
        if d == 1:
            mainline("approach", "drop", f["approach_m"] + L, n + 1)
            shift = 0 if left else 1  # the right lane drops: lanes 1.. continue as 0..
            conns += [_conn("approach", "downstream", i + shift, i) for i in range(n)]
            last = "approach"
        else:  # two lanes drop, one per section: a merge in stages
            mainline("approach", "drop1", f["approach_m"] + L / 2, n + 2)
            mainline("middle", "drop", L / 2, n + 1)
            shift = 0 if left else 1
            conns += [_conn("approach", "middle", i + shift, i) for i in range(n + 1)]
            conns += [_conn("middle", "downstream", i + shift, i) for i in range(n)]
            last = "middle"
    else:
        mainline("motorway", "join", f["approach_m"], n)
        # the ramp comes in from the right at a shallow angle, ramp_m long, and meets the lane it feeds
        # (the acceleration lane, or the motorway's right lane) side by side, not across the others
        rl, R = f["ramp_lanes"], f["ramp_m"]
        feeds = n if f["layout"] == "on_ramp" else n - 1  # lanes left of the fed lane, on the edge after
        end = _lane_line(feeds, n + 1 if f["layout"] == "on_ramp" else n, width, spread)
        side = end - 25.0

        def ramp_xy(t: float):  # t = 0 at the ramp's entry, 1 where it meets the road
            return path.xy(s - R * 0.97 * (1 - t), end + (side - end) * (1 - t))

        start = ramp_xy(0.0)
        nodes.append(_node("ramp_entry", start))
        ramp_shape = " ".join("{},{}".format(*ramp_xy(t)) for t in (0.0, 0.5, 0.8, 1.0))
        if rl == 2:  # a two-lane ramp whose right lane ends: it narrows to one before the join
            mid = ramp_xy(0.5)  # the shape's second point
            nodes.append(_node("ramp_narrow", mid, rad))
            pts = ramp_shape.split()
            edges.append(_edge("ramp_wide", "ramp_entry", "ramp_narrow", 2, v * 0.8, 5, spread, " ".join(pts[:2])))
            edges.append(_edge("ramp", "ramp_narrow", "join", 1, v * 0.8, 5, spread, " ".join([pts[1], *pts[2:]])))
            conns.append(_conn("ramp_wide", "ramp", 1, 0))
            ramp = ["ramp_wide", "ramp"]
        else:
            edges.append(_edge("ramp", "ramp_entry", "join", 1, v * 0.8, 5, spread, ramp_shape))
            ramp = ["ramp"]
        if f["layout"] == "on_ramp":
            L = f["merge_section_m"]
            nodes.append(_node("accel_end", path.xy(s + L), rad))
            edges.append(_edge("accel", "join", "accel_end", n + 1, v, 10, spread, path.shape(s, s + L)))
            s += L
            main.append("accel")
            conns.append(_conn("ramp", "accel", 0, 0))
            conns += [_conn("motorway", "accel", i, i + 1) for i in range(n)]
            conns += [_conn("accel", "downstream", i + 1, i) for i in range(n)]
            if f["accel_end"] == "joins":  # the acceleration lane goes on through a minor link
                conns.append(_conn("accel", "downstream", 0, 0))
            last = "accel"
        else:  # a junction merge: the ramp must yield to the motorway's right lane, no acceleration lane
            conns.append(_conn("ramp", "downstream", 0, 0))
            conns += [_conn("motorway", "downstream", i, i) for i in range(n)]
            last = "motorway"
    frm = edges[-1].split('to="')[1].split('"')[0] if last != "motorway" else "join"
    D = f["downstream_m"]
    tail: list[list[str]] = [["downstream"]]
    if f["exit"]:  # an exit lane opens on the right and leads only to an off-ramp
        a = D * 0.5
        nodes.append(_node("exit_open", path.xy(s + a), rad))
        nodes.append(_node("diverge", path.xy(s + a + 150.0), rad))
        nodes.append(_node("end", path.xy(s + D + 150.0)))
        off_line = _lane_line(n, n + 1, width, spread)  # the off-ramp leaves from the exit lane
        off_end = path.xy(s + a + 350.0, off_line - 60.0)
        nodes.append(_node("off_end", off_end))
        edges.append(_edge("downstream", frm, "exit_open", n, v, 10, spread, path.shape(s, s + a)))
        edges.append(_edge("exit_lane", "exit_open", "diverge", n + 1, v, 10, spread, path.shape(s + a, s + a + 150)))
        edges.append(_edge("onward", "diverge", "end", n, v, 10, spread, path.shape(s + a + 150, s + D + 150)))
        d0 = path.xy(s + a + 150.0, off_line)
        edges.append(
            _edge(
                "off_ramp",
                "diverge",
                "off_end",
                1,
                round(v * 0.7, 1),
                5,
                spread,
                f"{d0[0]},{d0[1]} {off_end[0]},{off_end[1]}",
            )
        )
        conns += [_conn("downstream", "exit_lane", i, i + 1) for i in range(n)]
        conns += [_conn("exit_lane", "onward", i + 1, i) for i in range(n)]
        conns.append(_conn("exit_lane", "off_ramp", 0, 0))
        tail = [["downstream", "exit_lane", "onward"], ["downstream", "exit_lane", "off_ramp"]]
    else:
        nodes.append(_node("end", path.xy(s + D)))
        edges.append(_edge("downstream", frm, "end", n, v, 10, spread, path.shape(s, s + D)))
    routes = [[*main, *t] for t in tail]
    if ramp:
        routes += [[*ramp, *main[1:], *t] for t in tail[:1]]
    xml = {
        "nod": "<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n",
        "edg": "<edges>\n" + "\n".join(edges) + "\n</edges>\n",
        "con": "<connections>\n" + "\n".join(conns) + "\n</connections>\n",
    }
    return xml, routes


def generate_road(seed: int) -> GeneratedRoad:
    """The road of ``seed``: features drawn, the network built (cached), the routes through it."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"road.seed must be an integer >= 0, got {seed!r}")
    f = _draw(np.random.default_rng(int(seed)))
    xml, routes = road_xml(f)
    net = build_plain(xml, "generated")
    return GeneratedRoad(int(seed), str(net), tuple(tuple(r) for r in routes), float(f["speed_mps"]), f)


def generate_roads(n: int, first_seed: int = 0) -> list[GeneratedRoad]:
    """``n`` roads of consecutive seeds from ``first_seed``."""
    return [generate_road(first_seed + i) for i in range(n)]
