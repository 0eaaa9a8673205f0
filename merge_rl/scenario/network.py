"""The preset roads, built at run time with SUMO's own ``netconvert`` and cached by their XML.

Each preset is plain node / edge / connection XML (junction radius 0 keeps lane lengths exact),
turned into a ``.net.xml`` once per parameter set; :mod:`merge_rl.scenario.road` then reads any
network, preset or not, with sumolib. The presets (``conf/road/<name>.yaml``):

- ``lane_drop``: edge ``approach`` (two lanes, ``approach_length_m``) whose right lane (index 0)
  has no downstream connection, then edge ``downstream`` (one lane). The paper's road.
- ``lane_drop_3``: the same with three approach lanes and two downstream: the right lane drops.
- ``on_ramp``: a two-lane ``motorway`` (``approach_length_m``) and a one-lane ``ramp``
  (``ramp_length_m``) meet at node ``join``; the ramp continues as the right lane of ``accel``
  (three lanes, ``accel_length_m``), an acceleration lane that ends at node ``accel_end``; then
  ``downstream`` (two lanes).
- ``bottleneck``: Flow's BottleneckNetwork, merges in stages: edge ``four`` (four lanes,
  ``approach_length_m``), a zipper junction into ``two`` (two lanes, ``middle_length_m``), another
  into ``one`` (one lane, ``downstream_length_m``); lane i feeds lane i // 2, so every lane but the
  left one joins another (two lanes feed one) at a junction.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

#: the routes of each preset: lists of edge ids from an entry to the exit
PRESET_ROUTES: dict[str, list[list[str]]] = {
    "lane_drop": [["approach", "downstream"]],
    "lane_drop_3": [["approach", "downstream"]],
    "on_ramp": [["motorway", "accel", "downstream"], ["ramp", "accel", "downstream"]],
    "bottleneck": [["four", "two", "one"]],
}


class SumoNotFoundError(RuntimeError):
    """The SUMO binaries (package ``eclipse-sumo``) are missing."""


def sumo_binary(name: str = "sumo") -> str:
    """Path of a SUMO tool (``sumo``, ``netconvert``, ``sumo-gui``) from eclipse-sumo, else $SUMO_HOME or $PATH."""
    candidates = []
    try:
        import sumo  # eclipse-sumo

        candidates.append(Path(sumo.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise SumoNotFoundError(
        f"SUMO binary '{name}' not found: install it with `pip install eclipse-sumo==1.28.0` "
        "(or set SUMO_HOME to a SUMO installation)"
    )


def cache_dir() -> Path:
    root = os.environ.get("MERGE_RL_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "merge_rl")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _nodes(*nodes: tuple) -> str:
    lines = [f'  <node id="{i}" x="{x}" y="{y}" type="priority"{extra}/>' for i, x, y, extra in nodes]
    return "<nodes>\n" + "\n".join(lines) + "\n</nodes>\n"


def _edges(speed: float, *edges: tuple) -> str:
    lines = [f'  <edge id="{i}" from="{a}" to="{b}" numLanes="{n}" speed="{speed}"/>' for i, a, b, n in edges]
    return "<edges>\n" + "\n".join(lines) + "\n</edges>\n"


def _connections(*conns: tuple) -> str:
    lines = [f'  <connection from="{a}" to="{b}" fromLane="{i}" toLane="{j}"/>' for a, b, i, j in conns]
    return "<connections>\n" + "\n".join(lines) + "\n</connections>\n"


def lane_drop_xml(
    approach_length_m: float = 300.0, downstream_length_m: float = 500.0, speed_limit_mps: float = 25.0, lanes: int = 2
) -> dict[str, str]:
    """``lanes`` approach lanes whose right one ends; ``lanes - 1`` downstream."""
    L, end, v = approach_length_m, approach_length_m + downstream_length_m, speed_limit_mps
    return {
        "nod": _nodes(("entry", 0, 0, ""), ("merge", L, 0, ' radius="0"'), ("exit", end, 0, "")),
        "edg": _edges(v, ("approach", "entry", "merge", lanes), ("downstream", "merge", "exit", lanes - 1)),
        "con": _connections(*(("approach", "downstream", i, i - 1) for i in range(1, lanes))),
    }


def on_ramp_xml(
    approach_length_m: float = 300.0,
    ramp_length_m: float = 200.0,
    accel_length_m: float = 200.0,
    downstream_length_m: float = 500.0,
    speed_limit_mps: float = 25.0,
) -> dict[str, str]:
    """A one-lane ramp joining a two-lane motorway through an acceleration lane that ends."""
    L, A, v = approach_length_m, accel_length_m, speed_limit_mps
    rise = min(30.0, ramp_length_m / 2)  # the ramp comes in from the right at a shallow angle
    run = math.sqrt(ramp_length_m**2 - rise**2)
    return {
        "nod": _nodes(
            ("entry", 0, 0, ""),
            ("ramp_entry", round(L - run, 3), -rise, ""),
            ("join", L, 0, ' radius="0"'),
            ("accel_end", L + A, 0, ' radius="0"'),
            ("exit", L + A + downstream_length_m, 0, ""),
        ),
        "edg": _edges(
            v,
            ("motorway", "entry", "join", 2),
            ("ramp", "ramp_entry", "join", 1),
            ("accel", "join", "accel_end", 3),
            ("downstream", "accel_end", "exit", 2),
        ),
        "con": _connections(
            ("motorway", "accel", 0, 1),
            ("motorway", "accel", 1, 2),
            ("ramp", "accel", 0, 0),
            ("accel", "downstream", 1, 0),
            ("accel", "downstream", 2, 1),
        ),
    }


def bottleneck_xml(
    four_length_m: float = 550.0,
    two_length_m: float = 280.0,
    one_length_m: float = 155.0,
    speed_limit_mps: float = 23.0,
) -> dict[str, str]:
    """Four lanes, two, one, through zipper junctions (Flow's radius of 20 m); lane i feeds lane i // 2."""
    a, b, end, v = (
        four_length_m,
        four_length_m + two_length_m,
        four_length_m + two_length_m + one_length_m,
        speed_limit_mps,
    )
    zipper = ' type="zipper" radius="20"'
    nodes = [("entry", 0, ""), ("to_two", a, zipper), ("to_one", b, zipper), ("exit", end, "")]
    lines = [f'  <node id="{i}" x="{x}" y="0"{extra}/>' for i, x, extra in nodes]
    edges = _edges(v, ("four", "entry", "to_two", 4), ("two", "to_two", "to_one", 2), ("one", "to_one", "exit", 1))
    return {
        "nod": "<nodes>\n" + "\n".join(lines) + "\n</nodes>\n",
        "edg": edges.replace('"/>', '" spreadType="center"/>'),
        "con": _connections(
            *(("four", "two", i, i // 2) for i in range(4)), ("two", "one", 0, 0), ("two", "one", 1, 0)
        ),
    }


def build_plain(xml: dict[str, str], stem: str = "merge") -> Path:
    """The ``.net.xml`` of plain node / edge / connection XML, running netconvert on a cache miss.

    The cache key hashes the XML, so any parameter change gives a new file; writes go to a
    temporary folder renamed into place, so concurrent workers never read a half-written net.
    """
    key = hashlib.sha256(json.dumps(xml, sort_keys=True).encode()).hexdigest()[:16]
    target = cache_dir() / f"{stem}_{key}"
    net = target / f"{stem}.net.xml"
    if net.is_file():
        return net
    tmp = Path(tempfile.mkdtemp(prefix=f".{stem}_{key}_", dir=cache_dir()))
    for ext, text in xml.items():
        (tmp / f"{stem}.{ext}.xml").write_text(text)
    files = {"nod": "--node-files", "edg": "--edge-files", "con": "--connection-files"}
    cmd = [sumo_binary("netconvert")]
    for ext, flag in files.items():
        if ext in xml:
            cmd += [flag, str(tmp / f"{stem}.{ext}.xml")]
    cmd += [
        "--output-file",
        str(tmp / f"{stem}.net.xml"),
        "--no-turnarounds",
        "true",
        "--default.junctions.radius",
        "0",
        "--no-warnings",
        "true",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"netconvert failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    try:
        os.rename(tmp, target)
    except OSError:  # another process won the race: use its copy
        shutil.rmtree(tmp, ignore_errors=True)
    return net


def preset_network(
    preset: str,
    approach_length_m: float = 300.0,
    downstream_length_m: float = 500.0,
    speed_limit_mps: float = 25.0,
    ramp_length_m: float = 200.0,
    accel_length_m: float = 200.0,
    middle_length_m: float = 280.0,
) -> Path:
    """The generated ``.net.xml`` of a preset road (:data:`PRESET_ROUTES`)."""
    if preset == "lane_drop":
        return build_plain(lane_drop_xml(approach_length_m, downstream_length_m, speed_limit_mps))
    if preset == "lane_drop_3":
        return build_plain(
            lane_drop_xml(approach_length_m, downstream_length_m, speed_limit_mps, lanes=3), "lane_drop_3"
        )
    if preset == "on_ramp":
        return build_plain(
            on_ramp_xml(approach_length_m, ramp_length_m, accel_length_m, downstream_length_m, speed_limit_mps),
            "on_ramp",
        )
    if preset == "bottleneck":
        return build_plain(
            bottleneck_xml(approach_length_m, middle_length_m, downstream_length_m, speed_limit_mps), "bottleneck"
        )
    raise ValueError(f"no preset road {preset!r} (presets: {sorted(PRESET_ROUTES)})")
