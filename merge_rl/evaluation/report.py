"""Aggregate the training runs of a sweep: one table over seeds per config, one learning-curve plot.

    python -m merge_rl.train -m seed=0,1,2 algo=poca,mappo hydra/launcher=joblib
    python -m merge_rl.report multirun/2026-12-12_15-00-00        # -> report.md / .csv / .png there

A run is any folder under the given one holding a ``config.yaml`` and ``scalars/`` (what
:mod:`merge_rl.train` writes). Runs are grouped by their resolved config without ``seed`` (and
``run_dir`` / ``resume``); a group is labelled by the fields in which the groups differ, so the
label of a ``seed=0,1,2 algo=poca,mappo`` sweep is ``algo.name=poca`` / ``algo.name=mappo``.
Per group: the final greedy evaluation on the held-out ``logger.eval_seeds`` (the last ``eval_*``
row of each run) and the last training episode reward, as mean and 95% t-interval over seeds;
and the mean episode reward against environment steps with a min-max band over seeds.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
from omegaconf import OmegaConf

from merge_rl.evaluation.summary import HEADLINE_KEYS
from merge_rl.stats import mean_ci95
from merge_rl.training.curves import learning_curve

METRICS = ("episode_reward", *(f"eval_{k}" for k in HEADLINE_KEYS))
IGNORED = {"seed", "run_dir", "resume"}


class ReportError(ValueError):
    """Nothing to report (no such folder, no runs in it)."""


def find_runs(root: Path) -> list[Path]:
    """Training run folders under ``root`` (``root`` itself included), sorted by path."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(f"{str(root)!r} is not a folder")
    runs = sorted({c.parent for c in root.rglob("config.yaml") if (c.parent / "scalars").is_dir()})
    if not runs:
        raise ReportError(f"no training runs under {str(root)!r} (folders with config.yaml and scalars/)")
    return runs


def _flat(tree, prefix: str = "") -> dict[str, str]:
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: str(tree)}


def read_scalar(run: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(env_steps, values)`` of ``scalars/<name>.csv`` (empty arrays if the run never logged it)."""
    f = run / "scalars" / f"{name}.csv"
    rows = [r.split(",") for r in f.read_text().splitlines() if r] if f.is_file() else []
    return np.array([float(r[0]) for r in rows]), np.array([float(r[1]) for r in rows])


def load_run(run: Path) -> dict:
    """Config (flat), seed, the final value of each of :data:`METRICS` and the reward curve of ``run``."""
    config = _flat(OmegaConf.to_container(OmegaConf.load(run / "config.yaml"), resolve=True))
    final = {}
    for m in METRICS:
        _, values = read_scalar(run, m)
        final[m] = float(values[-1]) if len(values) else math.nan
    steps, reward = read_scalar(run, "episode_reward")
    return dict(path=run, config=config, seed=config.get("seed", "?"), final=final, curve=(steps, reward))


def group_runs(runs: Sequence[dict]) -> dict[str, list[dict]]:
    """Runs grouped by config without seed; keys: the differing fields, ``k=v`` joined by spaces."""
    keyed = {}
    for r in runs:
        key = tuple(sorted((k, v) for k, v in r["config"].items() if k not in IGNORED))
        keyed.setdefault(key, []).append(r)
    fields = sorted({k for key in keyed for k, _ in key})
    # a field varies if the runs that have it disagree (an algorithm's own field, e.g. POCA's
    # algo.baseline_coeff, exists only in its runs: its absence elsewhere is not a difference)
    varying = [f for f in fields if len({dict(key)[f] for key in keyed if f in dict(key)}) > 1]
    groups = {}
    for key, members in keyed.items():
        d = dict(key)
        label = " ".join(f"{f}={d[f]}" for f in varying if f in d) or "all runs"
        groups[label] = members
    return groups


def summarise(groups: dict[str, list[dict]]) -> list[dict]:
    """One row per group: ``config``, ``n`` (runs), ``seeds`` and ``<metric>_mean`` / ``_ci95``."""
    rows = []
    for label, members in groups.items():
        row = {"config": label, "n": len(members), "seeds": " ".join(str(m["seed"]) for m in members)}
        for m in METRICS:
            values = [r["final"][m] for r in members if not math.isnan(r["final"][m])]
            row[f"{m}_mean"], row[f"{m}_ci95"] = mean_ci95(values)
        rows.append(row)
    return rows


def _cell(mean: float, half: float) -> str:
    if math.isnan(mean):
        return "-"
    digits = 0 if abs(mean) >= 100 else 1 if abs(mean) >= 10 else 3
    return f"{mean:.{digits}f}" if math.isnan(half) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def markdown(rows: Sequence[dict]) -> str:
    metrics = [m for m in METRICS if any(not math.isnan(r[f"{m}_mean"]) for r in rows)]
    head = ["config", "runs", "seeds", *metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in rows:
        cells = [r["config"], str(r["n"]), r["seeds"], *(_cell(r[f"{m}_mean"], r[f"{m}_ci95"]) for m in metrics)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def curves(groups: dict[str, list[dict]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per group ``(steps, values[seed, step])``: each run interpolated onto the steps of its shortest run."""
    out = {}
    for label, members in groups.items():
        logged = [r["curve"] for r in members if len(r["curve"][0])]
        if not logged:
            continue
        steps = min((s for s, _ in logged), key=lambda s: s[-1])
        out[label] = (steps, np.stack([np.interp(steps, s, v) for s, v in logged]))
    return out


def report(root: str | Path, out_dir: str | Path | None = None) -> list[dict]:
    """Write ``report.md``, ``report.csv`` and ``learning_curves.png`` into ``out_dir`` (default ``root``)."""
    runs = [load_run(r) for r in find_runs(Path(root))]
    groups = group_runs(runs)
    rows = summarise(groups)
    out = Path(out_dir) if out_dir else Path(root)
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(rows)
    (out / "report.md").write_text(
        f"# Sweep report: {root}\n\nFinal greedy evaluation (held-out `logger.eval_seeds`) "
        "and last training episode reward, mean ± 95% t-interval over runs.\n\n" + text
    )
    with open(out / "report.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    spread = curves(groups)
    if spread:
        fig = learning_curve(spread, title=f"{Path(root).name}: mean over seeds, min-max band")
        fig.savefig(out / "learning_curves.png", dpi=120)
    print(text, end="")
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m merge_rl.report", description=__doc__.splitlines()[0])
    parser.add_argument("root", help="a sweep folder (Hydra's multirun/<time>) or any folder of runs")
    parser.add_argument("--out", default=None, help="where to write the report (default: root)")
    args = parser.parse_args(argv)
    try:
        report(args.root, args.out)
    except ReportError as exc:
        print(f"merge_rl: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
