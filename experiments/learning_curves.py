"""Learning curves of POCA vs MAPPO vs IPPO on the default scenario, same budget, several seeds.

    python experiments/learning_curves.py --frames 40960 --seeds 0 1 2 --jobs 2 --out runs/compare

Each (algo, seed) is one ``python -m merge_rl.train`` run (``collector.workers=1`` so that
``--jobs`` runs share the cores), extra ``--overrides`` applied to all. Then the runs' CSV scalars
are read back: PNGs of mean episode reward and of the policy's entropy over its decisions against
environment steps (mean and min-max band over seeds, as the paper's Fig. 2), and a table of the
last evaluation on the held-out seeds, the last entropy and explained variance of V, P(merge) of
the final policy where the action matters (right-lane AVs within d of the merge point, on the
states of a keep-lane drive, held-out seeds 1000-1001: ``experiments/merge_probability.py``'s
``keep_lane`` states) and the wall-clock per iteration split into collection and optimisation.
Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np


def read(run: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` of one of the run's scalars as arrays (empty when the run has none)."""
    from merge_rl.analysis.runs import scalar

    a = np.array(scalar(run, name)).reshape(-1, 2)
    return a[:, 0], a[:, 1]


def p_merge_within_d(checkpoint, overrides=(), seeds=(1000, 1001), which: str = "latest") -> float:
    """Mean P(merge) of ``checkpoint``'s policy on the right-lane decisions within d
    (``env.reward.merge_threshold_m``) of the merge point, on the states of a drive in which the
    ``keep_lane`` rule drives and the policy is only asked (:func:`merge_rl.analysis.probes.probe`,
    ``states="keep_lane"``): queues at the lane end, where the action clearly matters and the
    policy's own rollouts rarely go."""
    from merge_rl.analysis.probes import probe, right_lane
    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.training.policy import load_policy

    cfg = compose(list(overrides))
    actor = load_policy(checkpoint, greedy=False, which=which)
    env = MergeEnv(cfg.env)
    try:
        p, _, distance = right_lane(probe(actor, env, seeds, "keep_lane"))
    finally:
        env.close()
    p = p[distance < cfg.env.reward.merge_threshold_m]
    return float(p.mean()) if len(p) else float("nan")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algos", nargs="*", default=["poca", "mappo", "ippo"])
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=40960)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("runs/compare"))
    p.add_argument("--overrides", nargs="*", default=[])
    p.add_argument("--report-only", action="store_true", help="only aggregate existing runs")
    a = p.parse_args(argv)

    runs = {(algo, s): a.out / f"{algo}_s{s}" for algo in a.algos for s in a.seeds}
    if not a.report_only:

        def train(key):
            algo, seed = key
            cmd = [
                sys.executable,
                "-m",
                "merge_rl.train",
                f"algo={algo}",
                f"seed={seed}",
                f"collector.total_frames={a.frames}",
                "collector.workers=1",
                f"run_dir={runs[key]}",
                *a.overrides,
            ]
            log = runs[key].with_suffix(".log")
            runs[key].parent.mkdir(parents=True, exist_ok=True)
            with open(log, "w") as fh:
                rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT).returncode
            print(f"{algo} seed {seed}: exit {rc} ({log})", flush=True)

        with ThreadPoolExecutor(a.jobs) as pool:
            list(pool.map(train, runs))

    from merge_rl.evaluation.plotting import learning_curve

    curves, rows = {}, []
    for algo in a.algos:
        per_seed = [read(runs[(algo, s)], "episode_reward") for s in a.seeds]
        n = min(len(x) for x, _ in per_seed)
        if n:
            curves[algo] = (per_seed[0][0][:n], np.stack([y[:n] for _, y in per_seed]))
        for s in a.seeds:
            run = runs[(algo, s)]
            _, rew = read(run, "episode_reward")
            _, col = read(run, "collect_s")
            _, opt = read(run, "optimise_s")
            _, ett = read(run, "eval_mean_travel_time_s")
            _, esp = read(run, "eval_mean_speed_mps")
            _, ent = read(run, "entropy")
            _, ev = read(run, "explained_variance")
            rows.append(
                dict(
                    algo=algo,
                    seed=s,
                    first_reward=rew[:3].mean() if len(rew) else np.nan,
                    last_reward=rew[-3:].mean() if len(rew) else np.nan,
                    eval_travel_time_s=ett[-1] if len(ett) else np.nan,
                    eval_speed_mps=esp[-1] if len(esp) else np.nan,
                    entropy=ent[-3:].mean() if len(ent) else np.nan,
                    explained_variance=ev[-3:].mean() if len(ev) else np.nan,
                    p_merge_within_d=p_merge_within_d(run, a.overrides),
                    collect_s=col.mean() if len(col) else np.nan,
                    optimise_s=opt.mean() if len(opt) else np.nan,
                )
            )
    if curves:
        fig = learning_curve(curves, title=f"default scenario, {a.frames} steps, seeds {a.seeds}")
        fig.savefig(a.out / "learning_curves.png", dpi=120)
        print(f"wrote {a.out / 'learning_curves.png'}")
    entropy = {}
    for algo in a.algos:
        per_seed = [read(runs[(algo, s)], "entropy") for s in a.seeds]
        n = min(len(x) for x, _ in per_seed)
        if n:
            entropy[algo] = (per_seed[0][0][:n], np.stack([y[:n] for _, y in per_seed]))
    if entropy:
        fig = learning_curve(
            entropy,
            ylabel="entropy over decisions [nats]",
            title=f"policy entropy (ln 2 = 0.693 is uniform), seeds {a.seeds}",
        )
        fig.savefig(a.out / "entropy_curves.png", dpi=120)
        print(f"wrote {a.out / 'entropy_curves.png'}")

    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.2f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    for algo in a.algos:
        sel = [r for r in rows if r["algo"] == algo]
        last = np.array([r["last_reward"] for r in sel])
        print(
            f"{algo}: last-3 episode reward {np.nanmean(last):.2f} (min {np.nanmin(last):.2f}, max {np.nanmax(last):.2f})"
            f"; per iteration collect {np.nanmean([r['collect_s'] for r in sel]):.2f} s,"
            f" optimise {np.nanmean([r['optimise_s'] for r in sel]):.2f} s"
        )


if __name__ == "__main__":
    main()
