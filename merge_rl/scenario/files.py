"""Checks of a user-supplied route file (``env.route_file``) before any SUMO starts.

The network (``road.net_file``) is read and checked by :mod:`merge_rl.scenario.road`; a route
file must use the network's edges and hold an AV for the policy to control. A broken file would
otherwise fail deep in SUMO; each check raises :class:`ScenarioFileError` with one line saying
what is wrong and how to fix it, worded to follow the field name and path
(``env.route_file='flow.rou.xml' has no AV ...``). Only the standard library's XML parser is used.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from merge_rl.scenario.demand import AV_PREFIX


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
            raise ScenarioFileError(
                f"has {what} using edge {edge!r}, which is not in the network (edges: {sorted(edges)})"
            )
    ids = [v.get("id") or "" for tag in ("vehicle", "trip", "flow") for v in root.iter(tag)]
    if not ids:
        raise ScenarioFileError("has no <vehicle>, <trip> or <flow>")
    if not any(i.startswith(AV_PREFIX) for i in ids):
        raise ScenarioFileError(
            f"has no AV: the policy controls the vehicles whose id starts with "
            f"{AV_PREFIX!r} (a flow 'av.f' makes vehicles 'av.f.0', 'av.f.1', ...)"
        )
