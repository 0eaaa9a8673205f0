"""The point-queue delay bound: the exact departures of the env's episodes through a FIFO queue at
the merge (``experiments/delay_bound.py``'s table, ``benchmarks/headroom.py``'s bound)."""

from __future__ import annotations

import dataclasses
import statistics

#: experiments/results/bottleneck_capacity.json: LC2013's discharge downstream of a standing queue on lane_drop
MEASURED_CAPACITY_VPH = 2521.0


def queue_delay(departures: list[float], capacity_vph: float, free_flow_s: float, horizon_s: float) -> float:
    """Mean point-queue delay [s] at the merge of the vehicles due by ``horizon_s`` (delay so far at the horizon):
    each vehicle reaches the merge ``free_flow_s`` after its departure and is served at ``3600 / capacity_vph``
    s headways."""
    headway, free, delays = 3600.0 / capacity_vph, 0.0, []
    for depart in departures:
        arrive = depart + free_flow_s
        start = max(arrive, free)
        free = start + headway
        delays.append(max(0.0, min(start, horizon_s) - min(arrive, horizon_s)))
    return statistics.fmean(delays) if delays else 0.0


def episode_departures(env, level: str, seeds: list[int]) -> list[list[float]]:
    """Every vehicle's departure time [s] in the env's episode of each seed at demand ``level``
    (``env``: an :class:`~merge_rl.config.EnvConfig`)."""
    from merge_rl.envs.merge_env import demand_spec, episode_seed
    from merge_rl.scenario.demand import entry_shares, sample_departures

    spec = demand_spec(dataclasses.replace(env, demand=level))  # the env's own episodes: its spec and seeds
    shares = entry_shares(env.road_model.entry_lanes, env.road_model.route_shares, spec.merging_lane_share)
    return [[t for t, _, _ in sample_departures(spec, episode_seed(s, 0), shares)] for s in seeds]


def capacity_for(
    target_s: float,
    seeds_departures: list[list[float]],
    free_flow_s: float,
    horizon_s: float,
    low: float,
    high: float = 4000.0,
) -> float:
    """The smallest capacity [veh/h] whose mean queue delay is <= ``target_s`` (bisection)."""

    def mean(c):
        return statistics.fmean(queue_delay(d, c, free_flow_s, horizon_s) for d in seeds_departures)

    if mean(low) <= target_s:
        return low
    for _ in range(40):
        mid = (low + high) / 2
        low, high = (low, mid) if mean(mid) <= target_s else (mid, high)
    return high
