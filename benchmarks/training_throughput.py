"""Training throughput side by side: one env with random actions, training's collection alone, the full training loop.

    python benchmarks/training_throughput.py [--regimes default many_agents] [--steps 4096] [--iterations 6]
                                             [--rounds 1] [--json PATH] [--overrides ...]

In one run, each variant in its own fresh process, one after the other, per regime:

- ``env``: one ``MergeEnv`` as the workers build it (:func:`merge_rl.training.collection.training_env_config`:
  the config's env with the collector's exploring holds), random legal actions, TorchRL's
  ``step_and_maybe_reset`` loop. The workers' env, not the evaluation's, so that the ratios measure
  what training adds to the env it steps (the default scenario's holds keep more AVs on the road:
  3.3 agents per step against 2.5 without, at a rate within noise of the evaluation env's);
- ``env_eval``: the same without the holds (the evaluation's env), reported alongside as
  ``collect_ratio_eval_env`` / ``train_ratio_eval_env``;
- ``env_parallel``, the concurrent reference: ``W`` such processes started together (``W`` = the
  config's workers), their rates summed: what this machine gives ``W`` envs that do nothing else,
  measured in every round beside the other variants, the ceiling of any ``W``-worker collection;
- ``collect_free_concurrent``: ``W`` processes started together, each running TorchRL's in-process
  ``Collector`` with that random draw as the policy over one env (``frames_per_batch / W`` steps per
  batch), rates summed: the concurrent reference plus the collector's per-step bookkeeping, without
  ``MultiSyncCollector``'s processes, shared-memory batches and barrier. So ``collect_free_concurrent /
  concurrent`` is what the rollout bookkeeping costs and ``collect_free / collect_free_concurrent`` what
  the multi-process collector costs on top;
- ``collect``: training's collection alone (:func:`merge_rl.training.collection.batches`: the config's
  collector and workers, the attention actor in the loop, the weight push before every batch);
- ``collect_free``: the same collection with the ``env`` variant's random draw as the policy
  (:class:`RandomLegalPolicy`: no network, no weights to push): what TorchRL's collector and its
  worker processes cost by themselves, the ceiling of ``collect`` for any policy
  (``collect_free_ratio = collect_free / (workers x env)``);
- ``train``: the full loop (``python -m merge_rl.train``, no evaluation), timed by its own
  ``collect_s`` / ``optimise_s`` scalars, the first iteration (worker start) left out.

Reported: env steps (decisions) per wall second; against the concurrent reference the ratios
``collect_vs_concurrent``, ``collect_free_vs_concurrent`` and ``train_vs_concurrent`` (the targets'
measure); against ``W`` times one env alone ``collect / (workers x env)`` and ``train / (workers x env)``
(also against ``env_eval``); ``parallel_ceiling = env_parallel / (workers x env)`` (how far ``W``
processes scale on this machine at all); the share of training time spent optimising; the load average.
Regimes: ``default`` (the default config), ``many_agents`` (``env.av_share=1.0
env.demand=high env.max_agents=64``: ~17 agents per step) and ``cooperative`` (``scenario=cooperative``:
every AV acts, 60 % AVs at 1.2x the merge's capacity, 48 slots) and ``cooperative_experiment``
(``experiment=cooperative``: that scenario as it is trained, its model and validation included).

``--candidate OVERRIDE ...`` weighs a lever that is a config value: per regime, ``collect`` and ``train``
run with and without those overrides, alternately, against the same ``env`` measurement (the JSON gets
``candidate`` entries). ``train``'s steps per second are over its wall-clock (``wall_s``, the first
iteration left out), what the loop does between the phases included; ``steps_per_s_phases`` counts
only the ``collect_s`` and ``optimise_s`` phases.
``--baseline ROOT`` compares with another checkout of the code (e.g. ``git worktree add /tmp/base
<commit>``): per regime, ``collect`` and ``train`` run once with ROOT's package (first on the
measuring process's ``PYTHONPATH``) and once with this one, alternately, against the same ``env``
measurement; the JSON gets ``baseline`` entries per regime.
``--rounds R`` repeats every variant of a regime R times, one round after the other (this
machine's rate for the same variant moves by 15-40% within minutes): the JSON keeps each round
under ``rounds`` and reports every number as its median over the rounds (the ratios: the median of
each round's ratio, measured side by side within the round); it is written after every round
(``rounds_finished``).
CI runs the plumbing on a tiny budget (``tests/test_benchmarks.py``); the figures in the README
come from a full run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tensordict.nn import TensorDictModuleBase

ROOT = Path(__file__).resolve().parents[1]
if "--code" in sys.argv:  # internal: a variant measured with another checkout's package (--baseline)
    ROOT = Path(sys.argv[sys.argv.index("--code") + 1]).resolve()

REGIMES = {
    "default": [],
    "many_agents": ["env.av_share=1.0", "env.demand=high", "env.max_agents=64"],
    "cooperative": ["scenario=cooperative"],
    "cooperative_experiment": ["experiment=cooperative"],
}


def measure_env(overrides: list[str], steps: int, workers_env: bool = True) -> dict:
    import torch

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.training.collection import training_env_config

    torch.set_num_threads(1)
    cfg = compose(overrides)
    env = MergeEnv(training_env_config(cfg) if workers_env else cfg.env)
    env.set_seed(0)
    td = env.reset()
    agents = 0.0

    for _ in range(50):  # warm-up: SUMO start, first vehicles
        _, td = env.step_and_maybe_reset(random_legal(td))
    start = time.perf_counter()
    for _ in range(steps):
        agents += float(td["agents", "mask"].sum())
        _, td = env.step_and_maybe_reset(random_legal(td))
    wall = time.perf_counter() - start
    env.close()
    return {
        "steps_per_s": steps / wall,
        "agents_per_step": agents / steps,
        "merge_hold_share": env.config.merge_hold_share,
    }


class RandomLegalPolicy(TensorDictModuleBase):
    """:func:`random_legal` as a collector's policy: ``collect_free`` measures TorchRL's collection
    machinery with the ``env`` variant's draw in place of the network (no weights, no log-probs)."""

    in_keys = [("agents", "action_mask")]
    out_keys = [("agents", "action")]

    def forward(self, td):
        return random_legal(td)


def random_legal(td):
    """Merge with probability 1/2 where legal, else keep: the reference's random actions."""
    import torch

    from merge_rl.actions import ACTION_SETS, IDLE

    merge = ACTION_SETS["merge"].index("merge")  # the merge request of both built-in sets
    legal = td["agents", "action_mask"]
    td["agents", "action"] = torch.where((torch.rand(legal.shape[:-1]) < 0.5) & legal[..., merge], merge, IDLE)
    return td


def measure_collect(overrides: list[str], steps: int, free: bool = False) -> dict:
    """Training's collection; ``free``: with :class:`RandomLegalPolicy` instead of the actor."""
    import torch

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives import build_learner
    from merge_rl.training.collection import batches

    torch.set_num_threads(1)
    probe = compose(overrides)
    per_batch = probe.collector.frames_per_batch
    n = max(2, steps // per_batch) + 1
    cfg = compose([*overrides, f"collector.total_frames={n * per_batch}"])
    actor = RandomLegalPolicy() if free else build_learner(cfg, MergeEnv(cfg.env))[0]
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
    from merge_rl.composition import compose

    per_batch = compose(overrides).collector.frames_per_batch
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cmd = [
            sys.executable,
            "-m",
            "merge_rl.train",
            f"run_dir={run}",
            "logger.eval_every=0",
            f"collector.total_frames={(iterations + 1) * per_batch}",
            *overrides,
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)  # ROOT's merge_rl
        if proc.returncode:
            raise RuntimeError(proc.stderr[-2000:])

        try:
            from merge_rl.analysis.runs import values
        except ImportError:  # a --baseline checkout from before merge_rl.analysis: its CSV lines are step,value

            def values(run, name):
                return [float(r.split(",")[1]) for r in (run / "scalars" / f"{name}.csv").read_text().split()]

        # the first iteration starts the workers
        collect, optimise = values(run, "collect_s")[1:], values(run, "optimise_s")[1:]
        wall_s = values(run, "wall_s")
    phases = sum(collect) + sum(optimise)
    # wall-clock from the end of the first iteration to the end of the last: what a user waits for,
    # including what the loop does between the phases (checkpoints, validation, logging)
    return {
        "steps_per_s": len(collect) * per_batch / (wall_s[-1] - wall_s[0]),
        "steps_per_s_phases": len(collect) * per_batch / phases,
        "optimise_share": sum(optimise) / phases,
        "collect_s_per_iteration": sum(collect) / len(collect),
        "optimise_s_per_iteration": sum(optimise) / len(optimise),
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--regimes", nargs="+", default=list(REGIMES), choices=list(REGIMES))
    p.add_argument("--steps", type=int, default=4096, help="env steps measured for env and collect")
    p.add_argument("--iterations", type=int, default=6, help="timed training iterations")
    p.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="repeat every variant this many times, interleaved; report each number's median",
    )
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--overrides", nargs="*", default=[], help="applied to every variant")
    p.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="another checkout of the code: collect and train measured with it too, alternately",
    )
    p.add_argument(
        "--candidate",
        nargs="+",
        default=None,
        metavar="OVERRIDE",
        help="more overrides to weigh: collect and train measured with them too, alternately",
    )
    p.add_argument("--with", dest="extra", nargs="*", default=[], help=argparse.SUPPRESS)  # internal: a candidate's
    p.add_argument("--variant", help=argparse.SUPPRESS)  # internal: run one measurement, print JSON
    p.add_argument("--regime", help=argparse.SUPPRESS)
    p.add_argument("--code", help=argparse.SUPPRESS)  # internal: read before parsing (ROOT)
    a = p.parse_args(argv)
    if a.rounds < 1:
        p.error(f"--rounds must be >= 1, got {a.rounds}")
    if a.variant:
        overrides = [*REGIMES[a.regime], *a.overrides, *a.extra]
        fn = {
            "collect_free_single": lambda: measure_collect(overrides, a.steps, free=True),
            "env": lambda: measure_env(overrides, a.steps),
            "env_eval": lambda: measure_env(overrides, a.steps, workers_env=False),
            "collect": lambda: measure_collect(overrides, a.steps),
            "collect_free": lambda: measure_collect(overrides, a.steps, free=True),
            "train": lambda: measure_train(overrides, a.iterations),
        }[a.variant]
        print(json.dumps(fn()))
        return

    def variant_cmd(regime: str, variant: str, code: Path | None = None, extra: list[str] = ()) -> list[str]:
        """This script measuring one variant in a fresh process (with ``code``'s package if given)."""
        return [
            sys.executable,
            __file__,
            "--variant",
            variant,
            "--regime",
            regime,
            "--steps",
            str(a.steps),
            "--iterations",
            str(a.iterations),
            *(["--code", str(code)] if code else []),
            "--overrides",
            *a.overrides,
            "--with",
            *extra,
        ]

    def measure(regime: str, variant: str, code: Path | None = None, extra: list[str] = ()) -> dict:
        cmd = variant_cmd(regime, variant, code, extra)
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_with_code(code))
        if proc.returncode:
            sys.exit(f"{regime}/{variant} failed:\n{proc.stderr[-3000:]}")
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        label = "baseline " if code else " ".join(extra) + " " if extra else ""
        print(f"{regime:12s} {variant:8s} {label}{out}", flush=True)
        return out

    def measure_parallel(regime: str, workers: int, variant: str = "env", extra: list[str] = ()) -> dict:
        """``workers`` processes of ``variant`` started together; their summed rate."""
        cmd = variant_cmd(regime, variant, extra=extra)
        procs = [
            subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(workers)
        ]
        outs = [p.communicate() for p in procs]
        name = "env_parallel" if variant == "env" else f"{variant} x{workers}"
        for p, (_, err) in zip(procs, outs):
            if p.returncode:
                sys.exit(f"{regime}/{name} failed:\n{err[-3000:]}")
        rates = [json.loads(out.strip().splitlines()[-1])["steps_per_s"] for out, _ in outs]
        out = {"steps_per_s": sum(rates), "processes": workers, "per_process": rates}
        print(f"{regime:12s} {name} {out}", flush=True)
        return out

    def ratios(row: dict, env: dict, parallel: dict, env_eval: dict) -> dict:
        base = row["collect"]["workers"] * env["steps_per_s"]
        base_eval = row["collect"]["workers"] * env_eval["steps_per_s"]
        concurrent = parallel["steps_per_s"]
        if "collect_free" in row:
            row = {
                **row,
                "collect_free_ratio": row["collect_free"]["steps_per_s"] / base,
                "collect_free_vs_concurrent": row["collect_free"]["steps_per_s"] / concurrent,
            }
        return {
            **row,
            "collect_vs_concurrent": row["collect"]["steps_per_s"] / concurrent,
            "train_vs_concurrent": row["train"]["steps_per_s"] / concurrent,
            "collect_ratio": row["collect"]["steps_per_s"] / base,
            "train_ratio": row["train"]["steps_per_s"] / base,
            "collect_ratio_eval_env": row["collect"]["steps_per_s"] / base_eval,
            "train_ratio_eval_env": row["train"]["steps_per_s"] / base_eval,
        }

    results = {"load_average_start": os.getloadavg()[0]}
    if a.baseline:
        results["baseline_root"] = str(a.baseline)
        results["baseline_commit"] = _commit(a.baseline)
    results["commit"] = _commit(ROOT)

    def one_round(regime: str) -> dict:
        """Every variant of ``regime`` once, in order; the ratios within the round."""
        env = measure(regime, "env")
        env_eval = measure(regime, "env_eval")
        workers = compose_workers(regime, a.overrides)
        parallel = measure_parallel(regime, workers)
        row, old, cand = (
            {
                "env": env,
                "env_eval": env_eval,
                "env_parallel": parallel,
                "parallel_ceiling": parallel["steps_per_s"] / (workers * env["steps_per_s"]),
            },
            {},
            {},
        )
        row["collect_free"] = measure(regime, "collect_free")  # the collector alone: the ceiling of collect
        # W in-process collectors at once: the rollout bookkeeping without the multi-process collector
        per_worker = compose_batch(regime, a.overrides) // workers
        single = ["collector.workers=1", f"collector.frames_per_batch={per_worker}"]
        row["collect_free_concurrent"] = measure_parallel(regime, workers, "collect_free_single", single)
        row["bookkeeping_vs_concurrent"] = row["collect_free_concurrent"]["steps_per_s"] / parallel["steps_per_s"]
        row["multisync_vs_in_process"] = (
            row["collect_free"]["steps_per_s"] / row["collect_free_concurrent"]["steps_per_s"]
        )
        for variant in ("collect", "train"):
            if a.baseline:  # alternately: the baseline first, then this code
                old[variant] = measure(regime, variant, a.baseline)
            row[variant] = measure(regime, variant)
            if a.candidate:
                cand[variant] = measure(regime, variant, extra=a.candidate)
        result = ratios(row, env, parallel, env_eval)
        if a.baseline:
            result["baseline"] = {k: v for k, v in ratios(old, env, parallel, env_eval).items()}
        if a.candidate:
            result["candidate"] = {"overrides": a.candidate, **ratios(cand, env, parallel, env_eval)}
        return result

    for regime in a.regimes:
        per_round = []
        for _ in range(a.rounds):
            per_round.append(one_round(regime))
            results[regime] = {**median_of(per_round), "rounds": per_round} if a.rounds > 1 else per_round[0]
            if a.json:  # after every round: a long run stopped early keeps its finished rounds
                a.json.write_text(json.dumps({**results, "rounds_finished": len(per_round)}, indent=2))
    results["load_average_end"] = os.getloadavg()[0]

    print(f"\nload average {results['load_average_start']:.2f} -> {results['load_average_end']:.2f}")
    print(
        "| regime | agents/step | env steps/s (1 env) | concurrent ref. steps/s (W envs at once) | "
        "concurrent / (W x env) | workers | collect steps/s | train steps/s | collect / concurrent | "
        "free collect / concurrent | train / concurrent | collect / (W x env) | train / (W x env) | optimise share | "
        "W free in-process collectors / concurrent | free MultiSync / W free in-process collectors |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for regime in a.regimes:
        for label, r in (
            (regime, results[regime]),
            (f"{regime} (baseline)", results[regime].get("baseline")),
            (f"{regime}, {' '.join(a.candidate or [])}", results[regime].get("candidate")),
        ):
            if r is None:
                continue
            env, ref = results[regime]["env"], results[regime]
            print(
                f"| {label} | {env['agents_per_step']:.1f} | {env['steps_per_s']:.0f} | "
                f"{ref['env_parallel']['steps_per_s']:.0f} | {ref['parallel_ceiling']:.2f} | "
                f"{r['collect']['workers']} | {r['collect']['steps_per_s']:.0f} | {r['train']['steps_per_s']:.0f} | "
                f"{r['collect_vs_concurrent']:.2f} | {ref['collect_free_vs_concurrent']:.2f} | "
                f"{r['train_vs_concurrent']:.2f} | {r['collect_ratio']:.2f} | {r['train_ratio']:.2f} | "
                f"{r['train']['optimise_share']:.2f} | {ref['bookkeeping_vs_concurrent']:.2f} | "
                f"{ref['multisync_vs_in_process']:.2f} |"
            )
    if a.json:
        a.json.write_text(json.dumps(results, indent=2))


def median_of(rounds: list[dict]) -> dict:
    """Each number of the rounds' results (same structure) replaced by its median over the rounds;
    anything else as in the first round. The ratios are the medians of each round's ratio."""
    first = rounds[0]
    out = {}
    for key, value in first.items():
        if isinstance(value, dict):
            out[key] = median_of([r[key] for r in rounds])
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = statistics.median(r[key] for r in rounds)
        else:
            out[key] = value
    return out


def compose_batch(regime: str, overrides: list[str]) -> int:
    """The regime's ``collector.frames_per_batch`` (over all workers)."""
    from merge_rl.composition import compose

    return compose([*REGIMES[regime], *overrides]).collector.frames_per_batch


def compose_workers(regime: str, overrides: list[str]) -> int:
    """The collector workers of the regime's config (the ``W`` of the ratios)."""
    from merge_rl.composition import compose

    return compose([*REGIMES[regime], *overrides]).collector.workers


def _with_code(code: Path | None) -> dict | None:
    """The environment of a variant's process: ``code``'s package first on ``PYTHONPATH`` (ahead of
    the installed one), or this process's environment unchanged."""
    if code is None:
        return None
    path = os.pathsep.join(filter(None, [str(Path(code).resolve()), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path}


def _commit(root: Path) -> str | None:
    proc = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    return proc.stdout.strip() or None if proc.returncode == 0 else None


if __name__ == "__main__":
    main()
