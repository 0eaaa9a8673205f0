"""Random demand with fluctuating flows: a route file per episode, drawn from a seed.

Per entry lane (every lane of a route's first edge that does not leave the route,
:attr:`~merge_rl.scenario.road.Road.entry_lanes`), arrivals are a Poisson process whose rate is piecewise constant over segments of ``segment_s``
seconds: ``rate = flow_vph * entry_share * f_episode * f_segment / 3600`` with
``f_episode ~ U(1 - a, 1 + a)`` drawn once per episode and entry lane and ``f_segment ~ U(1 - b, 1 + b)``
per segment (paper: "randomly spawning vehicles and fluctuating traffic flows"). A route takes its
share of the flow (``road.route_shares``, or ``road.route_flows_vph`` / their sum); within a route that has lanes of both kinds, its lanes
that must merge take ``merging_lane_share`` of it and the others the rest, each kind split evenly
(else its lanes split it evenly). Each vehicle is an AV with probability ``av_share``. Everything
comes from one ``numpy`` generator seeded by the episode seed, so a seed names a demand exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from merge_rl.scenario.drivers import DriversConfig, hdv_vtype_xml

AV_PREFIX = "av."
HDV_PREFIX = "hdv."


@dataclass(frozen=True)
class DemandSpec:
    flow_vph: float  # total inflow over every entry lane [veh/h]
    merging_lane_share: float  # share of a route's inflow on its lanes that must merge (the ending lane)
    av_share: float
    horizon_s: float  # no departures after this time [s]
    episode_jitter: float = 0.2
    segment_jitter: float = 0.3
    segment_s: float = 60.0
    speed_limit_mps: float = 25.0


def is_av(vehicle_id: str) -> bool:
    return vehicle_id.startswith(AV_PREFIX)


def entry_shares(
    entries: Sequence[tuple[int, int, bool]], route_shares: Sequence[float], merging_lane_share: float
) -> list[float]:
    """The share of the total inflow of each entry lane ``(route, lane, merging)`` (module docstring)."""
    out = []
    for route, _, merging in entries:
        mine = [m for r, _, m in entries if r == route]
        n_merging = sum(mine)
        w = route_shares[route]
        if 0 < n_merging < len(mine):
            out.append(
                w * merging_lane_share / n_merging
                if merging
                else w * (1.0 - merging_lane_share) / (len(mine) - n_merging)
            )
        else:
            out.append(w / len(mine))
    return out


def sample_departures(
    spec: DemandSpec, seed: int, shares: Sequence[float] | None = None
) -> list[tuple[float, int, bool]]:
    """Return ``(depart_time_s, entry, is_av)`` for every vehicle, sorted by time; ``entry`` indexes
    ``shares``, each entry lane's share of the inflow (default: the lane-drop road's two lanes,
    the ending one first)."""
    if shares is None:
        shares = (spec.merging_lane_share, 1.0 - spec.merging_lane_share)
    n = len(shares)
    rng = np.random.default_rng(seed)
    f_episode = rng.uniform(1 - spec.episode_jitter, 1 + spec.episode_jitter, size=n)
    n_seg = max(1, int(np.ceil(spec.horizon_s / spec.segment_s)))
    f_segment = rng.uniform(1 - spec.segment_jitter, 1 + spec.segment_jitter, size=(n_seg, n))
    out: list[tuple[float, int, bool]] = []
    for lane in range(n):
        for s in range(n_seg):
            rate = spec.flow_vph * shares[lane] * f_episode[lane] * f_segment[s, lane] / 3600.0
            t0, t1 = s * spec.segment_s, min((s + 1) * spec.segment_s, spec.horizon_s)
            k = rng.poisson(rate * (t1 - t0)) if rate > 0 else 0
            times = np.sort(rng.uniform(t0, t1, size=k))
            avs = rng.random(k) < spec.av_share
            out.extend((float(t), lane, bool(a)) for t, a in zip(times, avs))
    out.sort(key=lambda d: (d[0], d[1]))
    return out


def write_routes(
    spec: DemandSpec,
    seed: int,
    path: Path,
    road,
    drivers: DriversConfig | None = None,
    departures: Sequence[tuple[float, int, bool]] | None = None,
) -> Path:
    """Write the SUMO route file of episode ``seed`` on ``road`` (a :class:`~merge_rl.scenario.road.Road`)
    to ``path`` (vehicle ids ``av.N`` / ``hdv.N``), the humans driven by ``drivers`` (None: ``krauss``).
    ``departures`` (``(time_s, entry, is_av)``, as :func:`sample_departures` returns) replace the
    sampled ones, e.g. a demand that ramps up."""
    route_ids = ["main"] if len(road.routes) == 1 else [f"route{k}" for k in range(len(road.routes))]
    lines = [
        "<routes>",
        # the humans' car-following model is theirs (merge_rl.scenario.drivers), the AVs' Krauss; both
        # share SUMO's LC2013 model, whose decisions the env switches off for AVs with lane-change mode 512.
        f"  {hdv_vtype_xml(drivers, spec.speed_limit_mps)}",
        f'  <vType id="av" carFollowModel="Krauss" laneChangeModel="LC2013" maxSpeed="{spec.speed_limit_mps}" color="255,40,40"/>',
        *(f'  <route id="{rid}" edges="{" ".join(r)}"/>' for rid, r in zip(route_ids, road.routes)),
    ]
    shares = entry_shares(road.entry_lanes, road.route_shares, spec.merging_lane_share)
    if departures is None:
        departures = sample_departures(spec, seed, shares)
    for n, (t, entry, av) in enumerate(departures):
        route, lane, _ = road.entry_lanes[entry]
        vid = f"{AV_PREFIX if av else HDV_PREFIX}{n}"
        vtype = "av" if av else "hdv"
        lines.append(
            f'  <vehicle id="{vid}" type="{vtype}" route="{route_ids[route]}" depart="{t:.2f}" '
            f'departLane="{lane}" departPos="base" departSpeed="max"/>'
        )
    lines.append("</routes>")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def departure_lanes(route_file: str | Path) -> dict[str, str]:
    """``{vehicle id: the lane id it enters on}`` of a route file's ``<vehicle>`` elements with a numeric
    ``departLane`` (the first edge of its route, named or embedded); others are left out."""
    import xml.etree.ElementTree as ET

    root = ET.parse(route_file).getroot()
    routes = {r.get("id"): r.get("edges", "").split() for r in root.iter("route") if r.get("id")}
    out = {}
    for el in root.iter("vehicle"):
        lane = el.get("departLane", "")
        inner = el.find("route")
        edges = inner.get("edges", "").split() if inner is not None else routes.get(el.get("route"), [])
        if lane.isdigit() and edges:
            out[el.get("id")] = f"{edges[0]}_{lane}"
    return out
