"""Training throughput side by side: one env with random actions, training's collection alone, the full training loop.

    python benchmarks/training_throughput.py [--regimes default many_agents] [--steps 4096] [--iterations 6]
                                             [--json PATH] [--overrides ...]

In one run, each variant in its own fresh process, one after the other, per regime:

- ``env``: one ``MergeEnv``, random legal actions, TorchRL's ``step_and_maybe_reset`` loop;
- ``collect``: training's collection alone (:func:`merge_rl.training.collection.batches`: the config's
  collector and workers, the attention actor in the loop, the weight push before every batch);
- ``train``: the full loop (``python -m merge_rl.train``, no evaluation), timed by its own
  ``collect_s`` / ``optimise_s`` scalars, the first iteration (worker start) left out.

Reported: env steps (decisions) per wall second and the ratios ``collect / (workers x env)`` and
``train / (workers x env)``, the share of training time spent optimising, and the load average.
Regimes: ``default`` (the default config) and ``many_agents`` (``env.av_share=1.0
env.demand=high env.max_agents=64``: ~17 agents per step) and ``cooperative`` (``scenario=cooperative``:
every AV acts, 60 % AVs at 1.2x the merge's capacity, 48 slots).
CI runs the plumbing on a tiny budget (``tests/test_benchmarks.py``); the figures in the README
come from a full run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable without installing the package

REGIMES = {
    "default": [],
    "many_agents": ["env.av_share=1.0", "env.demand=high", "env.max_agents=64"],
    "cooperative": ["scenario=cooperative"],
}


def measure_env(overrides: list[str], steps: int) -> dict:
    import torch

    from merge_rl.config import compose
    from merge_rl.envs import MergeEnv

    torch.set_num_threads(1)
    env = MergeEnv(compose(overrides).env)
    env.set_seed(0)
    td = env.reset()
    agents = 0.0

    def random_legal(td):
        legal = td["agents", "action_mask"]
        td["agents", "action"] = ((torch.rand(legal.shape[:-1]) < 0.5) & legal[..., 1]).long()
        return td

    for _ in range(50):  # warm-up: SUMO start, first vehicles
        _, td = env.step_and_maybe_reset(random_legal(td))
    start = time.perf_counter()
    for _ in range(steps):
        agents += float(td["agents", "mask"].sum())
        _, td = env.step_and_maybe_reset(random_legal(td))
    wall = time.perf_counter() - start
    env.close()
    return {"steps_per_s": steps / wall, "agents_per_step": agents / steps}


def measure_collect(overrides: list[str], steps: int) -> dict:
    import torch

    from merge_rl.training.collection import batches
    from merge_rl.config import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives import build_learner

    torch.set_num_threads(1)
    probe = compose(overrides)
    per_batch = probe.collector.frames_per_batch
    n = max(2, steps // per_batch) + 1
    cfg = compose([*overrides, f"collector.total_frames={n * per_batch}"])
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    counters = {"iteration": 0, "frames": 0}
    stream = batches(cfg, actor, counters)
    frames, start = 0, None
    try:
        for i, batch in enumerate(stream):
            counters["iteration"] += 1
            counters["frames"] += batch.numel()
            if i == 0:  # worker start and warm-up
                start = time.perf_counter()
                continue
            frames += batch.numel()
    finally:
        stream.close()
    return {"steps_per_s": frames / (time.perf_counter() - start), "workers": cfg.collector.workers}


def measure_train(overrides: list[str], iterations: int) -> dict:
    from merge_rl.config import compose

    per_batch = compose(overrides).collector.frames_per_batch
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "merge_rl.train", f"run_dir={run}", "logger.eval_every=0",
               f"collector.total_frames={(iterations + 1) * per_batch}", *overrides]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(proc.stderr[-2000:])

        def column(name):
            rows = (run / "scalars" / f"{name}.csv").read_text().split()
            return [float(r.split(",")[1]) for r in rows][1:]  # the first iteration starts the workers

        collect, optimise = column("collect_s"), column("optimise_s")
    wall = sum(collect) + sum(optimise)
    return {"steps_per_s": len(collect) * per_batch / wall, "optimise_share": sum(optimise) / wall,
            "collect_s_per_iteration": sum(collect) / len(collect),
            "optimise_s_per_iteration": sum(optimise) / len(optimise)}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--regimes", nargs="+", default=list(REGIMES), choices=list(REGIMES))
    p.add_argument("--steps", type=int, default=4096, help="env steps measured for env and collect")
    p.add_argument("--iterations", type=int, default=6, help="timed training iterations")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--overrides", nargs="*", default=[], help="applied to every variant")
    p.add_argument("--variant", help=argparse.SUPPRESS)  # internal: run one measurement, print JSON
    p.add_argument("--regime", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.variant:
        overrides = [*REGIMES[a.regime], *a.overrides]
        fn = {"env": lambda: measure_env(overrides, a.steps), "collect": lambda: measure_collect(overrides, a.steps),
              "train": lambda: measure_train(overrides, a.iterations)}[a.variant]
        print(json.dumps(fn()))
        return

    results = {"load_average_start": os.getloadavg()[0]}
    for regime in a.regimes:
        row = {}
        for variant in ("env", "collect", "train"):
            cmd = [sys.executable, __file__, "--variant", variant, "--regime", regime, "--steps", str(a.steps),
                   "--iterations", str(a.iterations), "--overrides", *a.overrides]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode:
                sys.exit(f"{regime}/{variant} failed:\n{proc.stderr[-3000:]}")
            row[variant] = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"{regime:12s} {variant:8s} {row[variant]}", flush=True)
        workers = row["collect"]["workers"]
        base = workers * row["env"]["steps_per_s"]
        row["collect_ratio"] = row["collect"]["steps_per_s"] / base
        row["train_ratio"] = row["train"]["steps_per_s"] / base
        results[regime] = row
    results["load_average_end"] = os.getloadavg()[0]

    print(f"\nload average {results['load_average_start']:.2f} -> {results['load_average_end']:.2f}")
    print("| regime | agents/step | env steps/s (1 env) | workers | collect steps/s | train steps/s | "
          "collect / (W x env) | train / (W x env) | optimise share |")
    print("|---|---|---|---|---|---|---|---|---|")
    for regime in a.regimes:
        r = results[regime]
        print(f"| {regime} | {r['env']['agents_per_step']:.1f} | {r['env']['steps_per_s']:.0f} | "
              f"{r['collect']['workers']} | {r['collect']['steps_per_s']:.0f} | {r['train']['steps_per_s']:.0f} | "
              f"{r['collect_ratio']:.2f} | {r['train_ratio']:.2f} | {r['train']['optimise_share']:.2f} |")
    if a.json:
        a.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
