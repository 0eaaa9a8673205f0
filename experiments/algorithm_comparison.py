"""POCA vs MAPPO vs IPPO on runs that exist: learning on the validation seeds and the held-out bar, per run and per algorithm.

    python experiments/algorithm_comparison.py --run poca 1 RUN_DIR HELDOUT.csv [--run ...]
        --rules RULES.csv [--validation-rules lc2013=30.9 zipper=29.0] [--out DIR]

Each ``--run ALGO SEED RUN_DIR HELDOUT`` is one ``python -m merge_rl.train`` run (same command and
budget but ``algo=``) and the ``results.csv`` of ``python -m merge_rl.evaluate`` scoring its best
checkpoint on the held-out seeds; ``--rules`` the rules' ``results.csv`` on the same seeds. Read from
the run: ``validation_mean_delay_s`` (every checkpoint's score on the validation seeds, under
``logger.best_by=validation``), ``entropy``, ``explained_variance``, ``wall_s``, ``optimise_s`` and
``collect_s``. Per run: the best validation delay and where, the first checkpoint below each
``--validation-rules`` delay (steps, minutes), the last entropy and explained variance, minutes
for the run, optimise / collect per iteration, and the held-out delay at each demand level with
its ratio to the best rule and the paired per-seed difference with its 95% t-interval
(:func:`merge_rl.stats.paired_comparison`, as ``experiments/cooperative_bar.py``). Then the means per
algorithm. Writes ``comparison.md`` and ``validation_curves.png`` into ``--out``. Asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
from collections import defaultdict
from pathlib import Path

from merge_rl.analysis.runs import phase_median, read_results, scalar, values
from merge_rl.stats import paired_comparison


def run_row(
    algo: str,
    seed: int,
    run: Path,
    heldout: Path,
    rules: Path,
    demands: list[str],
    validation_rules: dict[str, float],
    trained: str,
) -> dict:
    val = scalar(run, "validation_mean_delay_s")
    if not val:
        raise SystemExit(f"{run}: no validation_mean_delay_s scalars (train with logger.best_by=validation)")
    wall = dict(scalar(run, "wall_s"))
    best_step, best = min(val, key=lambda r: r[1])
    row = {
        "algo": algo,
        "seed": seed,
        "steps": int(max(wall)),
        "minutes": max(wall.values()) / 60,
        "best_validation_s": best,
        "best_at": int(best_step),
    }
    for rule, delay in validation_rules.items():
        first = next((s for s, v in val if v < delay), None)
        row[f"below_{rule}"] = (int(first), wall.get(first, float("nan")) / 60) if first is not None else None
    for name in ("entropy", "explained_variance"):
        logged = values(run, name)
        row[name] = statistics.mean(logged[-5:]) if logged else float("nan")
    for name in ("optimise_s", "collect_s"):
        row[name] = phase_median(run, name)  # the first iteration starts the workers
    rows = read_results([heldout, rules])
    for demand in demands:
        try:
            c = paired_comparison(rows, trained, demand=demand)
        except ValueError as exc:
            raise SystemExit(f"{heldout}: {exc}") from None
        row[f"{demand}_s"], row[f"{demand}_ratio"] = c["policy_mean"], c["ratio"]
        row[f"{demand}_best_rule"] = f"{c['reference']} {c['reference_mean']:.1f}"
        row[f"{demand}_paired"] = (c["diff_mean"], *c["diff_ci95"])
    return row


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", nargs=4, action="append", metavar=("ALGO", "SEED", "RUN_DIR", "HELDOUT_CSV"), required=True)
    p.add_argument("--rules", type=Path, required=True, help="the rules' results.csv on the held-out seeds")
    p.add_argument(
        "--validation-rules",
        nargs="*",
        default=["lc2013=30.9", "zipper=29.0"],
        help="RULE=DELAY on the validation seeds (the thresholds of 'first below')",
    )
    p.add_argument("--demand", nargs="*", default=["medium", "high"])
    p.add_argument("--trained", default="trained_sampled")
    p.add_argument("--out", type=Path, default=Path("runs/algorithm_comparison"))
    a = p.parse_args(argv)
    thresholds = {k: float(v) for k, v in (item.split("=") for item in a.validation_rules)}
    rows = [
        run_row(algo, int(seed), Path(run), Path(csv), a.rules, a.demand, thresholds, a.trained)
        for algo, seed, run, csv in a.run
    ]

    def first(r, rule):
        hit = r[f"below_{rule}"]
        return f"{hit[0]:,} ({hit[1]:.0f} min)" if hit else "never"

    head = (
        ["algo", "seed", "steps", "min"]
        + [f"below {k} ({v}) first" for k, v in thresholds.items()]
        + ["best validation [s] (at)", "entropy", "EV of V", "optimise / collect s per iteration"]
        + [f"held-out {d} [s] (ratio to {rows[0][f'{d}_best_rule']})" for d in a.demand]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["algo"], str(r["seed"]), f"{r['steps']:,}", f"{r['minutes']:.0f}"]
        cells += [first(r, k) for k in thresholds]
        cells += [
            f"{r['best_validation_s']:.1f} ({r['best_at']:,})",
            f"{r['entropy']:.2f}",
            f"{r['explained_variance']:.2f}",
            f"{r['optimise_s']:.2f} / {r['collect_s']:.2f}",
        ]
        cells += [
            f"{r[f'{d}_s']:.1f} ({r[f'{d}_ratio']:.2f}; paired {r[f'{d}_paired'][0]:+.1f} "
            f"({r[f'{d}_paired'][1]:+.1f}, {r[f'{d}_paired'][2]:+.1f}))"
            for d in a.demand
        ]
        lines.append("| " + " | ".join(cells) + " |")
    by_algo = defaultdict(list)
    for r in rows:
        by_algo[r["algo"]].append(r)
    lines += [
        "",
        "| algo | runs | "
        + " | ".join(f"held-out {d} [s], mean ratio" for d in a.demand)
        + " | best validation [s], mean | minutes, mean |",
        "|---|---|" + "---|" * (len(a.demand) + 2),
    ]
    for algo, rs in by_algo.items():
        cells = [algo, str(len(rs))]
        cells += [
            f"{statistics.mean(r[f'{d}_s'] for r in rs):.1f}, {statistics.mean(r[f'{d}_ratio'] for r in rs):.2f}"
            for d in a.demand
        ]
        cells += [
            f"{statistics.mean(r['best_validation_s'] for r in rs):.1f}",
            f"{statistics.mean(r['minutes'] for r in rs):.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines)
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "comparison.md").write_text(text + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    colours = dict(zip(by_algo, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for (algo, seed, run, _), r in zip(a.run, rows):
        val = scalar(run, "validation_mean_delay_s")
        ax.plot(
            [s for s, _ in val],
            [v for _, v in val],
            color=colours[algo],
            alpha=0.8,
            label=f"{algo} seed {seed}",
            linestyle=["-", "--", ":"][int(seed) % 3],
        )
    for i, (rule, delay) in enumerate(thresholds.items()):
        ax.axhline(delay, color="grey", linestyle=["-.", ":"][i % 2], label=f"{rule} {delay:.1f} s")
    ax.set_xlabel("env steps")
    ax.set_ylabel("validation mean delay [s]")
    ax.set_ylim(top=min(ax.get_ylim()[1], 2 * max(thresholds.values())))
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(a.out / "validation_curves.png", dpi=120)
    print(f"wrote {a.out / 'comparison.md'}, {a.out / 'validation_curves.png'}")


if __name__ == "__main__":
    main()
