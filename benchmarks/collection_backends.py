"""Collection throughput of training's collectors: Ray remote collectors vs local worker processes.

    python benchmarks/collection_backends.py [--batches 8] [--warmup 2] [--frames-per-batch 1024]
                                             [--json PATH] [--overrides env.demand=high ...]

Each variant runs in its own fresh process through the training path itself
(:func:`merge_rl.training.collection.batches`: the collector of ``cfg.collector``, the attention actor,
and the weight push before every batch), on the default scenario:

- local1: ``collector.workers=1``, TorchRL's ``Collector`` in the main process;
- local2: ``collector.workers=2``, ``MultiSyncCollector`` over 2 worker processes;
- ray2:   ``collector=ray collector.workers=2 collector.ray_num_cpus=2``, ``RayCollector`` over
          2 remote collectors on a local Ray cluster of 2 CPUs.

After ``--warmup`` batches (worker spawn, Ray start, SUMO start), ``--batches`` batches are timed.
Reported: env steps (decisions) per wall second and simulated vehicle-seconds per wall second
(vehicles in the network at each decision x ``env.action_interval_s``), and the ratios
ray2/local2 and local2/local1 measured in the same run. Other load on the machine skews all of
them; the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = {
    "local1": ["collector.workers=1"],
    "local2": ["collector.workers=2"],
    "ray2": ["collector=ray", "collector.workers=2", "collector.ray_num_cpus=2"],
}


def measure(variant: str, args) -> dict:
    import torch

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv, metrics_dict
    from merge_rl.objectives import build_learner
    from merge_rl.training.collection import batches

    torch.set_num_threads(1)
    n = args.warmup + args.batches
    cfg = compose(
        [
            *VARIANTS[variant],
            f"collector.frames_per_batch={args.frames_per_batch}",
            f"collector.total_frames={n * args.frames_per_batch}",
            *args.overrides,
        ]
    )
    actor, _ = build_learner(cfg, MergeEnv(cfg.env))
    counters = {"iteration": 0, "frames": 0}
    frames = veh_s = 0.0
    stream = batches(cfg, actor, counters)
    t_start = time.perf_counter()
    try:
        for i, batch in enumerate(stream):
            counters["iteration"] += 1
            counters["frames"] += batch.numel()
            if i == args.warmup - 1:
                t0 = time.perf_counter()
            elif i >= args.warmup:
                frames += batch.numel()
                veh_s += (
                    float(metrics_dict(batch.get(("next", "metrics")))["vehicles"].sum()) * cfg.env.action_interval_s
                )
    finally:
        stream.close()
    wall = time.perf_counter() - t0
    return dict(
        variant=variant,
        steps_per_s=frames / wall,
        veh_s_per_s=veh_s / wall,
        wall_s=wall,
        setup_and_warmup_s=t0 - t_start,
        batches=args.batches,
        frames_per_batch=args.frames_per_batch,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--frames-per-batch", type=int, default=1024)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--json", default=None, help="write the results here")
    parser.add_argument("--overrides", nargs="*", default=[])
    parser.add_argument("--variant", default=None, help=argparse.SUPPRESS)  # internal: run one, print JSON
    parser.add_argument("--timeout", type=float, default=600)
    args = parser.parse_args()
    if args.variant:
        print("RESULT " + json.dumps(measure(args.variant, args)))
        return
    print(f"load average before: {os.getloadavg()}")
    results = {}
    for v in args.variants:
        cmd = [
            sys.executable,
            __file__,
            "--variant",
            v,
            "--batches",
            str(args.batches),
            "--warmup",
            str(args.warmup),
            "--frames-per-batch",
            str(args.frames_per_batch),
            "--overrides",
            *args.overrides,
        ]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
        except subprocess.TimeoutExpired:
            print(f"{v}: timed out after {args.timeout:.0f} s")
            continue
        line = next((row for row in proc.stdout.splitlines() if row.startswith("RESULT ")), None)
        if line is None:
            print(f"{v}: failed\n{proc.stderr[-2000:]}")
            continue
        results[v] = json.loads(line[len("RESULT ") :])
        r = results[v]
        print(
            f"{v:7s} {r['steps_per_s']:8.1f} env steps/s {r['veh_s_per_s']:10.0f} veh-s/s "
            f"(setup+warm-up {r['setup_and_warmup_s']:.1f} s, measured {r['wall_s']:.1f} s)"
        )
    ratios = {}
    for a, b in (("ray2", "local2"), ("local2", "local1"), ("ray2", "local1")):
        if a in results and b in results:
            ratios[f"{a}/{b}"] = results[a]["veh_s_per_s"] / results[b]["veh_s_per_s"]
            print(f"{a}/{b}: {ratios[f'{a}/{b}']:.2f}")
    print(f"load average after: {os.getloadavg()}")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"results": results, "ratios": ratios, "cpus": os.cpu_count(), "load_average_after": os.getloadavg()},
                indent=2,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
