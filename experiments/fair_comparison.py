"""The learners compared on equal terms: the same tuning budget, the same selection rule, fresh seeds.

    python experiments/fair_comparison.py tune  [--budget 102400] [--only ALGO ...]   # settings x algorithms, tuning seed
    python experiments/fair_comparison.py final [--budget 401408]                     # tuned setting x fresh seeds
    python experiments/fair_comparison.py table                                       # markdown from what is done

Every algorithm (POCA, MAPPO, IPPO) gets the same :data:`SETTINGS` (6 settings over the learning
rate, the entropy coefficient, epochs x minibatches, value normalisation and clipping), trained
on the cooperative experiment (:data:`COMMON`) from training seed :data:`TUNING_SEED` at the
``tune`` budget (the same for all). Each run's checkpoint (``which=chosen``: the latest unless an
earlier one is better by a paired interval) is scored on the selection seeds
:data:`SELECTION_SEEDS` at medium and high demand, seeds that neither training nor the checkpoint
choice sees; an algorithm's tuned setting is the one of lowest mean delay over both levels (the
same rule for every algorithm). ``final`` trains the tuned setting of each algorithm, and POCA's
with ``algo.advantage=group_value`` (POCA without its counterfactual baseline), on the fresh seeds
:data:`FINAL_SEEDS` at the full budget; scoring them on the held-out seeds 1000-1009 is
``python -m merge_rl.evaluate`` on each final run.

Resumable: a run's folder under ``--runs`` is resumed from its latest checkpoint when its result
is missing, a finished run is skipped; each result is one JSON under ``--out``, written
atomically, so a sweep stopped anywhere continues where it stopped (two processes may split the
work with ``--only``). Runs one training at a time: its collector's two workers take the 2 cores.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from torchrl.checkpoint import Checkpoint

#: the cooperative experiment as every algorithm trains it (its prior start, neighbour width and
#: validation-seed checkpoint scores), the learning rate decaying linearly over each run's budget
COMMON = ["experiment=cooperative", "algo.lr_schedule=linear", "logger.eval_every=0"]
ALGOS = {"poca": ["algo=poca"], "mappo": ["algo=mappo"], "ippo": ["algo=ippo"]}
#: the ablation: POCA's tuned setting without the counterfactual baseline (final runs only)
ABLATION = {"poca_group_value": ("poca", ["algo=poca", "algo.advantage=group_value"])}
#: the same settings for every algorithm; "recipe" is the cooperative experiment's (lr 3e-4,
#: entropy 5e-3, 3 epochs x 8 minibatches of 256 steps, gradient clip 0.5, no value normalisation)
SETTINGS = {
    "recipe": [],
    # MAPPO's reference recipe (Yu et al. 2022): many epochs over few minibatches, a loose gradient
    # clip, value normalisation, value clipping, a Huber value loss, entropy 0.01
    "mappo_recipe": [
        "algo.epochs=10",
        "algo.minibatch_size=1024",
        "algo.max_grad_norm=10.0",
        "algo.value_norm=true",
        "algo.clip_value=0.2",
        "algo.critic_loss=smooth_l1",
        "algo.entropy_coeff=0.01",
    ],
    "value_norm": ["algo.value_norm=true"],
    "entropy_0.01": ["algo.entropy_coeff=0.01"],
    "lr_1e-3": ["algo.lr=1e-3"],
    "lr_1e-4_5x4": ["algo.lr=1e-4", "algo.epochs=5", "algo.minibatch_size=512"],
}
TUNING_SEED = 0
FINAL_SEEDS = (3, 4, 5)  # not used by any earlier run of the experiment (those trained seeds 0-2)
SELECTION_SEEDS = tuple(range(920, 928))
DEMANDS = ("medium", "high")


def atomic_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def scalars(run: Path, name: str) -> list[tuple[float, float]]:
    f = run / "scalars" / f"{name}.csv"
    return [tuple(map(float, r.split(","))) for r in f.read_text().split()] if f.is_file() else []


def latest_frames(run: Path) -> int:
    folder = run / "checkpoints"
    steps = (
        [Checkpoint.manifest(p)["metadata"]["counters"]["frames"] for p in folder.iterdir()] if folder.is_dir() else []
    )
    return max(steps, default=0)


def train(run: Path, overrides: list[str], seed: int, budget: int) -> None:
    """Train (or resume) ``run`` to ``budget`` frames; a resumed run keeps its stored config."""
    cmd = [sys.executable, "-m", "merge_rl.train"]
    if latest_frames(run):
        cmd += [f"resume={run}"]
    else:
        cmd += [*overrides, f"seed={seed}", f"collector.total_frames={budget}", f"run_dir={run}"]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def score(run: Path, seeds, demands, out: Path, extra=()) -> list[dict]:
    """The run's chosen checkpoint, sampling as the cooperative policy does, on ``seeds`` x ``demands``."""
    cmd = [
        sys.executable,
        "-m",
        "merge_rl.evaluate",
        "scenario=cooperative",
        "policies=[trained_sampled]",
        f"checkpoint={run}",
        f"seeds=[{','.join(map(str, seeds))}]",
        f"demand=[{','.join(demands)}]",
        "workers=2",
        f"out_dir={out}",
        *extra,
    ]
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True)
    chosen = next((line for line in proc.stdout.splitlines() if line.startswith("checkpoint: ")), "")
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    return [dict(r, chosen=chosen) for r in rows]


def run_one(name: str, overrides: list[str], seed: int, budget: int, a, phase: str) -> dict:
    """Train one run and, in the tuning phase, score it on the selection seeds; its result JSON."""
    result = a.out / phase / f"{name}_s{seed}.json"
    if result.is_file():
        return json.loads(result.read_text())
    run = a.runs / phase / f"{name}_s{seed}"
    overrides = [*COMMON, *overrides, *a.extra]
    t0 = time.time()
    train(run, overrides, seed, budget)
    train_s = time.time() - t0
    rows = score(run, a.selection_seeds, DEMANDS, run / "selection", a.eval_extra) if phase == "tune" else []
    wall = scalars(run, "wall_s")
    data = {
        "name": name,
        "seed": seed,
        "overrides": overrides,
        "budget": budget,
        "frames": latest_frames(run),
        "train_wall_s": wall[-1][1] if wall else train_s,
        "optimise_s_median": statistics.median(v for _, v in scalars(run, "optimise_s")[1:] or [(0, float("nan"))]),
        "collect_s_median": statistics.median(v for _, v in scalars(run, "collect_s")[1:] or [(0, float("nan"))]),
        "validation_mean_delay_s": scalars(run, "validation_mean_delay_s"),
        "run_dir": str(run),
    }
    if rows:
        data["chosen"] = rows[0]["chosen"]
        data["selection"] = {
            d: {int(r["seed"]): float(r["mean_delay_s"]) for r in rows if r["demand"] == d} for d in DEMANDS
        }
        data["selection_mean_delay_s"] = statistics.fmean(
            v for per_seed in data["selection"].values() for v in per_seed.values()
        )
    atomic_json(result, data)
    return data


def tuned(a) -> dict[str, str]:
    """Each algorithm's setting of lowest mean selection delay, among its finished tuning runs."""
    best = {}
    for algo in ALGOS:
        done = {s: a.out / "tune" / f"{algo}_{s}_s{TUNING_SEED}.json" for s in SETTINGS}
        scores = {s: json.loads(p.read_text())["selection_mean_delay_s"] for s, p in done.items() if p.is_file()}
        if len(scores) == len(SETTINGS):
            best[algo] = min(scores, key=scores.get)
    return best


def table(a) -> str:
    lines = [
        "| algo | setting | overrides | selection delay [s], medium / high / mean | chosen checkpoint | minutes | optimise / collect s per iteration |",
        "|---|---|---|---|---|---|---|",
    ]
    best = tuned(a)
    for setting in SETTINGS:
        for algo in ALGOS:
            p = a.out / "tune" / f"{algo}_{setting}_s{TUNING_SEED}.json"
            if not p.is_file():
                continue
            r = json.loads(p.read_text())
            sel = {d: statistics.fmean(r["selection"][d].values()) for d in DEMANDS}
            mark = " (tuned)" if best.get(algo) == setting else ""
            lines.append(
                f"| {algo} | {setting}{mark} | {' '.join(SETTINGS[setting]) or '(the recipe)'} | "
                f"{sel['medium']:.1f} / {sel['high']:.1f} / {r['selection_mean_delay_s']:.1f} | "
                f"{r['chosen'].split(' chosen, ')[-1].split(':')[0] if r.get('chosen') else ''} | "
                f"{r['train_wall_s'] / 60:.0f} | {r['optimise_s_median']:.2f} / {r['collect_s_median']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("phase", choices=["tune", "final", "table"])
    p.add_argument("--budget", type=int, default=None, help="frames per run (tune: 102400, final: 401408)")
    p.add_argument("--only", nargs="*", default=None, help="algorithms (or the ablation) to run")
    p.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS), help="settings to tune")
    p.add_argument("--selection-seeds", nargs="*", type=int, default=list(SELECTION_SEEDS))
    p.add_argument("--extra", nargs="*", default=[], help="overrides after every run's own (a test's small budget)")
    p.add_argument("--eval-extra", nargs="*", default=[], help="overrides of the selection's evaluation")
    p.add_argument("--runs", type=Path, default=Path("runs/fair_comparison"))
    p.add_argument("--out", type=Path, default=Path("experiments/results/fair_comparison"))
    a = p.parse_args(argv)
    if a.phase == "tune":
        budget = a.budget or 102_400
        for setting in a.settings:  # setting-major: a stopped sweep leaves every algorithm alike
            extra = SETTINGS[setting]
            for algo, base in ALGOS.items():
                if a.only is None or algo in a.only:
                    run_one(f"{algo}_{setting}", [*base, *extra], TUNING_SEED, budget, a, "tune")
    elif a.phase == "final":
        budget, best = a.budget or 401_408, tuned(a)
        jobs = {algo: (setting, ALGOS[algo]) for algo, setting in best.items()}
        jobs |= {name: (best[base], over) for name, (base, over) in ABLATION.items() if base in best}
        for seed in FINAL_SEEDS:
            for name, (setting, base) in jobs.items():
                if a.only is None or name in a.only:
                    run_one(f"{name}_{setting}", [*base, *SETTINGS[setting]], seed, budget, a, "final")
    text = table(a)
    (a.out / "tuning.md").parent.mkdir(parents=True, exist_ok=True)
    (a.out / "tuning.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
