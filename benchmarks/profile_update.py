"""Profile one optimisation phase (targets + epochs of minibatch updates) on a saved real batch.

    python benchmarks/profile_update.py collect --regime cooperative --out outputs/batch_cooperative.pt
    python benchmarks/profile_update.py time outputs/batch_cooperative.pt [--repeats 3] [--overrides model.neighbour_hidden=32]
    python benchmarks/profile_update.py time outputs/batch_cooperative.pt --baseline ROOT [--json PATH]
    python benchmarks/profile_update.py profile outputs/batch_cooperative.pt [--sort self_cpu_time_total]

``collect`` runs training's collection (the regime's config, its workers, the freshly initialised
actor of ``seed``) for one batch and saves it with the learner's initial weights, so that the
offline phases see the same batch, weights and seed every time. ``time`` runs the phase of
:func:`merge_rl.training.update.learn` (``compute_targets``, buffer, ``optimise``) single-threaded
and prints wall seconds per part and the CPU seconds of the whole (steadier on a shared machine); ``profile`` runs it under ``torch.profiler`` and prints the
operator table plus a breakdown by ``record_function`` region (targets, critic, actor, loss,
backward, optimiser step). Regimes as in ``benchmarks/training_throughput.py``. ``--overrides`` on
``time``/``profile`` change the learner on the same batch (e.g. ``model.neighbour_hidden=32``); a
model the saved weights do not fit starts from the seed's fresh weights instead (same work).
``time --baseline ROOT`` weighs this checkout against another one (e.g. ``git worktree add /tmp/base
<commit>``): each repeat runs the phase once with ROOT's package and once with this one, alternately,
each in a fresh process, on the same batch and weights; it reports each one's CPU seconds, their
ratio per repeat and its median, and the loss both computed (``--json``: all of it).
``--baseline-overrides`` gives the baseline's runs overrides of their own (default: ``--overrides``),
so that ``--baseline .`` weighs a setting against another in this checkout (e.g.
``--overrides algo.checkpoint_counterfactual=true --baseline-overrides``: with and without).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

REGIMES = {  # those of benchmarks/training_throughput.py
    "default": [],
    "many_agents": ["env.av_share=1.0", "env.demand=high", "env.max_agents=64"],
    "cooperative": ["scenario=cooperative"],
    "cooperative_experiment": ["experiment=cooperative"],
}


def collect(regime: str, out: Path, overrides: list[str]) -> None:
    import torch

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives import build_learner
    from merge_rl.training.collection import batches

    torch.set_num_threads(1)
    overrides = [*REGIMES[regime], *overrides]
    probe = compose(overrides)
    cfg = compose([*overrides, f"collector.total_frames={probe.collector.frames_per_batch}"])
    torch.manual_seed(cfg.seed)
    actor, loss = build_learner(cfg, MergeEnv(cfg.env))
    state = {k: v.clone() for k, v in loss.state_dict().items()}
    counters = {"iteration": 0, "frames": 0}
    stream = batches(cfg, actor, counters)
    try:
        batch = next(iter(stream)).clone()
    finally:
        stream.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"batch": batch.cpu(), "state": state, "overrides": overrides}, out)
    mask = batch["agents", "mask"]
    print(
        f"saved {out}: batch {tuple(batch.shape)}, slots {mask.shape[-1]}, "
        f"agents/step {mask.sum(-1).float().mean():.2f} (max {int(mask.sum(-1).max())})"
    )


def setup(path: Path, overrides: list[str] = ()):
    import torch

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives import build_learner

    try:
        from merge_rl.training.update import make_buffer, make_optimiser
    except ImportError:  # a --baseline checkout whose update is in training/loop.py
        from merge_rl.training.loop import make_buffer, make_optimiser

    saved = torch.load(path, weights_only=False)
    cfg = compose([*saved["overrides"], *overrides])
    torch.manual_seed(cfg.seed)
    _, loss = build_learner(cfg, MergeEnv(cfg.env))
    fits = all(
        saved["state"].get(k) is not None and saved["state"][k].shape == v.shape for k, v in loss.state_dict().items()
    )
    if fits:
        loss.load_state_dict(saved["state"])
    optimiser, _ = make_optimiser(loss, cfg.algo, 1)
    buffer = make_buffer(cfg.collector.frames_per_batch, cfg.algo.minibatch_size)
    return cfg, saved["batch"], loss, optimiser, buffer


REGIONS = (
    "targets",
    "buffer",
    "buffer.sample",
    "targets.next_value",
    "loss.forward",
    "loss.actor",
    "loss.critic",
    "backward",
    "clip_grad_norm",
    "optimiser.step",
)


def label(loss, optimiser, buffer) -> None:
    """``record_function`` regions around the loss's parts (actor, critic, V of the next steps),
    the sampling, the backward pass and the optimiser step, for the profile's breakdown."""
    import torch
    from torch.profiler import record_function

    def wrap(obj, name, region):
        fn = getattr(obj, name)

        def wrapped(*args, **kwargs):
            with record_function(region):
                return fn(*args, **kwargs)

        setattr(obj, name, wrapped)

    wrap(loss.actor_network, "get_dist", "loss.actor")
    if hasattr(loss, "value_network"):  # POCA: V and b in one call, V of the next steps apart
        wrap(loss, "_critic", "loss.critic")
        wrap(loss.value_network, "forward", "targets.next_value")
    else:  # TorchRL's PPO losses: the value net's term
        wrap(loss, "loss_critic", "loss.critic")
    wrap(loss, "forward", "loss.forward")
    wrap(optimiser, "step", "optimiser.step")
    wrap(buffer, "sample", "buffer.sample")
    backward = torch.Tensor.backward

    def labelled_backward(self, *args, **kwargs):
        with record_function("backward"):
            return backward(self, *args, **kwargs)

    torch.Tensor.backward = labelled_backward
    clip = torch.nn.utils.clip_grad_norm_

    def labelled_clip(*args, **kwargs):
        with record_function("clip_grad_norm"):
            return clip(*args, **kwargs)

    torch.nn.utils.clip_grad_norm_ = labelled_clip


def run_phase(cfg, batch, loss, optimiser, buffer, seed: int = 0) -> dict[str, float]:
    """One phase as :func:`merge_rl.training.update.learn` runs it; returns seconds per part."""
    import torch

    try:
        from merge_rl.training.update import optimise
    except ImportError:  # a --baseline checkout whose update is in training/loop.py
        from merge_rl.training.loop import optimise

    a = cfg.algo
    batch = batch.clone()
    torch.manual_seed(seed)
    t0, c0 = time.perf_counter(), time.process_time()
    with torch.profiler.record_function("targets"):
        loss.compute_targets(batch)
    t1 = time.perf_counter()
    with torch.profiler.record_function("buffer"):
        buffer.empty()
        buffer.extend(batch.reshape(-1))
    t2 = time.perf_counter()
    record = optimise(
        loss, optimiser, buffer, epochs=a.epochs, minibatch_size=a.minibatch_size, max_grad_norm=a.max_grad_norm
    )
    t3 = time.perf_counter()
    return {
        "targets_s": t1 - t0,
        "buffer_s": t2 - t1,
        "optimise_s": t3 - t2,
        "total_s": t3 - t0,
        "cpu_s": time.process_time() - c0,
        "loss": record["loss"],
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--regime", default="cooperative", choices=list(REGIMES))
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--overrides", nargs="*", default=[])
    t = sub.add_parser("time")
    t.add_argument("batch", type=Path)
    t.add_argument("--repeats", type=int, default=3)
    t.add_argument("--overrides", nargs="*", default=[])
    t.add_argument(
        "--baseline", type=Path, default=None, help="another checkout: its phase and this one's, alternately"
    )
    t.add_argument("--baseline-overrides", nargs="*", default=None, help="the baseline's (default: --overrides)")
    t.add_argument("--json", type=Path, default=None)
    t.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # internal: one phase, its JSON
    f = sub.add_parser("profile")
    f.add_argument("batch", type=Path)
    f.add_argument("--sort", default="self_cpu_time_total")
    f.add_argument("--rows", type=int, default=40)
    f.add_argument("--overrides", nargs="*", default=[])
    a = p.parse_args(argv)
    if a.cmd == "collect":
        collect(a.regime, a.out, a.overrides)
        return
    if a.cmd == "time" and a.baseline is not None:
        side_by_side(a)
        return

    import torch

    from merge_rl.objectives.poca import decision_mask

    torch.set_num_threads(1)
    cfg, batch, loss, optimiser, buffer = setup(a.batch, a.overrides)
    mask = batch["agents", "mask"]
    n = mask.sum(-1, keepdim=True)  # a counterfactual set holds the step's n active agents: n pairs
    chooses = decision_mask(batch)
    every, decided = int((mask * n).sum()), int((chooses * n).sum())
    print(
        f"batch {tuple(batch.shape)}, slots {mask.shape[-1]}, agents/step {mask.sum(-1).float().mean():.2f}, "
        f"epochs {cfg.algo.epochs}, minibatch {cfg.algo.minibatch_size}; counterfactual pairs: {every} for every "
        f"active agent, {decided} for the deciding ones ({decided / max(every, 1):.0%})"
    )
    if a.cmd == "time" and a.one:
        print(json.dumps(run_phase(cfg, batch, loss, optimiser, buffer)))
        return
    if a.cmd == "time":
        for _ in range(a.repeats):  # fresh weights each time: the same work
            cfg, batch, loss, optimiser, buffer = setup(a.batch, a.overrides)
            print({k: round(v, 4) for k, v in run_phase(cfg, batch, loss, optimiser, buffer).items()}, flush=True)
        return
    run_phase(cfg, batch, loss, optimiser, buffer)  # warm-up
    cfg, batch, loss, optimiser, buffer = setup(a.batch, a.overrides)
    label(loss, optimiser, buffer)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        wall = run_phase(cfg, batch, loss, optimiser, buffer)["total_s"]
    events = prof.key_averages()
    print(events.table(sort_by=a.sort, row_limit=a.rows))
    regions = [e for e in events if e.key in REGIONS]
    print(f"\nregions (inclusive CPU time, share of the phase's {wall:.2f} s wall):")
    for e in sorted(regions, key=lambda e: -e.cpu_time_total):
        print(f"  {e.key:20s} {e.cpu_time_total / 1e6:8.3f} s  {e.cpu_time_total / 1e6 / wall:6.1%}  x{e.count}")


def side_by_side(a) -> None:
    """``time --baseline``: the phase with the baseline's package, then with this one, per repeat."""

    base_overrides = a.overrides if a.baseline_overrides is None else a.baseline_overrides

    def one(root: Path, overrides: list[str]) -> dict:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
        cmd = [sys.executable, __file__, "time", str(a.batch), "--one", "--overrides", *overrides]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode:
            sys.exit(f"{root}: {proc.stderr[-3000:]}")
        return json.loads(proc.stdout.strip().splitlines()[-1])

    rounds = []
    for _ in range(a.repeats):
        base, ours = one(a.baseline.resolve(), base_overrides), one(ROOT, a.overrides)
        rounds.append({"baseline": base, "candidate": ours, "cpu_ratio": base["cpu_s"] / ours["cpu_s"]})
        print(
            f"baseline cpu {base['cpu_s']:.3f} s, loss {base['loss']:.6f} | this checkout cpu {ours['cpu_s']:.3f} s, "
            f"loss {ours['loss']:.6f} | baseline / this {rounds[-1]['cpu_ratio']:.2f}",
            flush=True,
        )
    median = statistics.median(r["cpu_ratio"] for r in rounds)
    print(f"median CPU-time ratio baseline / this checkout: {median:.2f}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        result = {
            "batch": str(a.batch),
            "overrides": a.overrides,
            "baseline_overrides": base_overrides,
            "baseline_root": str(a.baseline),
            "load_average": os.getloadavg()[0],
            "cpu_ratio_median": median,
            "rounds": rounds,
        }
        a.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
