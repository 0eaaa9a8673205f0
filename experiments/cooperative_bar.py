"""The cooperative bar, checked on evaluation results: the trained policy against the best rule per level.

    python experiments/cooperative_bar.py RESULTS.csv [MORE.csv ...] [--trained trained_sampled]
                                          [--demand medium high] [--ratio 0.9] [--json PATH]

Reads ``results.csv`` files of ``python -m merge_rl.evaluate`` (one row per policy, demand, seed;
the trained policy and the rules may come from separate runs on the same seeds). Per demand
level (:func:`merge_rl.stats.paired_comparison`): the best rule (lowest mean
``mean_delay_s`` over the seeds both have), the trained policy's mean delay and its ratio to the
best rule's, the paired per-seed difference (trained minus best rule) with its 95% t-interval,
throughput relative to the best rule's, collisions and emergency brakes (totals over the seeds).
The bar: ratio <= ``--ratio``, the interval below zero, throughput >= 0.99x, no collision,
emergency brakes not above the best rule's.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from merge_rl.analysis.runs import read_results
from merge_rl.stats import paired_comparison


def check(rows: list[dict], trained: str, demand: str, ratio: float) -> dict:
    """The bar at one demand level (see the module docstring)."""
    try:
        c = paired_comparison(rows, trained, demand=demand)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    seeds, best = c["seeds"], c["reference"]
    ours, theirs = c["by_seed"][trained], c["by_seed"][best]

    def mean(policy_rows, key):
        return statistics.fmean(float(policy_rows[s][key]) for s in seeds)

    d_mean, d_half = c["diff_mean"], c["diff_half"]
    throughput = mean(ours, "throughput_vph") / mean(theirs, "throughput_vph")
    collisions = sum(float(ours[s]["collisions"]) for s in seeds)
    brakes, best_brakes = (sum(float(p[s]["emergency_brakes"]) for s in seeds) for p in (ours, theirs))
    result = {
        "demand": demand,
        "seeds": len(seeds),
        "best_rule": best,
        "best_rule_delay_s": c["reference_mean"],
        "trained_delay_s": c["policy_mean"],
        "ratio": c["ratio"],
        "paired_diff_s": d_mean,
        "paired_diff_ci95": list(c["diff_ci95"]),
        "throughput_ratio": throughput,
        "collisions": collisions,
        "emergency_brakes": brakes,
        "best_rule_emergency_brakes": best_brakes,
    }
    result["met"] = bool(
        result["ratio"] <= ratio
        and d_mean + d_half < 0
        and throughput >= 0.99
        and collisions == 0
        and brakes <= best_brakes
    )
    return result


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, nargs="+")
    p.add_argument("--trained", default="trained_sampled")
    p.add_argument("--demand", nargs="+", default=["medium", "high"])
    p.add_argument("--ratio", type=float, default=0.9)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    rows = read_results(a.results)
    out = [check(rows, a.trained, d, a.ratio) for d in a.demand]
    print(
        f"| demand | seeds | best rule [s] | {a.trained} [s] | ratio | paired diff [s] (95% CI) | throughput vs best "
        "| collisions | emergency brakes (best rule) | met |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in out:
        lo, hi = r["paired_diff_ci95"]
        print(
            f"| {r['demand']} | {r['seeds']} | {r['best_rule']} {r['best_rule_delay_s']:.1f} | {r['trained_delay_s']:.1f} | "
            f"{r['ratio']:.2f} | {r['paired_diff_s']:+.1f} ({lo:+.1f}, {hi:+.1f}) | {r['throughput_ratio']:.3f} | "
            f"{r['collisions']:g} | {r['emergency_brakes']:g} ({r['best_rule_emergency_brakes']:g}) | "
            f"{'yes' if r['met'] else 'no'} |"
        )
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
