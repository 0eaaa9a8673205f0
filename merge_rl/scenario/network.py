"""The merge road, built at run time with SUMO's own ``netconvert`` and cached by parameters.

Geometry (x along the road, metres): nodes ``entry`` (0), ``merge`` (approach_length) and
``exit`` (approach_length + downstream_length). Edge ``approach`` has two lanes; its right lane
(index 0) has no downstream connection, so a vehicle on it must change left before the merge
point. Edge ``downstream`` has one lane. Junction radius 0 keeps the lane lengths exact.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

APPROACH_EDGE = "approach"
DOWNSTREAM_EDGE = "downstream"
ROUTE_EDGES = (APPROACH_EDGE, DOWNSTREAM_EDGE)


class SumoNotFoundError(RuntimeError):
    """The SUMO binaries (package ``eclipse-sumo``) are missing."""


@dataclass(frozen=True)
class RoadGeometry:
    approach_length_m: float = 300.0
    downstream_length_m: float = 500.0
    speed_limit_mps: float = 25.0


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


def _plain_xml(g: RoadGeometry) -> dict[str, str]:
    end = g.approach_length_m + g.downstream_length_m
    return {
        "nod": (
            "<nodes>\n"
            '  <node id="entry" x="0" y="0" type="priority"/>\n'
            f'  <node id="merge" x="{g.approach_length_m}" y="0" type="priority" radius="0"/>\n'
            f'  <node id="exit" x="{end}" y="0" type="priority"/>\n'
            "</nodes>\n"
        ),
        "edg": (
            "<edges>\n"
            f'  <edge id="{APPROACH_EDGE}" from="entry" to="merge" numLanes="2" speed="{g.speed_limit_mps}"/>\n'
            f'  <edge id="{DOWNSTREAM_EDGE}" from="merge" to="exit" numLanes="1" speed="{g.speed_limit_mps}"/>\n'
            "</edges>\n"
        ),
        "con": (
            "<connections>\n"
            f'  <connection from="{APPROACH_EDGE}" to="{DOWNSTREAM_EDGE}" fromLane="1" toLane="0"/>\n'
            "</connections>\n"
        ),
    }


def build_network(geometry: RoadGeometry) -> Path:
    """Return the path of the ``.net.xml`` for ``geometry``, running netconvert on a cache miss.

    The cache key hashes the plain XML inputs, so any parameter change gives a new file; writes go
    to a temporary folder renamed into place, so concurrent workers never read a half-written net.
    """
    xml = _plain_xml(geometry)
    key = hashlib.sha256(json.dumps(xml, sort_keys=True).encode()).hexdigest()[:16]
    target = cache_dir() / f"merge_{key}"
    net = target / "merge.net.xml"
    if net.is_file():
        return net
    tmp = Path(tempfile.mkdtemp(prefix=f".merge_{key}_", dir=cache_dir()))
    for ext, text in xml.items():
        (tmp / f"merge.{ext}.xml").write_text(text)
    cmd = [
        sumo_binary("netconvert"),
        "--node-files", str(tmp / "merge.nod.xml"),
        "--edge-files", str(tmp / "merge.edg.xml"),
        "--connection-files", str(tmp / "merge.con.xml"),
        "--output-file", str(tmp / "merge.net.xml"),
        "--no-turnarounds", "true",
        "--default.junctions.radius", "0",
        "--no-warnings", "true",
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
