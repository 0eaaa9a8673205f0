"""Random demand with fluctuating flows: a route file per episode, drawn from a seed.

Per lane, arrivals are a Poisson process whose rate is piecewise constant over segments of
``segment_s`` seconds: ``rate = flow_vph * lane_share * f_episode * f_segment / 3600`` with
``f_episode ~ U(1 - a, 1 + a)`` drawn once per episode and ``f_segment ~ U(1 - b, 1 + b)`` per
segment (paper: "randomly spawning vehicles and fluctuating traffic flows"). Each vehicle is an
AV with probability ``av_share``. Everything comes from one ``numpy`` generator seeded by the
episode seed, so a seed names a demand exactly.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from merge_rl.scenario.network import ROUTE_EDGES

AV_PREFIX = "av."
HDV_PREFIX = "hdv."


@dataclass(frozen=True)
class DemandSpec:
    flow_vph: float  # total inflow over both lanes [veh/h]
    right_lane_share: float  # share entering on lane 0 (the ending lane)
    av_share: float
    horizon_s: float  # no departures after this time [s]
    episode_jitter: float = 0.2
    segment_jitter: float = 0.3
    segment_s: float = 60.0
    speed_limit_mps: float = 25.0


def is_av(vehicle_id: str) -> bool:
    return vehicle_id.startswith(AV_PREFIX)


def sample_departures(spec: DemandSpec, seed: int) -> list[tuple[float, int, bool]]:
    """Return ``(depart_time_s, lane, is_av)`` for every vehicle, sorted by time."""
    rng = np.random.default_rng(seed)
    shares = (spec.right_lane_share, 1.0 - spec.right_lane_share)
    f_episode = rng.uniform(1 - spec.episode_jitter, 1 + spec.episode_jitter, size=2)
    n_seg = max(1, int(np.ceil(spec.horizon_s / spec.segment_s)))
    f_segment = rng.uniform(1 - spec.segment_jitter, 1 + spec.segment_jitter, size=(n_seg, 2))
    out: list[tuple[float, int, bool]] = []
    for lane in (0, 1):
        for s in range(n_seg):
            rate = spec.flow_vph * shares[lane] * f_episode[lane] * f_segment[s, lane] / 3600.0
            t0, t1 = s * spec.segment_s, min((s + 1) * spec.segment_s, spec.horizon_s)
            n = rng.poisson(rate * (t1 - t0)) if rate > 0 else 0
            times = np.sort(rng.uniform(t0, t1, size=n))
            avs = rng.random(n) < spec.av_share
            out.extend((float(t), lane, bool(a)) for t, a in zip(times, avs))
    out.sort(key=lambda d: (d[0], d[1]))
    return out


def write_routes(spec: DemandSpec, seed: int, path: Path) -> Path:
    """Write the SUMO route file of episode ``seed`` to ``path`` (vehicle ids ``av.N`` / ``hdv.N``)."""
    lines = [
        "<routes>",
        # Krauss car-following for everyone; HDVs and AVs share SUMO's LC2013 model, whose
        # decisions the env switches off for AVs with lane-change mode 512 (design.md 1).
        f'  <vType id="hdv" carFollowModel="Krauss" laneChangeModel="LC2013" maxSpeed="{spec.speed_limit_mps}" color="200,200,200"/>',
        f'  <vType id="av" carFollowModel="Krauss" laneChangeModel="LC2013" maxSpeed="{spec.speed_limit_mps}" color="255,40,40"/>',
        f'  <route id="main" edges="{" ".join(ROUTE_EDGES)}"/>',
    ]
    for n, (t, lane, av) in enumerate(sample_departures(spec, seed)):
        vid = f"{AV_PREFIX if av else HDV_PREFIX}{n}"
        vtype = "av" if av else "hdv"
        lines.append(
            f'  <vehicle id="{vid}" type="{vtype}" route="main" depart="{t:.2f}" '
            f'departLane="{lane}" departPos="base" departSpeed="max"/>'
        )
    lines.append("</routes>")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path
