"""Checks of user-supplied SUMO files (``env.net_file``, ``env.route_file``) before any SUMO starts.

The env reads positions, lanes and the merge point off the edge ids and lane indices of the
generated road (:mod:`merge_rl.scenario.network`), so a custom network must keep them: edge
``approach`` with two lanes whose right lane (index 0) ends at the merge point, then edge
``downstream``. A broken file would otherwise fail deep in SUMO or, worse, run on a different
road than the config says; each check raises :class:`ScenarioFileError` with one line saying what
is wrong and how to fix it, worded to follow the field name and path
(``env.net_file='road.net.xml' has no edge 'approach' ...``). Only the standard library's XML
parser is used (SUMO files are XML).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from merge_rl.scenario.demand import AV_PREFIX
from merge_rl.scenario.network import APPROACH_EDGE, DOWNSTREAM_EDGE

LENGTH_TOLERANCE_M = 0.5  # netconvert rounds lane lengths to 0.01 m; junction geometry may add a little


class ScenarioFileError(ValueError):
    """A user-supplied SUMO file is missing, malformed or does not describe the merge scenario."""


def _root(path: str | Path, tag: str, what: str) -> ET.Element:
    p = Path(path)
    if not p.exists():
        raise ScenarioFileError("does not exist")
    if not p.is_file():
        raise ScenarioFileError("is not a file")
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as e:
        raise ScenarioFileError(f"is not valid XML ({e})") from None
    except OSError as e:
        raise ScenarioFileError(f"cannot be read ({e.strerror})") from None
    if root.tag != tag:
        raise ScenarioFileError(f"is not a SUMO {what}: its root element is <{root.tag}>, not <{tag}>")
    return root


def _lane_lengths(net: ET.Element) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for e in net.findall("edge"):
        if e.get("function") is not None or not e.get("id"):
            continue  # internal (junction) edges
        try:
            out[e.get("id")] = [float(lane.get("length")) for lane in e.findall("lane")]
        except (TypeError, ValueError):
            raise ScenarioFileError(f"has a lane of edge {e.get('id')!r} without a numeric length") from None
    return out


def check_network(path: str | Path, approach_length_m: float, downstream_length_m: float) -> set[str]:
    """Refuse a network that is not the merge road the rest of the config describes; return its edge ids."""
    root = _root(path, "net", "network (.net.xml)")
    edges = _lane_lengths(root)
    for edge in (APPROACH_EDGE, DOWNSTREAM_EDGE):
        if edge not in edges:
            raise ScenarioFileError(f"has no edge {edge!r} (edges: {sorted(edges)}); the env needs the edges "
                                    f"{APPROACH_EDGE!r} (2 lanes) and {DOWNSTREAM_EDGE!r}")
    if len(edges[APPROACH_EDGE]) != 2:
        raise ScenarioFileError(f"has {len(edges[APPROACH_EDGE])} lane(s) on edge {APPROACH_EDGE!r}, expected 2 "
                                "(lane 0 ends at the merge point, lane 1 continues)")
    if not edges[DOWNSTREAM_EDGE]:
        raise ScenarioFileError(f"has no lane on edge {DOWNSTREAM_EDGE!r}")
    for edge, lengths, name in ((APPROACH_EDGE, edges[APPROACH_EDGE], "approach_length_m"),
                                (DOWNSTREAM_EDGE, edges[DOWNSTREAM_EDGE], "downstream_length_m")):
        want = approach_length_m if edge == APPROACH_EDGE else downstream_length_m
        got = max(lengths)
        if not abs(got - want) <= LENGTH_TOLERANCE_M:
            raise ScenarioFileError(f"has edge {edge!r} {got:g} m long but env.{name}={want:g}: "
                                    f"set env.{name}={got:g}")
    ending = [c for c in root.findall("connection")
              if c.get("from") == APPROACH_EDGE and c.get("fromLane") == "0" and c.get("to") == DOWNSTREAM_EDGE]
    if ending:
        raise ScenarioFileError(f"continues lane 0 of {APPROACH_EDGE!r} into {DOWNSTREAM_EDGE!r}; "
                                "the right lane must end at the merge point")
    through = [c for c in root.findall("connection")
               if c.get("from") == APPROACH_EDGE and c.get("fromLane") == "1" and c.get("to") == DOWNSTREAM_EDGE]
    if not through:
        raise ScenarioFileError(f"has no connection from lane 1 of {APPROACH_EDGE!r} to {DOWNSTREAM_EDGE!r}; "
                                "nothing could pass the merge point")
    return set(edges)


def check_routes(path: str | Path, edges: set[str]) -> None:
    """Refuse a route file SUMO would reject on our network, or one without any AV to control."""
    root = _root(path, "routes", "route file (<routes>)")
    used: list[tuple[str, str]] = []  # (what, edge id)
    for r in root.iter("route"):
        used += [(f"route {r.get('id') or '(inline)'!r}", e) for e in (r.get("edges") or "").split()]
    for tag in ("trip", "flow", "vehicle"):
        for v in root.iter(tag):
            used += [(f"{tag} {v.get('id')!r}", v.get(k)) for k in ("from", "to") if v.get(k)]
    for what, edge in used:
        if edge not in edges:
            raise ScenarioFileError(f"has {what} using edge {edge!r}, which is not in the network (edges: {sorted(edges)})")
    ids = [v.get("id") or "" for tag in ("vehicle", "trip", "flow") for v in root.iter(tag)]
    if not ids:
        raise ScenarioFileError("has no <vehicle>, <trip> or <flow>")
    if not any(i.startswith(AV_PREFIX) for i in ids):
        raise ScenarioFileError(f"has no AV: the policy controls the vehicles whose id starts with "
                                f"{AV_PREFIX!r} (a flow 'av.f' makes vehicles 'av.f.0', 'av.f.1', ...)")
