"""Every policy against one reference, paired by seed: the evaluation's results files side by side.

    python experiments/paired_against.py RULES.csv RUN_A.csv=poca_s0 RUN_B.csv=poca_s1 \
        --reference always_merge [--demand medium high] [--out table.md]
    python experiments/paired_against.py experiments/results/general_merges_zipper150/results.csv \
        --reference lc2013 --group road --demand lane_drop lane_drop_3 on_ramp

Reads ``results.csv`` files of ``python -m merge_rl.evaluate`` run on the same seeds. ``PATH=LABEL``
renames the file's trained rows (``trained``, ``trained_sampled``) to ``LABEL``, so that several
runs' checkpoints sit in one table. Per demand level and policy
(:func:`merge_rl.stats.paired_comparison` with ``reference``): seeds, mean delay, ratio to the
reference and the paired per-seed difference with its 95% t-interval. Pairing removes the
traffic's share of the spread (the same seed is the same demand draw for every policy).
``--group road`` groups by another column, e.g. the road of ``experiments/general.py``'s results,
and ``--demand`` then names its values.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from merge_rl.analysis.runs import read_results
from merge_rl.config.evaluation import TRAINED_POLICIES
from merge_rl.stats import paired_comparison


def load(specs: list[str], group: str = "demand") -> list[dict]:
    """The rows of every ``PATH`` or ``PATH=LABEL`` (trained rows renamed to ``LABEL``), their
    ``group`` column as ``demand`` (the column the pairing filters on)."""
    rows = []
    for spec in specs:
        path, _, label = spec.partition("=")
        if not Path(path).is_file():
            raise SystemExit(f"no results file at {path}")
        file_rows = read_results([path])
        trained = {r["policy"] for r in file_rows} & set(TRAINED_POLICIES)
        if label and len(trained) > 1:
            raise SystemExit(f"{path} has rows of {sorted(trained)}: one trained policy per labelled file")
        for r in file_rows:
            if label and r["policy"] in TRAINED_POLICIES:
                r = {**r, "policy": label}
            if group not in r:
                raise SystemExit(f"{path} has no column {group!r}")
            rows.append({**r, "demand": r[group]})
    return rows


def table(rows: list[dict], reference: str, demand: list[str], group: str = "demand") -> str:
    """A markdown table: one line per (``group`` value, policy other than the reference)."""
    lines = [
        f"| {group} | policy | seeds | mean delay [s] | {reference} [s] | ratio | paired diff [s] (95% CI) |",
        "|---|---|---|---|---|---|---|",
    ]
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    if reference not in policies:
        raise SystemExit(f"no rows of the reference {reference!r}; policies: {policies}")
    for level in demand:
        for p in policies:
            if p == reference:
                continue
            try:
                c = paired_comparison(rows, p, demand=level, reference=reference)
            except ValueError as exc:
                raise SystemExit(str(exc)) from None
            lo, hi = c["diff_ci95"]
            lines.append(
                f"| {level} | {p} | {len(c['seeds'])} | {c['policy_mean']:.2f} | {c['reference_mean']:.2f} | "
                f"{c['ratio']:.3f} | {c['diff_mean']:+.2f} ({lo:+.2f}, {hi:+.2f}) |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="+", help="results.csv files, PATH or PATH=LABEL")
    p.add_argument("--reference", default="always_merge")
    p.add_argument("--demand", nargs="+", default=["medium", "high"], help="the values of --group to show")
    p.add_argument("--group", default="demand", help="the column the rows are grouped by (demand, road)")
    p.add_argument("--out", type=Path, help="also write the table here")
    a = p.parse_args()
    text = table(load(a.results, a.group), a.reference, a.demand, a.group)
    print(text, end="")
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)


if __name__ == "__main__":
    main()
