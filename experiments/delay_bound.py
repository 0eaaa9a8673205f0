"""How much delay any policy can remove: a point-queue bound on the cooperative scenario's episodes.

    python experiments/delay_bound.py [--seeds 1000..1009] [--demand medium high] [--capacities ...]
                                      [--rules-summary experiments/results/cooperative_rules_av0.6/summary.csv]
                                      [--json PATH]

Why: the cooperative bar asks for a trained policy at <= 0.9x the best rule's mean delay. In an
overloaded bottleneck the delay is set by how fast the merge discharges; no timing of merges or
yields can beat the queue that the discharge rate implies. This script replays the exact
departures of the evaluation's episodes (the env's episode seeds, ``merge_rl.scenario.demand``)
through a FIFO point queue at the merge (:mod:`merge_rl.analysis.bounds`): each vehicle reaches
it a free-flow time after its departure (the road's first merge point, from its furthest entry, at
the speed limit) and is served at ``3600 / capacity`` s headways; its queueing delay is counted as the env's metric counts
delay: every vehicle due by the horizon, delay so far for those still queued at it. Reported per
demand level and capacity: the mean queueing delay over the seeds, and what that implies for the bar.

Reading: with the merge's measured queue discharge (``experiments/bottleneck_capacity.py``,
2,521 veh/h), the queue alone gives a floor; the best rule's measured delay minus that floor is
the rest (insertion, car following, merging). Keeping that rest fixed, the script prints the
capacity the merge would need for 0.9x the best rule: what a policy must add to the discharge rate
(avoid the capacity drop of a breaking-down merge) rather than to merge timing.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from pathlib import Path

from merge_rl.analysis.bounds import MEASURED_CAPACITY_VPH, capacity_for, episode_departures, queue_delay
from merge_rl.composition import compose


def best_rules(path: Path) -> dict[str, tuple[str, float]]:
    """``{demand: (rule, mean delay)}`` of the lowest mean_delay_s per demand in an evaluation summary.csv."""
    best: dict[str, tuple[str, float]] = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            if row["policy"].startswith("trained") or "mean_delay_s_mean" not in row:
                continue
            value = float(row["mean_delay_s_mean"])
            if row["demand"] not in best or value < best[row["demand"]][1]:
                best[row["demand"]] = (row["policy"], value)
    return best


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(1000, 1010)))
    p.add_argument("--demand", nargs="+", default=["medium", "high"])
    p.add_argument("--capacities", type=float, nargs="+", default=[2400, 2521, 2600, 2700, 2800])
    p.add_argument(
        "--rules-summary",
        type=Path,
        default=Path(__file__).resolve().parent / "results" / "cooperative_rules_av0.6" / "summary.csv",
    )
    p.add_argument("--overrides", nargs="*", default=["scenario=cooperative"])
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)

    env = compose(a.overrides).env
    road = env.road_model
    free_flow_s = road.merge_points[0] / env.speed_limit_mps
    best = best_rules(a.rules_summary) if a.rules_summary.exists() else {}
    results = {"free_flow_s": free_flow_s, "horizon_s": env.episode_s, "seeds": a.seeds, "levels": {}}
    print(
        f"free-flow time to the merge {free_flow_s:.1f} s, horizon {env.episode_s:g} s, seeds {a.seeds[0]}.."
        f"{a.seeds[-1]}, AV share {env.av_share:g}"
    )
    print(
        "| demand [veh/h] | "
        + " | ".join(f"queue delay at {c:g} veh/h [s]" for c in a.capacities)
        + " | best rule [s] | rest: best rule - queue at 2,521 [s] | capacity for 0.9x best rule [veh/h] |"
    )
    print("|---" * (len(a.capacities) + 4) + "|")
    for level in a.demand:
        flow = env.demand_levels_vph[level]
        departures = episode_departures(env, level, a.seeds)
        by_capacity = {
            c: statistics.fmean(queue_delay(d, c, free_flow_s, env.episode_s) for d in departures) for c in a.capacities
        }
        row = {"flow_vph": flow, "queue_delay_s": {f"{c:g}": v for c, v in by_capacity.items()}}
        floor = statistics.fmean(queue_delay(d, MEASURED_CAPACITY_VPH, free_flow_s, env.episode_s) for d in departures)
        cells = ["-", "-", "-"]
        if level in best:
            rule, delay = best[level]
            rest = delay - floor
            need = capacity_for(0.9 * delay - rest, departures, free_flow_s, env.episode_s, MEASURED_CAPACITY_VPH)
            row.update(
                best_rule=rule,
                best_rule_delay_s=delay,
                rest_s=rest,
                capacity_for_bar_vph=need,
                capacity_gain_for_bar=need / MEASURED_CAPACITY_VPH - 1,
            )
            cells = [
                f"{delay:.1f} ({rule})",
                f"{rest:.1f}",
                f"{need:.0f} (+{100 * (need / MEASURED_CAPACITY_VPH - 1):.1f}%)",
            ]
        results["levels"][level] = row
        print(
            f"| {level} ({flow:g}) | "
            + " | ".join(f"{by_capacity[c]:.1f}" for c in a.capacities)
            + " | "
            + " | ".join(cells)
            + " |"
        )
    if a.json:
        a.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
