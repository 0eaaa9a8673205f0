"""Can easing off upstream keep the merge from breaking down? An oracle metering rule, swept.

    python experiments/oracle_metering.py [--seeds 2000 ... 2009] [--demand medium high]
                                          [--zipper-m 100 150] [--lanes both ending]
                                          [--trigger-mps 10 12 14 16] [--from-m 100 200 250]
                                          [--window-m 60 150] [--hold-mps 0] [--overrides env.episode_s=60 ...]
                                          [--out experiments/results] [--csv PATH]

Why: ``experiments/delay_bound.py`` shows that the cooperative bar (0.9x the best rule's
delay) needs the merge to discharge ~2.3% more than its measured queue discharge, i.e. a merge
that does not break down; the only tool the cooperative action set offers for that is easing off,
which can hold traffic upstream (mainline metering) so that the merge area keeps flowing. This
script asks whether *any* use of it pays, with more information than a policy has: the rule reads
SUMO's global state (libsumo, the env's own simulation in this process) every decision.

The rule (:class:`OracleMeter`): ending-lane AVs request the merge within ``zipper_m`` of the merge
point (zipper); while the mean speed of the vehicles within ``window_m`` before the road's first
merge point and 50 m after it (every lane of the routes, by route coordinate ``s``; on lane_drop the
last ``window_m`` of both approach lanes and the first 50 m downstream) is below ``trigger_mps``,
every AV at least ``from_m`` from the merge point eases off (``lanes=both``), or only those in the
ending lane (``lanes=ending``);
with ``hold_mps`` > 0 only while faster than that (a variable speed limit held by the AVs upstream)
instead of slowing further at every decision. With ``move_over_m`` > 0, AVs in a continuing lane
within that of the merge point move over, away from the lane the mergers come into, where the road
has a lane to move to (``lane_drop_3``, ``on_ramp``; the env makes the move over legal only there)
while a merger is just ahead of them in the adjacent lane (within ``move_over_gap_m``, bumper gap:
the ``courtesy`` rule's trigger, without its easing off).
On a road with several merge points (``bottleneck``: the 4 -> 2 and the 2 -> 1 zipper junctions)
``areas`` says which merge areas trigger: ``first`` (the road's first merge point, the AVs' distance
read as above), ``last`` (its last: the one-lane exit's merge) or ``each`` (every merge point's own
area: while one is slow, the AVs at least ``from_m`` upstream of that merge point ease off, by their
route coordinate, read from the env that the rule is bound to, :meth:`OracleMeter.bind`).
Scored through the evaluation's env and metrics (``run_job``'s rollout) on the rule sweep's tuning
seeds, next to ``zipper`` at the same ``zipper_m`` values and ``lc2013`` on the same seeds.

Writes ``<out>/oracle_metering<suffix>.json`` and ``.md`` (every setting's mean delay
and throughput per level, and the best setting's ratio to the best rule per level); ``--csv PATH``
also every episode of each setting in the evaluation's ``results.csv`` columns, so that
``experiments/cooperative_bar.py PATH RULES.csv --trained oracle_metering`` checks the oracle against
the whole bar (the paired per-seed interval included) on the same seeds.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import statistics
import time
from pathlib import Path

from merge_rl.analysis.oracle import AREAS, OracleMeter, episode_rows, oracle_module, summarise
from merge_rl.evaluation.evaluate import compose_eval

SCENARIO = "cooperative"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(2000, 2010)), help="tuning seeds")
    p.add_argument("--demand", nargs="+", default=["medium", "high"])
    p.add_argument("--zipper-m", type=float, nargs="+", default=[100.0, 150.0])
    p.add_argument("--lanes", nargs="+", default=["both", "ending"], choices=["both", "ending"])
    p.add_argument("--trigger-mps", type=float, nargs="+", default=[10.0, 12.0, 14.0, 16.0])
    p.add_argument("--from-m", type=float, nargs="+", default=[100.0, 200.0, 250.0])
    p.add_argument("--window-m", type=float, nargs="+", default=[60.0, 150.0])
    p.add_argument(
        "--hold-mps",
        type=float,
        nargs="+",
        default=[0.0],
        help="ease off only while faster than this (0: at every triggered decision)",
    )
    p.add_argument(
        "--move-over-m",
        type=float,
        nargs="+",
        default=[0.0],
        help="continuing-lane AVs within this of the merge move over where the road has a lane to (0: never)",
    )
    p.add_argument(
        "--areas",
        nargs="+",
        default=["first"],
        choices=list(AREAS),
        help="the merge areas that trigger: the first merge point's, the last's, or each one's",
    )
    p.add_argument("--overrides", nargs="*", default=[], help="further evaluation overrides")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    p.add_argument("--suffix", default="", help="appended to the output files' stem (oracle_metering<suffix>.md)")
    p.add_argument(
        "--csv",
        type=Path,
        default=None,
        help="every setting's episode rows, in the evaluation's results.csv columns (policy "
        "oracle_metering, or oracle_metering_<k> for the k-th of several settings), for "
        "experiments/cooperative_bar.py --trained oracle_metering",
    )
    a = p.parse_args(argv)

    def cfg(policy: str, *extra: str):
        return compose_eval(
            [
                f"scenario={SCENARIO}",
                *a.overrides,
                f"policies=[{policy}]",
                f"seeds=[{','.join(map(str, a.seeds))}]",
                f"demand=[{','.join(a.demand)}]",
                *extra,
            ]
        )

    env = cfg("zipper").env
    load_start, wall0 = os.getloadavg()[0], time.perf_counter()
    rules = {"lc2013": summarise(episode_rows(cfg("lc2013"), None), a.demand)}
    for z in a.zipper_m:
        rules[f"zipper {z:g} m"] = summarise(episode_rows(cfg("zipper", f"rules.zipper_m={z}"), None), a.demand)
    settings, episodes = [], []
    grid = itertools.product(
        a.zipper_m, a.lanes, a.trigger_mps, a.from_m, a.window_m, a.hold_mps, a.move_over_m, a.areas
    )
    for z, lanes, trigger, from_m, window, hold, move, areas in grid:
        module = oracle_module(
            OracleMeter(
                z,
                from_m,
                trigger,
                lanes,
                window,
                env.road_model,
                hold,
                env.speed_limit_mps,
                move,
                10.0,
                env.neighbour_range_m,
                areas,
            )
        )
        params = dict(
            zipper_m=z,
            lanes=lanes,
            trigger_mps=trigger,
            from_m=from_m,
            window_m=window,
            hold_mps=hold,
            move_over_m=move,
            areas=areas,
        )
        rows = episode_rows(cfg("zipper"), module)
        episodes.append(rows)
        settings.append({"params": params, "levels": summarise(rows, a.demand)})
        print(params, {lv: round(v["mean_delay_s"], 2) for lv, v in settings[-1]["levels"].items()}, flush=True)
    best_rule = {lv: min(rules, key=lambda r: rules[r][lv]["mean_delay_s"]) for lv in a.demand}

    def criterion(s):
        return statistics.fmean(s["levels"][lv]["mean_delay_s"] for lv in a.demand)

    best = min(settings, key=criterion) if settings else None
    result = dict(
        config=dict(
            scenario=SCENARIO,
            seeds=a.seeds,
            demand=a.demand,
            av_share=env.av_share,
            episode_s=env.episode_s,
            overrides=a.overrides,
        ),
        rules=rules,
        best_rule=best_rule,
        settings=settings,
        best=best,
        best_ratio={
            lv: best["levels"][lv]["mean_delay_s"] / rules[best_rule[lv]][lv]["mean_delay_s"] for lv in a.demand
        }
        if best
        else None,
        wall_s=time.perf_counter() - wall0,
        load_average_start=load_start,
        load_average_end=os.getloadavg()[0],
    )

    def cells(levels):
        return " | ".join(f"{levels[lv]['mean_delay_s']:.2f} / {levels[lv]['throughput_vph']:.0f}" for lv in a.demand)

    head = "| " + " | ".join(f"{lv}: delay [s] / throughput [veh/h]" for lv in a.demand) + " |"
    md = [
        "## Oracle metering, scenario=cooperative",
        "",
        f"Tuning seeds {a.seeds}, AV share {env.av_share:g}, {env.episode_s:g} s episodes, one per (setting, level, "
        f"seed); means over seeds. Generated by `experiments/oracle_metering.py` in {result['wall_s']:.0f} s.",
        "",
        "| rule " + head,
        "|---" * (1 + len(a.demand)) + "|",
    ]
    md += [f"| {name} | {cells(levels)} |" for name, levels in rules.items()]
    md += [
        "",
        "| zipper_m | lanes | trigger [m/s] | from [m] | window [m] | hold [m/s] | move over [m] | areas " + head,
        "|---" * (8 + len(a.demand)) + "|",
    ]
    md += [
        f"| {s['params']['zipper_m']:g} | {s['params']['lanes']} | {s['params']['trigger_mps']:g} | "
        f"{s['params']['from_m']:g} | {s['params']['window_m']:g} | {s['params']['hold_mps']:g} | "
        f"{s['params']['move_over_m']:g} | {s['params']['areas']} | {cells(s['levels'])} |"
        for s in settings
    ]
    if best:
        md += [
            "",
            "Best setting (mean delay over the levels): "
            + ", ".join(f"{k}={v}" for k, v in best["params"].items())
            + "; ratio to the best rule: "
            + ", ".join(f"{lv} {result['best_ratio'][lv]:.3f} ({best_rule[lv]})" for lv in a.demand),
        ]
    text = "\n".join(md) + "\n"
    print("\n" + text)
    a.out.mkdir(parents=True, exist_ok=True)
    stem = a.out / f"oracle_metering{a.suffix}"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    stem.with_suffix(".md").write_text(text)
    if a.csv and episodes:
        names = ["oracle_metering"] if len(episodes) == 1 else [f"oracle_metering_{k}" for k in range(len(episodes))]
        table = [{"policy": name, **row} for name, rows in zip(names, episodes) for row in rows]
        with a.csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(table[0]))
            writer.writeheader()
            writer.writerows(table)


if __name__ == "__main__":
    main()
