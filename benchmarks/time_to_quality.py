"""Time to quality: how long training takes until the learned policy meets the scenario's bar.

    python benchmarks/time_to_quality.py --overrides experiment=cooperative --eval-overrides scenario=cooperative \\
        --chunk 10 --budget-s 3600 --out runs/ttq_s0 --seed 0
    python benchmarks/time_to_quality.py --bar decisive --overrides --out runs/ttq_default_s0 --seed 0

``--bar decisive`` (the merge action set: the default scenario, ``make train``'s): one training run
as the user starts it (``python -m merge_rl.train`` with ``--overrides``, its own total frames),
timed from the command's start to its end (what a user waits for, the install excluded). Its bar is
a decisive policy where it matters: P(merge) >= 0.9 on the probe of :mod:`merge_rl.training.probe`
(a ``keep_lane`` drive's queue states within ``d`` of the lane end). The curve comes from the run's
own scalars (``probe_p_merge`` on ``logger.probe_seeds``, ``entropy`` over the batch's decisions,
over ``wall_s``); the verdict from the final checkpoint's probe on the held-out ``--seeds``, at each
``--demand`` level. Writes ``<out>/time_to_quality.csv`` / ``.png`` and ``<out>/verdict.json``.
``--plot-runs CSV ... --out FIG.png`` draws several such runs' probe curves in one figure.

The default bar (``--bar delay``):

Trains in chunks of ``--chunk`` iterations (``python -m merge_rl.train ... resume=<run>``: the same
run folder, counters, optimiser and RNG carried over), and after each chunk scores the latest
checkpoint (``--policy``: sampled under ``env.actions=cooperative``, greedy otherwise) on held-out
seeds at each ``--demand`` level with the evaluation's own code
(``merge_rl.evaluation.evaluate``), next to the rules, which are scored once at the start on the
same seeds. Records per chunk: training wall-clock (cumulative, evaluation time excluded), env
steps, the trained policy's ``--metric`` (default ``mean_delay_s``) per level and the best rule's.
Writes ``<out>/time_to_quality.csv`` and ``.png`` (the trained policy's metric over wall-clock,
the rules as horizontal lines) and prints the wall-clock at which the bar was first met: the
trained metric at most ``--ratio`` x the best rule's at every level (the cooperative bar: 0.9
on mean delay at the two highest demand levels). Stops at the bar, at ``--budget-s`` of training
or at the config's total frames.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from merge_rl.analysis.runs import scalar
from merge_rl.composition import compose
from merge_rl.evaluation.evaluate import evaluate
from merge_rl.stats import mean_ci95
from merge_rl.training.checkpoints import resolve_checkpoint

RULES = ("lc2013", "always_merge", "zipper", "gap_acceptance", "courtesy")
# the rules' settings tuned on the cooperative scenario (experiments/rule_sweep.py, experiments/results/rule_sweep.md)
TUNED_RULES = (
    "rules.zipper_m=150",
    "rules.gap_headway_s=1.5",
    "rules.courtesy_gap_m=5",
    "rules.courtesy_distance_m=200",
)


def score(policies, checkpoint, eval_overrides, seeds, demand, metric) -> dict[tuple[str, str], float]:
    """Mean ``metric`` per (policy, demand level) over ``seeds``."""
    with tempfile.TemporaryDirectory() as out:
        rows = evaluate(
            [
                *eval_overrides,
                f"policies=[{','.join(policies)}]",
                f"seeds=[{','.join(map(str, seeds))}]",
                f"demand=[{','.join(demand)}]",
                f"out_dir={out}",
                "workers=1",
                *([f"checkpoint={checkpoint}"] if checkpoint else []),
            ]
        )
    return {
        (p, d): mean_ci95(r[metric] for r in rows if r["policy"] == p and r["demand"] == d)[0]
        for p in policies
        for d in demand
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--overrides", nargs="*", default=["experiment=cooperative"], help="training overrides")
    p.add_argument(
        "--eval-overrides",
        nargs="*",
        default=["scenario=cooperative", *TUNED_RULES],
        help="the evaluation's scenario (its env.* must match the training's)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=10, help="iterations between evaluations")
    p.add_argument("--budget-s", type=float, default=3600.0, help="training wall-clock budget")
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(1000, 1010)), help="held-out evaluation seeds")
    p.add_argument("--demand", nargs="+", default=["medium", "high"])
    p.add_argument("--rules", nargs="+", default=list(RULES))
    p.add_argument("--metric", default="mean_delay_s", help="lower is better")
    p.add_argument("--ratio", type=float, default=0.9, help="bar: trained <= ratio x best rule at every level")
    p.add_argument(
        "--policy",
        default=None,
        choices=["trained", "trained_sampled"],
        help="how the checkpoint is scored; default: sampled with env.actions=cooperative (a merge "
        "hazard per decision, whose argmax never merges), greedy otherwise",
    )
    p.add_argument("--out", type=Path, default=Path("runs/time_to_quality"))
    p.add_argument(
        "--bar",
        default="delay",
        choices=["delay", "decisive"],
        help="delay: --ratio x the best rule's --metric (chunked training); decisive: P(merge) >= 0.9 on the "
        "keep-lane probe (one run, merge action set)",
    )
    p.add_argument("--plot-runs", nargs="+", type=Path, default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.plot_runs:
        plot_runs(a.plot_runs, a.out)
        return
    a.out.mkdir(parents=True, exist_ok=True)
    if a.bar == "decisive":
        decisive(a)
        return
    cfg = compose([*a.overrides, f"seed={a.seed}"])
    fpb = cfg.collector.frames_per_batch
    eval_overrides = a.eval_overrides
    if cfg.env.actions.value != "cooperative":
        a.rules = [r for r in a.rules if r != "courtesy"]
    policy = a.policy or ("trained_sampled" if cfg.env.actions.value == "cooperative" else "trained")

    rules = score(a.rules, None, eval_overrides, a.seeds, a.demand, a.metric)
    best = {d: min(rules[r, d] for r in a.rules) for d in a.demand}
    best_rule = {d: min(a.rules, key=lambda r: rules[r, d]) for d in a.demand}
    print("best rule per level:", {d: f"{best_rule[d]} {best[d]:.2f}" for d in a.demand}, flush=True)

    run, rows, train_s, met_at = a.out / "run", [], 0.0, None
    frames = 0
    while frames + fpb <= cfg.collector.total_frames and train_s < a.budget_s:
        target = min(frames + a.chunk * fpb, cfg.collector.total_frames)
        cmd = [
            sys.executable,
            "-m",
            "merge_rl.train",
            *a.overrides,
            f"seed={a.seed}",
            f"run_dir={run}",
            f"collector.total_frames={target}",
            "logger.eval_every=0",
            *([f"resume={run}"] if frames else []),
        ]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        train_s += time.perf_counter() - t0
        frames = target
        trained = score([policy], resolve_checkpoint(run, "latest"), eval_overrides, a.seeds, a.demand, a.metric)
        ok = all(trained[policy, d] <= a.ratio * best[d] for d in a.demand)
        row = {
            "wall_s": round(train_s, 1),
            "frames": frames,
            "met": ok,
            "policy": policy,
            **{f"trained_{d}": trained[policy, d] for d in a.demand},
            **{f"best_rule_{d}": best[d] for d in a.demand},
        }
        rows.append(row)
        print(row, flush=True)
        if ok and met_at is None:
            met_at = row
            break
    with open(a.out / "time_to_quality.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["wall_s"])
        writer.writeheader()
        writer.writerows(rows)
    _plot(rows, a, best, best_rule)
    if met_at:
        print(f"bar met after {met_at['wall_s']:.0f} s of training ({met_at['frames']} env steps)")
    else:
        print(f"bar not met within {train_s:.0f} s of training ({frames} env steps)")


def decisive(a) -> None:
    """``--bar decisive``: one timed run, its probe curve, the final policy's probe on held-out seeds."""
    import json

    import torch

    from merge_rl.envs import MergeEnv
    from merge_rl.training.policy import load_policy
    from merge_rl.training.probe import DECISIVE, keep_lane_states, merge_probe

    cfg = compose([*a.overrides, f"seed={a.seed}"])
    if cfg.env.actions.value != "merge":
        sys.exit("--bar decisive needs the merge action set (env.actions=merge)")
    run = a.out / "run"
    cmd = [sys.executable, "-m", "merge_rl.train", *a.overrides, f"seed={a.seed}", f"run_dir={run}"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    command_s = time.perf_counter() - t0

    def column(name):
        return {int(f): v for f, v in scalar(run, name)}

    wall, probe, decisive_share, entropy = (column(n) for n in ("wall_s", "probe_p_merge", "probe_decisive", "entropy"))
    rows = [
        {
            "frames": f,
            "wall_s": round(wall[f], 1),
            "probe_p_merge": probe.get(f),
            "probe_decisive": decisive_share.get(f),
            "entropy": entropy.get(f),
        }
        for f in sorted(wall)
    ]
    met = next((r for r in rows if r["probe_p_merge"] is not None and r["probe_p_merge"] >= DECISIVE), None)
    torch.set_num_threads(1)
    actor = load_policy(run, greedy=False, which="latest")
    held_out = {}
    for level in a.demand:
        env = MergeEnv(compose([*a.overrides, f"env.demand={level}"]).env)
        try:
            states = keep_lane_states(env, a.seeds, cfg.env.reward.merge_threshold_m)
        finally:
            env.close()
        held_out[level] = merge_probe(actor, states)
    verdict = {
        "command": " ".join(["python -m merge_rl.train", *a.overrides, f"seed={a.seed}"]),
        "command_s": round(command_s, 1),
        "train_wall_s": rows[-1]["wall_s"] if rows else None,
        "frames": rows[-1]["frames"] if rows else 0,
        "probe_met_at": met,
        "held_out_seeds": a.seeds,
        "held_out": held_out,
        "decisive": all(h.get("probe_p_merge", 0.0) >= DECISIVE for h in held_out.values()),
    }
    with open(a.out / "time_to_quality.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["frames"])
        writer.writeheader()
        writer.writerows(rows)
    (a.out / "verdict.json").write_text(json.dumps(verdict, indent=2))
    _plot_probe(rows, a.out)
    print(json.dumps(verdict, indent=2))


def plot_runs(csvs: list[Path], out: Path) -> None:
    """The probe's P(merge) and the entropy over decisions of several ``--bar decisive`` runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6), sharex=True)
    for i, path in enumerate(csvs):
        rows = list(csv.DictReader(path.open()))
        minutes = [float(r["wall_s"]) / 60 for r in rows]
        left.plot(minutes, [float(r["probe_p_merge"]) for r in rows], "o-", ms=2.5, color=f"C{i}", label=path.stem)
        right.plot(minutes, [float(r["entropy"]) for r in rows], "o-", ms=2.5, color=f"C{i}", label=path.stem)
    left.axhline(0.9, color="grey", ls=":", lw=0.8)
    left.set_ylabel("P(merge) on the keep-lane probe")
    right.set_ylabel("entropy over decisions [nats]")
    for ax in (left, right):
        ax.set_xlabel("training wall-clock [min]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)


def _plot_probe(rows, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    minutes = [r["wall_s"] / 60 for r in rows]
    for key, label in (("probe_p_merge", "P(merge) on the probe"), ("entropy", "entropy over decisions [nats]")):
        ax.plot(minutes, [r[key] for r in rows], "o-", ms=3, label=label)
    ax.axhline(0.9, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("training wall-clock [min]")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "time_to_quality.png", dpi=120)


def _plot(rows, a, best, best_rule) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, d in enumerate(a.demand):
        colour = f"C{i}"
        ax.plot(
            [r["wall_s"] / 60 for r in rows],
            [r[f"trained_{d}"] for r in rows],
            "o-",
            color=colour,
            label=f"trained, {d}",
        )
        ax.axhline(best[d], color=colour, ls="--", label=f"best rule ({best_rule[d]}), {d}")
        ax.axhline(a.ratio * best[d], color=colour, ls=":", lw=0.8)
    ax.set_xlabel("training wall-clock [min]")
    ax.set_ylabel(a.metric)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(a.out / "time_to_quality.png", dpi=120)


if __name__ == "__main__":
    main()
