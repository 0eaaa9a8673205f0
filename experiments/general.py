"""One policy for every road: trained policies and the rules on the presets and on generated roads held
out of training (:mod:`merge_rl.evaluation.road_suite`), high demand, the same seeds for each.

    python experiments/general.py [--checkpoint general=pretrained/general ...] [--rules lc2013 zipper ...]
                                  [--roads 20] [--first-road 500] [--seeds 1000 ... 1009]
                                  [--presets lane_drop lane_drop_3 on_ramp] [--lane-changes sumo_off_merging]
                                  [--workers 2] [--out experiments/results/general]
                                  [--rule-overrides rules.zipper_m=150 ...]

First each held-out road's discharge (``discharge.csv``, kept between runs; a road the project refuses
is a line of ``refusals.csv``), then one episode per road, control and seed: ``results.csv`` (rows as
they come in ``results.partial.csv``; rows already there are not run again) and ``summary.md``.
``--rule-overrides`` go to every road's evaluation config (the rules' parameters, e.g. a tuned
zipper distance): give such a run its own ``--out``, as its rows keep the rules' names.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from merge_rl.config import ConfigError
from merge_rl.evaluation.road_suite import (
    HELD_OUT_FIRST_SEED,
    PRESETS,
    ROW_KEYS,
    Case,
    generated_road,
    markdown,
    preset_road,
    run_case,
    summary,
)
from merge_rl.evaluation.safety import discharge_vph, rules_of
from merge_rl.scenario.road import RoadError


def _discharges(roads: list[int], path: Path) -> tuple[dict[int, float], dict[int, str]]:
    known, refused = {}, {}
    if path.exists():
        with path.open() as f:
            for r in csv.DictReader(f):
                if r["discharge_vph"]:
                    known[int(r["road"])] = float(r["discharge_vph"])
                else:
                    refused[int(r["road"])] = r["refused"]
    for road in roads:
        if road in known or road in refused:
            continue
        try:
            known[road] = discharge_vph(road)
        except (ConfigError, RoadError) as e:
            refused[road] = str(e).splitlines()[0][:300]
        print(f"road {road}: {known.get(road, refused.get(road))}", flush=True)
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["road", "discharge_vph", "refused"])
            for k in sorted(set(known) | set(refused)):
                w.writerow([k, known.get(k, ""), refused.get(k, "")])
    return known, refused


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", nargs="*", default=[], help="label=path of each trained policy")
    ap.add_argument("--rules", nargs="*", default=None, help="default: every rule of the cooperative set")
    ap.add_argument("--roads", type=int, default=20)
    ap.add_argument("--first-road", type=int, default=HELD_OUT_FIRST_SEED)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1000, 1010)))
    ap.add_argument("--presets", nargs="*", default=list(PRESETS))
    ap.add_argument("--lane-changes", default="sumo_off_merging")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/general"))
    ap.add_argument("--rule-overrides", nargs="*", default=[], help="evaluation overrides of every road (rules.*)")
    args = ap.parse_args(argv)
    if args.first_road < HELD_OUT_FIRST_SEED:
        ap.error(f"--first-road must be >= {HELD_OUT_FIRST_SEED}: roads below it are in the training mix")
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.first_road, args.first_road + args.roads))
    discharge, refused = _discharges(seeds, args.out / "discharge.csv")
    with (args.out / "refusals.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["road", "reason"])
        w.writerows(sorted(refused.items()))
    policies = [*(args.rules if args.rules is not None else rules_of("cooperative")), *args.checkpoint]
    extra = tuple(args.rule_overrides)
    roads = [(p, "preset", preset_road(p, args.lane_changes) + extra, 3030.0) for p in args.presets]
    for s in seeds:
        if s in discharge:
            over, flow = generated_road(s, discharge[s], args.lane_changes)
            roads.append((f"generated_{s}", "held_out", over + extra, flow))
    cases = [Case(r, k, o, p, s, f) for r, k, o, f in roads for p in policies for s in args.seeds]
    partial_path = args.out / "results.partial.csv"
    rows = []
    if partial_path.exists():
        with partial_path.open() as f:
            rows = [r for r in csv.DictReader(f) if not r["error"]]
    done = {(r["road"], r["policy"], int(r["seed"])) for r in rows}
    todo = [c for c in cases if (c.road, c.policy.split("=", 1)[0], c.seed) not in done]
    print(f"{len(cases)} cases, {len(todo)} to run", flush=True)
    new = not partial_path.exists()
    with partial_path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=ROW_KEYS)
        if new:
            writer.writeheader()
        t0 = time.time()
        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(run_case, c) for c in todo]
            for i, fut in enumerate(as_completed(futures), 1):
                row = fut.result()
                rows.append(row)
                writer.writerow(row)
                f.flush()
                if i % 20 == 0 or i == len(todo):
                    print(f"{i}/{len(todo)} in {time.time() - t0:.0f} s", flush=True)
    with (args.out / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=ROW_KEYS)
        writer.writeheader()
        writer.writerows(sorted(rows, key=lambda r: (r["road"], r["policy"], int(r["seed"]))))
    table, per_policy = summary(rows)
    (args.out / "summary.md").write_text(markdown(table, per_policy))
    print(markdown(table, per_policy))
    errors = [r for r in rows if r["error"]]
    if errors:
        print(f"{len(errors)} jobs raised, e.g. {errors[0]['error']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
