"""How the cost of learning scales with the number of agents: the same road and demand, more AVs.

    python benchmarks/scale_agents.py [--slots 16 32 64 128 256] [--frames 2048] [--minibatches 2]
                                      [--repeats 2] [--mem-limit-gib 12] [--no-memory-bound]
                                      [--json PATH] [--plot PATH] [--overrides ...]

Variants, each measured in fresh processes, one after the other:

- ``default``: the default config (``python -m merge_rl.train``'s: ``lane_drop``, 16 slots, 30% AVs,
  medium demand), the reference;
- ``slots_N`` for each ``N`` of ``--slots``: the five-lane motorway of ``docs/examples/motorway/``
  (its README routes and shares) at peak demand (``env.demand_levels_vph.high`` = ``--vph``,
  default 9,000 veh/h), ``env.max_agents=N`` and ``env.av_share=N/256`` (1.0 at 256 slots: every
  vehicle an AV), so that the active agents grow with the slots on the same traffic. Episodes are
  made long enough (``env.episode_s``) that the batch is collected after ``--warmup`` decisions
  (the zone filled) without a reset.

Per variant, process 1 (collection): the learner's freshly initialised actor (seed 0) in its
rollout twin (:func:`merge_rl.models.rollout_policy`, what the collectors run) over the env of
training's workers, TorchRL's ``rollout`` of ``--frames`` decisions; measured: seconds per env step
(SUMO + observation + TorchRL's step, i.e. the rollout minus the policy) and per actor forward, the
active agents per step. The batch and the initial weights go to a file. Process 2 (update, under an
address-space limit of ``--mem-limit-gib`` so that a batch that does not fit fails instead of
swapping a shared machine): on that batch with those weights, single-threaded, the critic over
the batch without gradients (``V`` and every deciding agent's counterfactual baseline ``b_i``, as
:meth:`~merge_rl.objectives.poca.POCALoss.compute_targets` runs it), the value alone (``V``); their
difference is the counterfactual sets. Then the update as :func:`merge_rl.training.update.learn` runs
it: ``compute_targets``, the buffer, and ``algo.epochs`` x ``frames / algo.minibatch_size``
minibatches of loss + backward + clipping + Adam (:func:`merge_rl.training.update.optimise`). With
``--minibatches K > 0`` only ``K`` minibatches are timed and the optimisation is extrapolated to all
of them (``update_extrapolated``); 0 times them all. Peak memory: the process's peak resident set
(``ru_maxrss``; torch 2.13 has no CPU allocator statistics), and the resident set before the update.
If the update does not fit under the limit at the config's minibatch (or :mod:`merge_rl.limits`
refuses it), it is measured again with half the minibatch (down to 8 steps), recorded as
``fits: false`` with the minibatch that did and each failure's last line. ``--no-memory-bound``: the
update process skips :mod:`merge_rl.limits`' bound of this machine's memory (the address-space
limit still applies), so that a config it refuses is measured instead (what the bound estimates).

Reported per variant: ``active_agents`` (mean per step), the times above, ``update_s`` and the cost
per active agent-step ``update_s / (frames x active_agents)``, and its ratio to the default's.
``--plot`` draws that cost against the active agents (matplotlib, Agg). CI runs the plumbing on a
tiny budget (``tests/test_benchmarks.py``); the figures in ``docs/throughput.md`` come from a full run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the variants' processes run this checkout's merge_rl

MOTORWAY_M = "24500112,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge"
MOTORWAY_RAMP = "119257908,119257909,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge,24500114"
MOTORWAY = [  # README's "Bring your own road"
    "road.net_file=docs/examples/motorway/motorway.net.xml",
    "road.route_shares=[0.7,0.1,0.1,0.1]",
    f"road.routes=[[{MOTORWAY_M},24500114],[{MOTORWAY_M},4711000],[119257906,{MOTORWAY_RAMP}],"
    f"[119257907,{MOTORWAY_RAMP}]]",
]
FULL_AV_SLOTS = 256  # av_share = slots / 256: every vehicle an AV at 256 slots


def variant_overrides(name: str, vph: float, frames: int, warmup: int, extra: list[str]) -> list[str]:
    """The config of one variant (module docstring); ``frames`` steps per batch."""
    batch = [f"collector.frames_per_batch={frames}", f"collector.total_frames={frames}"]
    if name == "default":
        return [*batch, *extra]
    slots = int(name.removeprefix("slots_"))
    horizon_s = 1.5 * (frames + warmup + 10)  # one episode holds the warm-up and the batch
    return [
        *MOTORWAY,
        "env.demand=high",
        f"env.demand_levels_vph.high={vph:g}",
        f"env.av_share={min(1.0, slots / FULL_AV_SLOTS):g}",
        f"env.max_agents={slots}",
        f"env.episode_s={horizon_s:g}",
        *batch,
        *extra,
    ]


def collect(overrides: list[str], warmup: int, out: Path) -> dict:
    import torch

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.models import rollout_policy
    from merge_rl.objectives import build_learner
    from merge_rl.training.collection import training_env_config

    torch.set_num_threads(1)
    cfg = compose(overrides)
    torch.manual_seed(cfg.seed)
    actor, loss = build_learner(cfg, MergeEnv(cfg.env))
    state = {k: v.clone() for k, v in loss.state_dict().items()}
    policy = rollout_policy(actor)
    spent = [0.0]

    def timed(td):
        t0 = time.perf_counter()
        td = policy(td)
        spent[0] += time.perf_counter() - t0
        return td

    env = MergeEnv(training_env_config(cfg), seed=cfg.seed)
    with torch.no_grad():
        td = env.reset()
        for _ in range(warmup):  # the zone fills
            _, td = env.step_and_maybe_reset(timed(td))
        frames = cfg.collector.frames_per_batch
        spent[0] = 0.0
        start = time.perf_counter()
        batch = env.rollout(frames, timed, auto_reset=False, tensordict=td, break_when_any_done=False)
        wall = time.perf_counter() - start
    env.close()
    torch.save({"batch": batch, "state": state, "overrides": overrides}, out)
    mask = batch["agents", "mask"]
    counts = mask.sum(-1).float()
    return {
        "slots": mask.shape[-1],
        "frames": batch.shape[0],
        "active_agents": float(counts.mean()),
        "active_agents_max": int(counts.max()),
        "active_agents_min": int(counts.min()),
        "resets_in_batch": int(batch["next", "done"].sum()),
        "env_step_s": (wall - spent[0]) / frames,
        "actor_forward_s": spent[0] / frames,
    }


def update(path: Path, overrides: list[str], minibatches: int, repeats: int, memory_bound: bool = True) -> dict:
    import torch

    from merge_rl import limits

    if not memory_bound:  # measure what the bound would refuse; RLIMIT_AS still holds
        limits.machine_memory = lambda: 2**62

    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives import build_learner
    from merge_rl.training.update import make_buffer, make_optimiser, optimise

    torch.set_num_threads(1)
    saved = torch.load(path, weights_only=False)
    cfg = compose([*saved["overrides"], *overrides])
    a, batch = cfg.algo, saved["batch"]
    frames = batch.shape[0]
    per_epoch = max(1, frames // a.minibatch_size)
    all_minibatches = a.epochs * per_epoch
    timed_minibatches = all_minibatches if minibatches <= 0 else min(minibatches, all_minibatches)

    def fresh():
        torch.manual_seed(cfg.seed)
        _, loss = build_learner(cfg, MergeEnv(cfg.env))
        loss.load_state_dict(saved["state"])
        return loss

    from merge_rl.objectives.poca import decision_mask

    mask = batch["agents", "mask"]
    n = mask.sum(-1, keepdim=True)  # agent i's counterfactual set holds the step's n active agents
    pairs = int((decision_mask(batch) * n).sum())
    loss = fresh()
    rss_setup = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    critic_s, value_s = [], []
    value_key = loss.value_network.out_keys[0]
    with torch.no_grad():
        for _ in range(repeats):  # the critic as compute_targets runs it: V and b, then V alone
            t0 = time.perf_counter()
            loss._chunked(loss._critic, batch, loss.critic_network.in_keys)
            t1 = time.perf_counter()
            loss._chunked(lambda t: (loss.value_network(t).get(value_key),), batch, loss.value_network.in_keys)
            critic_s.append(t1 - t0)
            value_s.append(time.perf_counter() - t1)
    phases = []
    for r in range(repeats):
        loss = fresh()
        optimiser, _ = make_optimiser(loss, a, 1)
        b = batch.clone()
        torch.manual_seed(r)
        t0 = time.perf_counter()
        loss.compute_targets(b)
        t1 = time.perf_counter()
        flat = b.reshape(-1)
        if timed_minibatches < all_minibatches:  # a random subset of the batch, K minibatches of it
            flat = flat[torch.randperm(frames)[: timed_minibatches * a.minibatch_size]]
        buffer = make_buffer(len(flat), a.minibatch_size)
        buffer.extend(flat)
        t2 = time.perf_counter()
        epochs = a.epochs if timed_minibatches == all_minibatches else 1
        optimise(loss, optimiser, buffer, epochs=epochs, minibatch_size=a.minibatch_size, max_grad_norm=a.max_grad_norm)
        t3 = time.perf_counter()
        per_minibatch = (t3 - t2) / timed_minibatches
        phases.append(
            {
                "targets_s": t1 - t0,
                "buffer_s": t2 - t1,
                "minibatch_s": per_minibatch,
                "update_s": (t1 - t0) + (t2 - t1) + per_minibatch * all_minibatches,
            }
        )
    median = {k: statistics.median(p[k] for p in phases) for k in phases[0]}
    critic, value = statistics.median(critic_s), statistics.median(value_s)
    return {
        **median,
        "critic_s": critic,
        "value_s": value,
        "counterfactual_s": critic - value,
        "counterfactual_pairs_per_step": pairs / frames,  # (deciding agent, member of its set) per step
        "pairs_per_step_all_active": int((mask * n).sum()) / frames,  # if every active agent decided
        "minibatch_size": a.minibatch_size,
        "epochs": a.epochs,
        "minibatches": all_minibatches,
        "timed_minibatches": timed_minibatches,
        "update_extrapolated": timed_minibatches < all_minibatches,
        "rss_setup_bytes": rss_setup,
        "rss_peak_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "repeats": phases,
    }


def _limit_memory(gib: float) -> None:
    if gib > 0:
        limit = int(gib * 1024**3)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def run_variant(cmd: list[str], mem_limit_gib: float = 0.0) -> tuple[dict | None, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run(
        cmd, capture_output=True, text=True, cwd=ROOT, env=env, preexec_fn=lambda: _limit_memory(mem_limit_gib)
    )
    if proc.returncode:
        return None, (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
    return json.loads(proc.stdout.strip().splitlines()[-1]), ""


def measure(name: str, a, tmp: Path, default_minibatch: int) -> dict:
    overrides = variant_overrides(name, a.vph, a.frames, 0 if name == "default" else a.warmup, a.overrides)
    batch = tmp / f"{name}.pt"
    base = [sys.executable, __file__, "--overrides", *overrides]
    # the collection needs no minibatch: the smallest, so that a minibatch beyond the memory bound
    # of merge_rl.limits is refused only by the update
    collect_cmd = [*base, "algo.minibatch_size=8", "--variant", "collect", "--warmup", str(a.warmup)]
    out, err = run_variant([*collect_cmd, "--batch", str(batch)])
    if out is None:
        sys.exit(f"{name}/collect failed: {err}")
    row = {"overrides": overrides, "collect": out}
    print(f"{name:10s} collect {out}", flush=True)
    minibatch, errors = default_minibatch, []
    while True:
        cmd = [
            *base,
            "--variant",
            "update",
            "--batch",
            str(batch),
            "--minibatches",
            str(a.minibatches),
            "--repeats",
            str(a.repeats),
            *(["--no-memory-bound"] if a.no_memory_bound else []),
            "--with",
            f"algo.minibatch_size={minibatch}",
        ]
        up, err = run_variant(cmd, a.mem_limit_gib)
        if up is not None:
            break
        errors.append({"minibatch_size": minibatch, "error": err})
        print(f"{name:10s} update at minibatch {minibatch} failed: {err}", flush=True)
        if minibatch <= 8:
            sys.exit(f"{name}/update failed down to minibatch 8: {err}")
        minibatch //= 2
    batch.unlink()
    row["update"] = {**up, "fits": not errors, "failed": errors, "mem_limit_gib": a.mem_limit_gib}
    agent_steps = out["frames"] * max(out["active_agents"], 1e-9)
    row["update_s_per_agent_step"] = up["update_s"] / agent_steps
    row["collect_s_per_agent_step"] = (out["env_step_s"] + out["actor_forward_s"]) / max(out["active_agents"], 1e-9)
    print(f"{name:10s} update {up['update_s']:.2f} s, {row['update_s_per_agent_step'] * 1e6:.1f} us/agent-step")
    return row


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for k, r in results["variants"].items() if k != "default"]
    default = results["variants"].get("default")
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    x = [r["collect"]["active_agents"] for r in rows]
    for key, label, marker in (
        ("update_s_per_agent_step", "update (targets + epochs x minibatches + Adam)", "o"),
        ("collect_s_per_agent_step", "collection (env step + actor)", "s"),
    ):
        ax.plot(x, [r[key] * 1e3 for r in rows], marker=marker, label=f"{label}, motorway")
        if default:
            ax.scatter([default["collect"]["active_agents"]], [default[key] * 1e3], marker="*", s=120, zorder=3)
    for r in rows:
        ax.annotate(
            f"{r['collect']['slots']}" + ("" if r["update"]["fits"] else "*"),
            (r["collect"]["active_agents"], r["update_s_per_agent_step"] * 1e3),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
        )
    if default:
        ax.annotate("default road", (default["collect"]["active_agents"], default["update_s_per_agent_step"] * 1e3))
        ref = default["update_s_per_agent_step"] * 1e3
        ax.axhline(2 * ref, ls="--", lw=0.8, color="grey", label="target: 2x the default's update cost")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("active agents per step (mean over the batch)")
    ax.set_ylabel("ms per active agent-step")
    ax.set_title("cost per active agent-step (labels: slots; *: minibatch halved to fit)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, nargs="*", default=[16, 32, 64, 128, 256])
    p.add_argument("--no-default", action="store_true", help="leave out the default-road reference")
    p.add_argument("--frames", type=int, default=2048, help="decisions per batch")
    p.add_argument("--warmup", type=int, default=150, help="motorway decisions before the batch (zone fills)")
    p.add_argument("--vph", type=float, default=9000.0, help="the motorway's peak demand [veh/h]")
    p.add_argument("--minibatches", type=int, default=2, help="minibatches timed (0: all), the rest extrapolated")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--mem-limit-gib", type=float, default=12.0, help="address-space limit of an update (0: none)")
    p.add_argument(
        "--no-memory-bound",
        action="store_true",
        help="the update skips merge_rl.limits' memory bound (RLIMIT_AS stays)",
    )
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plot", type=Path, default=None)
    p.add_argument("--overrides", nargs="*", default=[], help="applied to every variant")
    p.add_argument("--with", dest="extra", nargs="*", default=[], help=argparse.SUPPRESS)
    p.add_argument("--variant", choices=["collect", "update"], help=argparse.SUPPRESS)  # internal
    p.add_argument("--batch", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.variant == "collect":
        print(json.dumps(collect([*a.overrides, *a.extra], a.warmup, a.batch)))
        return
    if a.variant == "update":
        print(json.dumps(update(a.batch, a.extra, a.minibatches, a.repeats, not a.no_memory_bound)))
        return

    from merge_rl.composition import compose

    default_minibatch = compose(a.overrides).algo.minibatch_size
    names = ([] if a.no_default else ["default"]) + [f"slots_{n}" for n in a.slots]
    results = {
        "load_average_start": os.getloadavg()[0],
        "cpus": os.cpu_count(),
        "args": {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in vars(a).items()
            if k not in ("variant", "batch", "extra")
        },
    }
    results["commit"] = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        results["variants"] = {n: measure(n, a, Path(tmp), default_minibatch) for n in names}
    results["load_average_end"] = os.getloadavg()[0]
    ref = results["variants"].get("default")
    for row in results["variants"].values():
        if ref:
            row["cost_vs_default"] = row["update_s_per_agent_step"] / ref["update_s_per_agent_step"]
    print(f"\nload average {results['load_average_start']:.2f} -> {results['load_average_end']:.2f}")
    print(table(results))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(results, indent=2))
    if a.plot:
        plot(results, a.plot)


def table(results: dict) -> str:
    lines = [
        "| variant | slots | active agents (mean / max) | env step ms | actor ms | critic ms (V + b) | "
        "of which counterfactual | update s | update us / agent-step | vs default | minibatch | peak RSS GiB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results["variants"].items():
        c, u = r["collect"], r["update"]
        halved = "" if u["fits"] else f" ({u['failed'][0]['minibatch_size']} failed)"
        lines.append(
            f"| {name} | {c['slots']} | {c['active_agents']:.1f} / {c['active_agents_max']} | "
            f"{c['env_step_s'] * 1e3:.2f} | {c['actor_forward_s'] * 1e3:.2f} | {u['critic_s'] / c['frames'] * 1e3:.2f} | "
            f"{u['counterfactual_s'] / c['frames'] * 1e3:.2f} | {u['update_s']:.1f} | "
            f"{r['update_s_per_agent_step'] * 1e6:.1f} | {r.get('cost_vs_default', float('nan')):.2f} | "
            f"{u['minibatch_size']}{halved} | {u['rss_peak_bytes'] / 1024**3:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
