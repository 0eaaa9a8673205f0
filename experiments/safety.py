"""The safety suite on generated roads: every rule, each shipped policy sampling, and a random policy,
at 1.0-1.2x each road's measured discharge (:mod:`merge_rl.evaluation.safety`).

    python experiments/safety.py [--roads 200] [--first-road 0] [--seeds 1000 1001] [--episode-s 120]
                                 [--workers 2] [--out experiments/results/safety]

Writes ``results.csv`` (one row per episode), ``refusals.csv`` (roads the project cannot control, and
why) and ``summary.md`` (the table of ``docs/results/safety.md``) to ``--out``; rows are written as
they come (``results.partial.csv``), so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from merge_rl.evaluation.safety import ROW_KEYS, markdown_table, safety_suite


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--roads", type=int, default=200, help="generated roads (seeds first-road ...)")
    ap.add_argument("--first-road", type=int, default=0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001])
    ap.add_argument("--episode-s", type=float, default=120.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shipped", nargs="*", default=None, help="shipped policies (default: all of them)")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/safety"))
    args = ap.parse_args(argv)
    if args.roads < 1 or args.episode_s <= 0 or args.workers < 1:
        ap.error("--roads, --episode-s and --workers must be positive")
    args.out.mkdir(parents=True, exist_ok=True)
    partial = (args.out / "results.partial.csv").open("w", newline="")
    writer = csv.DictWriter(partial, fieldnames=ROW_KEYS)
    writer.writeheader()
    t0 = time.time()
    done = [0]

    def progress(row: dict) -> None:
        writer.writerow(row)
        partial.flush()
        done[0] += 1
        if row["error"] or (row["collisions"] not in ("", 0, 0.0)):
            print(
                f"road {row['road']} seed {row['seed']} {row['scenario']} {row['policy']}: "
                f"collisions {row['collisions']} error {row['error']!r}",
                flush=True,
            )

    roads = list(range(args.first_road, args.first_road + args.roads))
    rows, refusals = safety_suite(roads, args.seeds, args.episode_s, args.workers, args.shipped, progress)
    partial.close()
    with (args.out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_KEYS)
        w.writeheader()
        w.writerows(rows)
    (args.out / "results.partial.csv").unlink()
    with (args.out / "refusals.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["road", "reason"])
        w.writeheader()
        w.writerows(refusals)
    table = markdown_table(rows, refusals)
    cmd = " ".join(["python experiments/safety.py", *(argv if argv is not None else sys.argv[1:])])
    (args.out / "summary.md").write_text(
        f"{len(roads)} generated roads (seeds {roads[0]}-{roads[-1]}), seeds {args.seeds}, {args.episode_s:.0f} s "
        f"episodes, {len(rows)} episodes in {time.time() - t0:.0f} s; `{cmd}`\n\n{table}"
    )
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
