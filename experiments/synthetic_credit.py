"""POCA vs IPPO vs MAPPO on the synthetic credit-assignment game, same budget, several seeds.

    python experiments/synthetic_credit.py --seeds 0 1 2 3 4 --out experiments/results/synthetic_credit.md

The game is :class:`merge_rl.envs.synthetic.SyntheticCreditEnv` (32 slots, about 26 agents
present, arriving and leaving; shared mean team reward; optimum 1.0, any gap-blind policy 0.5).
Each (algo, seed) run trains in this process, one after the other, on one intra-op thread, with
the budget below (the one ``tests/test_learning_synthetic.py`` uses; ``--iterations``,
``--slots``, ``--envs``, ... vary it, ``frames_per_batch = envs * horizon``). Prints a markdown table of the final team
reward (mean of the last 3 iterations) per seed, their mean, the iterations each run needed to
first reach ``--target`` and the wall time per run; ``--out`` also writes it to a file.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from merge_rl.composition import compose
from merge_rl.envs.synthetic import SyntheticCreditEnv
from merge_rl.training.loop import train

#: env, model and budget of the test (tests/test_learning_synthetic.py)
ENV = dict(num_envs=4, n_slots=32, horizon=32)
MODEL = dict(hidden=32, heads=2, gamma=0.5, lmbda=0.5, entropy_coeff=0.01)
BUDGET = dict(frames_per_batch=128, iterations=30, epochs=4, minibatch_size=64, lr=3e-3, max_grad_norm=1.0)


def overrides(algo: str, seed: int, model=MODEL, budget=BUDGET) -> list[str]:
    """The training app's config for one run (one worker, reward scale 1, no checkpoints to speak of)."""
    b = budget
    return [
        f"algo={algo}",
        f"seed={seed}",
        "collector.workers=1",
        "algo.reward_scale=1.0",
        "learner_threads=1",
        "logger.checkpoint_every=1000",
        f"collector.frames_per_batch={b['frames_per_batch']}",
        f"collector.total_frames={b['iterations'] * b['frames_per_batch']}",
        f"algo.epochs={b['epochs']}",
        f"algo.minibatch_size={b['minibatch_size']}",
        f"algo.lr={b['lr']}",
        f"algo.max_grad_norm={b['max_grad_norm']}",
        f"model.hidden={model['hidden']}",
        f"model.heads={model['heads']}",
        f"algo.gamma={model['gamma']}",
        f"algo.lmbda={model['lmbda']}",
        f"algo.entropy_coeff={model['entropy_coeff']}",
    ]


def run(algo: str, seed: int, env_kwargs=ENV, model=MODEL, budget=BUDGET, verbose=False) -> dict:
    """Train ``algo`` on a fresh game with the app's loop; ``{"team_reward": [per iteration], "wall_s": s}``."""
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as run_dir:
        cfg = compose([*overrides(algo, seed, model, budget), f"run_dir={run_dir}"])
        h = train(cfg, env_fn=lambda: SyntheticCreditEnv(**env_kwargs, seed=seed))["history"]
    if verbose:
        for i, r in enumerate(h["team_reward"]):
            print(f"  {algo} s{seed} it {i:3d} team {r:.3f}", flush=True)
    return dict(team_reward=h["team_reward"], wall_s=time.perf_counter() - start)


def final(r: list[float]) -> float:
    return sum(r[-3:]) / len(r[-3:])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algos", nargs="*", default=["poca", "ippo", "mappo"])
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=BUDGET["iterations"])
    p.add_argument("--slots", type=int, default=ENV["n_slots"])
    p.add_argument("--envs", type=int, default=ENV["num_envs"])
    p.add_argument("--minibatch", type=int, default=BUDGET["minibatch_size"])
    p.add_argument("--epochs", type=int, default=BUDGET["epochs"])
    p.add_argument("--gamma", type=float, default=MODEL["gamma"])
    p.add_argument("--lmbda", type=float, default=MODEL["lmbda"])
    p.add_argument("--lr", type=float, default=BUDGET["lr"])
    p.add_argument("--target", type=float, default=0.95, help="report the first iteration reaching this")
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="also write the markdown table here")
    a = p.parse_args(argv)
    env = {**ENV, "n_slots": a.slots, "num_envs": a.envs}
    model = {**MODEL, "gamma": a.gamma, "lmbda": a.lmbda}
    budget = {
        **BUDGET,
        "iterations": a.iterations,
        "lr": a.lr,
        "epochs": a.epochs,
        "minibatch_size": a.minibatch,
        "frames_per_batch": a.envs * env["horizon"],
    }

    results = {}
    for algo in a.algos:
        for seed in a.seeds:
            r = run(algo, seed, env, model, budget, a.verbose)
            results[algo, seed] = r
            hit = next((i + 1 for i, x in enumerate(r["team_reward"]) if x >= a.target), None)
            r["hit"] = hit
            print(
                f"{algo} seed {seed}: first {r['team_reward'][0]:.3f} final {final(r['team_reward']):.3f} "
                f"reached {a.target} at it {hit} ({r['wall_s']:.0f} s)",
                flush=True,
            )

    frames = budget["iterations"] * budget["frames_per_batch"]
    lines = [
        "# Synthetic credit-assignment game: POCA vs IPPO vs MAPPO",
        "",
        f"`SyntheticCreditEnv({', '.join(f'{k}={v}' for k, v in env.items())})`: optimum team reward 1.0, "
        "any gap-blind policy (random play) 0.5.",
        f"Budget: {budget['iterations']} iterations x {budget['frames_per_batch']} env steps = {frames} steps, "
        f"{budget['epochs']} epochs of {budget['minibatch_size']}-step minibatches, Adam {budget['lr']:g}, "
        f"grad-norm clip {budget['max_grad_norm']:g}; model {model}. One intra-op thread.",
        "",
        f"Final team reward (mean of the last 3 iterations); in brackets the first iteration with team "
        f"reward >= {a.target} (- if never).",
        "",
        "Equal environment steps, not equal compute: a POCA update costs about 3x an IPPO/MAPPO one "
        "(a second, observation-action encoder and one attention set per agent for the baselines). Wall times are one core of a "
        "shared, loaded 2-core CPU.",
        "",
        "| algo | " + " | ".join(f"seed {s}" for s in a.seeds) + " | mean | wall s/run |",
        "|---" * (len(a.seeds) + 3) + "|",
    ]
    for algo in a.algos:
        rs = [results[algo, s] for s in a.seeds]
        cells = [f"{final(r['team_reward']):.3f} ({r['hit'] or '-'})" for r in rs]
        mean = sum(final(r["team_reward"]) for r in rs) / len(rs)
        wall = sum(r["wall_s"] for r in rs) / len(rs)
        lines.append(f"| {algo} | " + " | ".join(cells) + f" | {mean:.3f} | {wall:.0f} |")
    table = "\n".join(lines) + "\n"
    print(table)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(table)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
