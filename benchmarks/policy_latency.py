"""Policy latency per env step: the TorchRL ``ProbabilisticActor`` vs its lean rollout twin.

    python benchmarks/policy_latency.py [--regimes default cooperative] [--states 400] [--repeats 5]
                                        [--compile] [--json PATH]

Per regime, one ``MergeEnv`` drives ``--states`` steps with the actor and records every state;
then both policies act on the same recorded states, alternately, ``--repeats`` rounds (one torch
thread, no gradients, as in a collector worker). Reported: milliseconds per step for each (the
median round), their ratio, and the bare net's time (``PolicyNet`` alone, no sampling) for the
part of the cost that is the network, through its ``forward`` (the loss's path) and through
``rollout_logits`` (the rollout's computation in torch: no packing of small sets, layers called
functionally; the lean twin runs it in numpy). The lean twin
(:class:`merge_rl.models.SamplingPolicy`) draws the same actions from the same random stream
(``tests/models/test_sampling_policy.py``), so only the time differs.

On the recorded states' slots with a choice (the rows the lean twin's net runs on), the net's
``PolicyNet.decide`` alone: eager (``decide_ms``) and through the lean twin's numpy net
(``decide_numpy_ms``); with ``--compile`` also through ``torch.compile(dynamic=True)``
(``decide_compiled_ms``, after ``compile_s`` of warm-up on those rows).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from merge_rl.composition import compose
from merge_rl.envs import MergeEnv
from merge_rl.models import ACTOR_IN_KEYS, rollout_policy
from merge_rl.objectives import build_learner

REGIMES = {"default": [], "cooperative": ["scenario=cooperative"]}


def record_states(overrides: list[str], n: int):
    cfg = compose(overrides)
    env = MergeEnv(cfg.env)
    env.set_seed(0)
    actor, _ = build_learner(cfg, env)
    td, states, agents = env.reset(), [], 0.0
    with torch.no_grad():
        for _ in range(n):
            td = actor(td)
            states.append(td.exclude(("agents", "logits"), ("agents", "action"), ("agents", "action_log_prob")).clone())
            agents += float(td["agents", "mask"].sum())
            _, td = env.step_and_maybe_reset(td)
    env.close()
    return actor, states, agents / n


def per_step_ms(fn, states) -> float:
    start = time.perf_counter()
    for td in states:
        fn(td)
    return (time.perf_counter() - start) / len(states) * 1e3


def per_call_ms(fn, rows) -> float:
    start = time.perf_counter()
    for args in rows:
        fn(*args)
    return (time.perf_counter() - start) / max(len(rows), 1) * 1e3


def measure(overrides: list[str], n: int, repeats: int, compiled: bool = False) -> dict:
    torch.set_num_threads(1)
    actor, states, agents = record_states(overrides, n)
    lean, net = rollout_policy(actor), actor.module[0].module
    bare = lambda td: net(*(td.get(key) for key in ACTOR_IN_KEYS))  # noqa: E731
    rollout = lambda td: net.rollout_logits(*(td.get(key) for key in ACTOR_IN_KEYS))  # noqa: E731
    rows = []  # per state with a choice: the inputs of the rows the lean twin's net runs on
    for td in states:
        choice = td.get(("agents", "action_mask")).sum(-1) > 1
        if choice.any():
            rows.append(tuple(td.get(key)[choice] for key in ACTOR_IN_KEYS[:3]))
    rounds = {"actor": [], "lean": [], "net": [], "rollout_net": [], "decide": [], "decide_numpy": []}
    extra = {}
    if compiled and rows:
        start = time.perf_counter()
        fn = torch.compile(net.decide, dynamic=True)
        with torch.no_grad():
            per_call_ms(fn, rows)
        extra["compile_s"] = time.perf_counter() - start
        rounds["decide_compiled"] = []
    with torch.no_grad():
        for _ in range(repeats):
            rounds["actor"].append(per_step_ms(actor, [s.clone() for s in states]))
            rounds["lean"].append(per_step_ms(lean, [s.clone() for s in states]))
            rounds["net"].append(per_step_ms(bare, states))
            rounds["rollout_net"].append(per_step_ms(rollout, states))
            rounds["decide"].append(per_call_ms(net.decide, rows))
            rounds["decide_numpy"].append(per_call_ms(lean.decide, rows))
            if "decide_compiled" in rounds:
                rounds["decide_compiled"].append(per_call_ms(fn, rows))
    ms = {k: statistics.median(v) for k, v in rounds.items()}
    for key in ("decide", "decide_numpy", "decide_compiled"):
        if key in ms:
            extra[f"{key}_ms"] = ms[key]
    extra["states_with_a_choice"] = len(rows)
    extra["decide_over_numpy"] = ms["decide"] / ms["decide_numpy"] if rows else None
    if "decide_compiled" in ms:
        extra["decide_over_compiled"] = ms["decide"] / ms["decide_compiled"]
    return {
        **extra,
        "agents_per_step": agents,
        "actor_ms": ms["actor"],
        "lean_ms": ms["lean"],
        "net_ms": ms["net"],
        "rollout_net_ms": ms["rollout_net"],
        "actor_over_lean": ms["actor"] / ms["lean"],
        "net_over_rollout_net": ms["net"] / ms["rollout_net"],
        "states": n,
        "repeats": repeats,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--regimes", nargs="+", default=list(REGIMES), choices=list(REGIMES))
    p.add_argument("--states", type=int, default=400)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--compile", action="store_true", help="also time torch.compile of the net (its warm-up too)")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    results = {regime: measure(REGIMES[regime], a.states, a.repeats, a.compile) for regime in a.regimes}
    print(
        "| regime | agents/step | ProbabilisticActor [ms/step] | lean twin [ms/step] | net alone [ms/step] | "
        "its rollout path [ms/step] | actor / lean | net / rollout path |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for regime, r in results.items():
        print(
            f"| {regime} | {r['agents_per_step']:.1f} | {r['actor_ms']:.3f} | {r['lean_ms']:.3f} | "
            f"{r['net_ms']:.3f} | {r['rollout_net_ms']:.3f} | {r['actor_over_lean']:.2f} | "
            f"{r['net_over_rollout_net']:.2f} |"
        )
    print(
        "| regime | states with a choice | decide eager [ms/call] | numpy [ms/call] | compiled [ms/call] | compile warm-up [s] |"
    )
    print("|---|---|---|---|---|---|")
    for regime, r in results.items():
        print(
            f"| {regime} | {r['states_with_a_choice']} | {r.get('decide_ms', float('nan')):.3f} | "
            f"{r.get('decide_numpy_ms', float('nan')):.3f} | {r.get('decide_compiled_ms', float('nan')):.3f} | "
            f"{r.get('compile_s', float('nan')):.1f} |"
        )
    if a.json:
        a.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
