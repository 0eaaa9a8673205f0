"""The learners compared on equal terms: the same tuning budget, the same selection rule, fresh seeds.

    python experiments/fair_comparison.py tune  [--budget 102400] [--only ALGO ...]   # settings x algorithms, tuning seed
    python experiments/fair_comparison.py final [--budget 200000] [--tune-dir DIR]    # tuned setting x fresh seeds
    python experiments/fair_comparison.py report                                      # final runs on held-out seeds
    python experiments/fair_comparison.py table                                       # markdown from what is done
    python experiments/fair_comparison.py behaviour [--of tune|final]                 # what each run's policy does
    python experiments/fair_comparison.py time_to_quality                             # steps and minutes to lc2013's level
    python experiments/fair_comparison.py ship                                        # pretrained/cooperative(_mappo, _ippo)

Every algorithm (POCA, MAPPO, IPPO) gets the same :data:`SETTINGS` (6 settings over the learning
rate, the entropy coefficient, epochs x minibatches, value normalisation and clipping), trained
on the cooperative experiment (:data:`COMMON`) from training seed :data:`TUNING_SEED` at the
``tune`` budget (the same for all). Each run's checkpoint (``which=chosen``: the latest unless an
earlier one is better by a paired interval) is scored on the selection seeds
:data:`SELECTION_SEEDS` at medium and high demand, seeds that neither training nor the checkpoint
choice sees; an algorithm's tuned setting is the recipe unless others beat it by a paired interval
over those episodes, then the lowest mean delay among them (:func:`tuned`; the same rule for every
algorithm). ``final`` trains the tuned setting of each algorithm, and POCA's
with ``algo.advantage=group_value`` (POCA without its counterfactual baseline), on the fresh seeds
:data:`FINAL_SEEDS` at the full budget (:data:`FINAL_BUDGET`, the cooperative experiment's own); scoring them on the held-out seeds 1000-1009 is
``report``: each final run's chosen checkpoint on the held-out seeds 1000-1009 at medium and high,
at equal samples (the full budget) and at equal wall-clock (each seed's checkpoint at the shortest
of that seed's runs' wall-clock: final runs keep every checkpoint), lc2013 and the tuned zipper on
the same seeds; per algorithm the mean delay with its 95% interval, paired against lc2013 and
against POCA (per held-out seed, the algorithm's mean over its training seeds), and across seeds
rliable's interquartile mean and probability of improvement of the normalised score (lc2013's
delay over the run's, per demand level) (:func:`merge_rl.stats.across_seeds`).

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

from merge_rl.analysis.probes import behaviour_row
from merge_rl.analysis.probes import behaviour_table as _behaviour_table
from merge_rl.analysis.runs import checkpoint_frames, checkpoints, latest_frames, phase_median, scalar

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
TUNING_BUDGET = 102_400
#: the cooperative experiment's budget (conf/experiment/cooperative.yaml: 200,704 steps, 98 iterations),
#: twice the tuning budget, the same for every algorithm (POCA's tuned setting reached the rules'
#: level within the tuning budget; 12 runs at the 401,408 steps of the earlier comparison would
#: take ~6 hours of the 2-core machine, these ~3)
FINAL_BUDGET = 200_000
FINAL_SEEDS = (3, 4, 5)  # not used by any earlier run of the experiment (those trained seeds 0-2)
SELECTION_SEEDS = tuple(range(920, 928))
HELDOUT_SEEDS = tuple(range(1000, 1010))
DEMANDS = ("medium", "high")
#: the rules on the held-out seeds: SUMO's own and the zipper tuned on seeds 2000-2009 (docs/results/cooperative.md)
RULES = {"lc2013": [], "zipper": ["rules.zipper_m=150"]}
#: final runs keep every checkpoint (every 5 iterations): the equal-wall-clock comparison reads an earlier one
FINAL_EXTRA = ["logger.keep_checkpoints=200"]
#: time to quality: checkpoints within this share of the run's best validation delay are candidates
TTQ_MARGIN = 0.15


def atomic_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def train(run: Path, overrides: list[str], seed: int, budget: int) -> None:
    """Train (or resume) ``run`` to ``budget`` frames; a resumed run keeps its stored config."""
    cmd = [sys.executable, "-m", "merge_rl.train"]
    if latest_frames(run):
        cmd += [f"resume={run}"]
    else:
        cmd += [*overrides, f"seed={seed}", f"collector.total_frames={budget}", f"run_dir={run}"]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def score(run: Path | None, seeds, demands, out: Path, extra=(), policies=("trained_sampled",)) -> list[dict]:
    """The run's chosen checkpoint (or the checkpoint ``run``), sampling as the cooperative policy
    does, on ``seeds`` x ``demands``; ``policies`` may name rules instead (``run`` unused then)."""
    cmd = [
        sys.executable,
        "-m",
        "merge_rl.evaluate",
        "scenario=cooperative",
        f"policies=[{','.join(policies)}]",
        *([f"checkpoint={run}"] if run is not None else []),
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
    wall = scalar(run, "wall_s")
    data = {
        "name": name,
        "seed": seed,
        "overrides": overrides,
        "budget": budget,
        "frames": latest_frames(run),
        "train_wall_s": wall[-1][1] if wall else train_s,
        "optimise_s_median": phase_median(run, "optimise_s"),
        "collect_s_median": phase_median(run, "collect_s"),
        "validation_mean_delay_s": scalar(run, "validation_mean_delay_s"),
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
    """Each algorithm's setting, once all of ``a.settings`` are tuned: the recipe (the first
    setting), unless others beat it by a paired 95% t-interval of the selection episodes' delays
    (per seed and demand level) that lies below zero; then the lowest mean among those. A setting
    is not chosen by a difference within the selection's noise; the rule is the same for all."""
    from merge_rl.stats import mean_ci95

    best = {}
    for algo in ALGOS:
        done = {s: (a.tune_dir or a.out) / "tune" / f"{algo}_{s}_s{TUNING_SEED}.json" for s in a.settings}
        runs = {s: json.loads(p.read_text()) for s, p in done.items() if p.is_file()}
        if len(runs) < len(a.settings):
            continue
        episodes = {
            s: [r["selection"][d][k] for d in DEMANDS for k in sorted(r["selection"][d])] for s, r in runs.items()
        }
        reference = a.settings[0]
        better = []
        for s in a.settings[1:]:
            diff, half = mean_ci95(x - y for x, y in zip(episodes[s], episodes[reference]))
            if half == half and diff + half < 0:
                better.append(s)
        best[algo] = min(better, key=lambda s: runs[s]["selection_mean_delay_s"]) if better else reference
    return best


def selection_rules(a) -> dict[str, dict[str, float]]:
    """lc2013 and the tuned zipper on the selection seeds (mean delay per demand level), cached."""
    cache = a.out / "selection_rules.json"
    if not cache.is_file():
        data = {}
        for rule, over in RULES.items():
            rows = score(
                None, a.selection_seeds, DEMANDS, a.runs / "selection_rules" / rule, [*a.eval_extra, *over], (rule,)
            )
            data[rule] = {
                d: statistics.fmean(float(r["mean_delay_s"]) for r in rows if r["demand"] == d) for d in DEMANDS
            }
        atomic_json(cache, data)
    return json.loads(cache.read_text())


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
    rules = (
        json.loads((a.out / "selection_rules.json").read_text()) if (a.out / "selection_rules.json").is_file() else {}
    )
    for rule, by in rules.items():
        mean = statistics.fmean(by.values())
        lines.append(
            f"| {rule} (rule) | | {' '.join(RULES[rule])} | {by['medium']:.1f} / {by['high']:.1f} / {mean:.1f} | | | |"
        )
    return "\n".join(lines) + "\n"


def checkpoint_at(run: Path, wall_s: float) -> Path:
    """The checkpoint the run would have handed out had it stopped after ``wall_s`` seconds of its
    training: the same choice as at its end (:func:`~merge_rl.training.checkpoints.choose_checkpoint`)
    among the checkpoints written by then (its first if none)."""
    from merge_rl.training.checkpoints import choose_checkpoint

    wall = scalar(run, "wall_s")
    frames = max((int(step) for step, w in wall if w <= wall_s), default=0)
    return choose_checkpoint(run / "checkpoints", up_to=frames)[0]


def heldout(a) -> dict:
    """Held-out rows of every final run at equal samples and equal wall-clock, and the rules'; cached."""
    cache = a.out / "heldout.json"
    data = json.loads(cache.read_text()) if cache.is_file() else {"runs": {}, "rules": None}
    finals = {p.stem: json.loads(p.read_text()) for p in sorted((a.out / "final").glob("*.json"))}
    by_seed: dict[int, list[dict]] = {}
    for r in finals.values():
        by_seed.setdefault(r["seed"], []).append(r)
    for key, r in finals.items():
        run, entry = Path(r["run_dir"]), data["runs"].get(key)
        if not (run / "checkpoints").is_dir():  # run folders do not outlive the machine: its cached rows stand
            if entry is None or "wall_clock" not in entry:
                raise SystemExit(f"{key}: its run folder {run} is gone and its held-out rows were not scored")
            continue
        if entry is None:
            entry = {"samples": score(run, a.heldout_seeds, DEMANDS, run / "heldout", a.eval_extra)}
            data["runs"][key] = entry
            atomic_json(cache, data)
        # the seed's shortest run so far: a run of the seed that lands later can move the checkpoint
        shortest = min(x["train_wall_s"] for x in by_seed[r["seed"]])
        equal_time = checkpoint_at(run, shortest)
        if entry.get("wall_clock_checkpoint") != str(equal_time):
            entry["wall_clock"] = score(equal_time, a.heldout_seeds, DEMANDS, run / "heldout_equal_time", a.eval_extra)
            entry["wall_clock_frames"] = checkpoint_frames(equal_time)
            entry["wall_clock_checkpoint"] = str(equal_time)
            atomic_json(cache, data)
    data["rules"] = heldout_rules(a)
    return {"finals": finals, **data}


def heldout_rules(a) -> list[dict]:
    """The rules' rows on the held-out seeds (:data:`RULES`), cached in ``heldout.json``."""
    cache = a.out / "heldout.json"
    data = json.loads(cache.read_text()) if cache.is_file() else {"runs": {}, "rules": None}
    if data["rules"] is None:
        rows = []
        for rule, over in RULES.items():
            out = a.runs / "rules" / rule
            rows += score(None, a.heldout_seeds, DEMANDS, out, [*a.eval_extra, *over], policies=(rule,))
        data["rules"] = rows
        atomic_json(cache, data)
    return data["rules"]


def at_level(rows: list[dict], rules: list[dict], rule: str = "lc2013") -> tuple[bool, float, float]:
    """Whether ``rows`` (a policy on the held-out seeds x demand levels) are at ``rule``'s level: the
    paired 95% interval of the delay minus the rule's reaches zero or below; the mean and half width."""
    from merge_rl.stats import mean_ci95

    ref = {(r["demand"], int(r["seed"])): float(r["mean_delay_s"]) for r in rules if r["policy"] == rule}
    d, h = mean_ci95(float(r["mean_delay_s"]) - ref[(r["demand"], int(r["seed"]))] for r in rows)
    return bool(h == h and d - h <= 0), d, h


def algorithm_of(name: str) -> str:
    """The algorithm (or ablation) of a run named ``<algorithm>_<setting>``: the longest that fits."""
    return max((k for k in [*ALGOS, *ABLATION] if name.startswith(f"{k}_")), key=len, default=name)


def time_to_quality(a) -> str:
    """Per final run: the first checkpoint, in training order, at lc2013's level on the held-out
    seeds (:func:`at_level`), its steps and its training wall-clock. Candidates are the checkpoints
    whose validation delay is within :data:`TTQ_MARGIN` of the run's best (a checkpoint further off
    is not scored: it can only make the time shorter, so the figure errs late), at most
    ``--ttq-max`` of them, scored in order until one is at the level; cached in ``time_to_quality.json``."""
    rules = heldout_rules(a)
    cache = a.out / "time_to_quality.json"
    done = json.loads(cache.read_text()) if cache.is_file() else {}
    for path in sorted((a.out / "final").glob("*.json")):
        r = json.loads(path.read_text())
        if a.only is not None and algorithm_of(path.stem.rsplit("_s", 1)[0]) not in a.only:
            continue
        run, entry = Path(r["run_dir"]), done.setdefault(path.stem, {"scored": {}})
        if "frames" in entry:
            continue
        validation = dict(scalar(run, "validation_mean_delay_s"))
        wall = dict(scalar(run, "wall_s"))
        ckpts = checkpoints(run)
        best = min(validation.values())
        candidates = [(f, p) for f, p in ckpts if validation.get(f, float("inf")) <= best * (1 + TTQ_MARGIN)]
        entry.update(frames=None, wall_s=None, candidates=len(candidates))
        for frames, ckpt in candidates[: a.ttq_max]:
            key = str(frames)
            if key not in entry["scored"]:
                rows = score(ckpt, a.heldout_seeds, DEMANDS, run / "time_to_quality" / key, a.eval_extra)
                ok, d, h = at_level(rows, rules)
                entry["scored"][key] = {"at_level": ok, "paired_s": d, "half_s": h}
                atomic_json(cache, done)
            if entry["scored"][key]["at_level"]:
                entry.update(frames=frames, wall_s=wall.get(frames))
                break
        atomic_json(cache, done)
    lines = [
        "| run | first checkpoint at lc2013's level [steps] | training minutes to it | paired vs lc2013 [s] (95% CI) | checkpoints scored / candidates |",
        "|---|---|---|---|---|",
    ]
    for name, e in done.items():
        hit = e["scored"].get(str(e["frames"])) if e.get("frames") is not None else None
        if hit:
            d, h = hit["paired_s"], hit["half_s"]
            minutes = f"{e['wall_s'] / 60:.1f}" if e.get("wall_s") is not None else ""
            cells = [f"{e['frames']:,}", minutes, f"{d:+.1f} ({d - h:+.1f}, {d + h:+.1f})"]
        else:
            cells = ["not among the candidates", "", ""]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {len(e['scored'])} / {e['candidates']} |")
    return "\n".join(lines) + "\n"


def tuning_budget(a) -> list[str]:
    """Markdown rows: per algorithm the settings tried on the tuning seed, their steps and training
    minutes in all, and the setting :func:`tuned` chose (none where no tuning result is present)."""
    settings = getattr(a, "settings", list(SETTINGS))
    best = tuned(argparse.Namespace(**{**vars(a), "settings": settings}))
    rows = []
    for algo in ALGOS:
        paths = [a.out / "tune" / f"{algo}_{s}_s{TUNING_SEED}.json" for s in settings]
        runs = [json.loads(p.read_text()) for p in paths if p.is_file()]
        if runs:
            minutes = sum(r["train_wall_s"] for r in runs) / 60
            frames = sum(r["frames"] for r in runs)
            rows.append(f"| {algo} | {len(runs)} | {frames:,} | {minutes:.0f} | {best.get(algo, '(not all tuned)')} |")
    if not rows:
        return []
    head = "| algorithm | settings tried | tuning steps in all | training minutes in all | tuned setting |"
    return ["### tuning budget", "", head, "|---|---|---|---|---|", *rows, ""]


def report(a) -> str:
    """The comparison table (module docstring) from :func:`heldout`'s rows."""
    from merge_rl.stats import across_seeds, mean_ci95

    data = heldout(a)
    rules = {(r["policy"], r["demand"], int(r["seed"])): float(r["mean_delay_s"]) for r in data["rules"]}
    algos: dict[str, list[str]] = {}
    for key, r in data["finals"].items():
        algos.setdefault(key.rsplit("_s", 1)[0], []).append(key)

    def per_seed(keys, budget, demand) -> dict[int, float]:
        """Per held-out seed, the mean over the algorithm's training seeds."""
        rows = [x for k in keys for x in data["runs"][k][budget] if x["demand"] == demand]
        seeds = sorted({int(x["seed"]) for x in rows})
        return {s: statistics.fmean(float(x["mean_delay_s"]) for x in rows if int(x["seed"]) == s) for s in seeds}

    def paired(ours: dict, ref: dict) -> str:
        d, h = mean_ci95(ours[s] - ref[s] for s in ours)
        return f"{d:+.1f} ({d - h:+.1f}, {d + h:+.1f})"

    poca = next((k for k in algos if k.startswith("poca_") and not k.startswith("poca_group_value")), None)
    lines = tuning_budget(a)
    for budget, title in (("samples", "equal samples"), ("wall_clock", "equal wall-clock")):
        lines += [
            f"### {title}",
            "",
            "| algorithm (tuned setting) | runs | "
            + " | ".join(f"{d} [s] (95% CI) | {d} vs lc2013 | {d} vs POCA" for d in DEMANDS)
            + " | samples | minutes |",
            "|---|---|" + "---|---|---|" * len(DEMANDS) + "---|---|",
        ]
        scores = {}
        for algo, keys in algos.items():
            cells = [algo, str(len(keys))]
            for d in DEMANDS:
                ours = per_seed(keys, budget, d)
                m, h = mean_ci95(ours.values())
                lc = {s: rules[("lc2013", d, s)] for s in ours}
                cells += [f"{m:.1f} ({m - h:.1f}, {m + h:.1f})", paired(ours, lc)]
                cells.append(paired(ours, per_seed(algos[poca], budget, d)) if poca and algo != poca else "")
            frames = [
                data["runs"][k]["wall_clock_frames"] if budget == "wall_clock" else data["finals"][k]["frames"]
                for k in keys
            ]
            minutes = [data["finals"][k]["train_wall_s"] / 60 for k in keys]
            cells += [f"{statistics.fmean(frames):,.0f}", f"{statistics.fmean(minutes):.0f}"]
            lines.append("| " + " | ".join(cells) + " |")
            scores[algo] = [
                [
                    statistics.fmean(rules[("lc2013", d, int(x["seed"]))] / float(x["mean_delay_s"]) for x in rows)
                    for d in DEMANDS
                    for rows in [[x for x in data["runs"][k][budget] if x["demand"] == d]]
                ]
                for k in keys
            ]
        pairs = [(k, poca) for k in algos if poca and k != poca]
        stats = across_seeds(scores, pairs, reps=a.reps)
        lines += [
            "",
            "| algorithm | IQM of lc2013 delay / delay (95% CI) | P(improvement over POCA) (95% CI) |",
            "|---|---|---|",
        ]
        for algo in algos:
            iqm = stats["iqm"][algo]
            imp = stats["improvement"].get(f"{algo} > {poca}")
            lines.append(
                f"| {algo} | {iqm[0]:.3f} ({iqm[1]:.3f}, {iqm[2]:.3f}) | "
                + (f"{imp[0]:.2f} ({imp[1]:.2f}, {imp[2]:.2f}) |" if imp else "|")
            )
        lines.append("")
    return "\n".join(lines)


#: the shipped policies (``pretrained/<name>``): per algorithm its final run with the lowest delay
#: on the selection seeds, which neither training, the checkpoint choice nor the held-out report sees
SHIPPED = {"poca": "cooperative", "mappo": "cooperative_mappo", "ippo": "cooperative_ippo"}


def ship(a) -> str:
    """Each final run of a :data:`SHIPPED` algorithm, its chosen checkpoint scored on the selection
    seeds at medium and high (cached in ``ship.json``); the lowest mean delay per algorithm is
    exported to ``a.pretrained / name`` (:func:`merge_rl.training.policy.export_policy`, replacing
    what is there). A markdown table of the choice."""
    import shutil

    from merge_rl.training.checkpoints import resolve_checkpoint
    from merge_rl.training.policy import export_policy

    cache = a.out / "ship.json"
    scored = json.loads(cache.read_text()) if cache.is_file() else {}
    lines = [
        "| shipped as | algorithm | from run | checkpoint [steps] | selection delay [s], medium / high / mean |",
        "|---|---|---|---|---|",
    ]
    for algo, name in SHIPPED.items():
        runs = {}
        for path in sorted((a.out / "final").glob(f"{algo}_*.json")):
            if any(path.stem.startswith(f"{ablation}_") for ablation in ABLATION):
                continue
            r = json.loads(path.read_text())
            if path.stem not in scored:  # scored while its run folder exists: run folders do not outlive the machine
                ckpt = resolve_checkpoint(r["run_dir"], "chosen")
                rows = score(ckpt, a.selection_seeds, DEMANDS, Path(r["run_dir"]) / "ship", a.eval_extra)
                scored[path.stem] = {
                    "checkpoint": str(ckpt),
                    "frames": checkpoint_frames(ckpt),
                    **{
                        d: statistics.fmean(float(x["mean_delay_s"]) for x in rows if x["demand"] == d) for d in DEMANDS
                    },
                }
                atomic_json(cache, scored)
            runs[path.stem] = scored[path.stem]
        if not runs:
            continue
        best = min(runs, key=lambda k: statistics.fmean(runs[k][d] for d in DEMANDS))
        dst, shipped = a.pretrained / name, scored.setdefault("shipped", {})
        if shipped.get(name) != best or not dst.exists():  # a run folder may be gone once its policy is shipped
            if dst.exists():
                shutil.rmtree(dst)
            export_policy(runs[best]["checkpoint"], dst)
            shipped[name] = best
            atomic_json(cache, scored)
        by = runs[best]
        lines.append(
            f"| pretrained/{name} | {algo} | {best} | {by['frames']:,} | "
            f"{by['medium']:.1f} / {by['high']:.1f} / {statistics.fmean(by[d] for d in DEMANDS):.1f} |"
        )
    return "\n".join(lines) + "\n"


#: what each run's policy does, beside its score: P(merge request) on a lane that must merge, per
#: distance band to its merge point (:data:`~merge_rl.analysis.probes.BEHAVIOUR_BANDS_M`), and P(ease
#: off) per lane (:func:`merge_rl.analysis.probes.behaviour_row`, cooperative_behaviour.py's probe)
BEHAVIOUR_SEEDS = (1000, 1001, 1002)


def behaviour(a, phase: str) -> str:
    """:func:`~merge_rl.analysis.probes.behaviour_row` of every ``phase`` run's chosen checkpoint (its
    own sampled rollouts at high demand on :data:`BEHAVIOUR_SEEDS`), cached in
    ``behaviour_<phase>.json``; a markdown table."""
    import dataclasses

    import torch

    from merge_rl.analysis.probes import cooperative, probe
    from merge_rl.envs import MergeEnv
    from merge_rl.training.checkpoints import checkpoint_config, resolve_checkpoint
    from merge_rl.training.policy import load_policy

    cache = a.out / f"behaviour_{phase}.json"
    rows = json.loads(cache.read_text()) if cache.is_file() else {}
    torch.set_num_threads(1)
    for path in sorted((a.out / phase).glob("*.json")):
        if path.stem in rows:
            continue
        ckpt = resolve_checkpoint(json.loads(path.read_text())["run_dir"], "chosen")
        env = MergeEnv(dataclasses.replace(checkpoint_config(ckpt).env, demand="high", merge_hold_share=0.0))
        try:
            rows[path.stem] = behaviour_row(cooperative(probe(load_policy(ckpt, greedy=False), env, BEHAVIOUR_SEEDS)))
        finally:
            env.close()
        atomic_json(cache, rows)
    return behaviour_table(rows)


def behaviour_table(rows: dict) -> str:
    """Markdown of the behaviour rows on :data:`BEHAVIOUR_SEEDS`; a band where no AV of a run was left
    reads "none there"."""
    return _behaviour_table(rows, BEHAVIOUR_SEEDS)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    phases = ["tune", "final", "report", "rules", "table", "behaviour", "time_to_quality", "ship"]
    p.add_argument("phase", choices=phases)
    p.add_argument("--of", default="final", choices=["tune", "final"], help="behaviour: of the tuning or final runs")
    p.add_argument("--budget", type=int, default=None, help="frames per run (tune: 102400, final: 200000)")
    p.add_argument("--only", nargs="*", default=None, help="algorithms (or the ablation) to run or time")
    p.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS), help="settings to tune")
    p.add_argument("--selection-seeds", nargs="*", type=int, default=list(SELECTION_SEEDS))
    p.add_argument("--final-seeds", nargs="*", type=int, default=list(FINAL_SEEDS))
    p.add_argument("--heldout-seeds", nargs="*", type=int, default=list(HELDOUT_SEEDS))
    p.add_argument("--ttq-max", type=int, default=6, help="time_to_quality: candidate checkpoints scored per run")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples of the across-seed statistics")
    p.add_argument("--extra", nargs="*", default=[], help="overrides after every run's own (a test's small budget)")
    p.add_argument("--eval-extra", nargs="*", default=[], help="overrides of the selection's evaluation")
    p.add_argument(
        "--tune-dir", type=Path, default=None, help="final: take each algorithm's tuned setting from this --out"
    )
    p.add_argument("--runs", type=Path, default=Path("runs/fair_comparison"))
    p.add_argument("--out", type=Path, default=Path("experiments/results/fair_comparison"))
    p.add_argument("--pretrained", type=Path, default=Path("pretrained"), help="ship: where the policies go")
    a = p.parse_args(argv)
    if a.phase == "tune":
        budget = a.budget or TUNING_BUDGET
        for setting in a.settings:  # setting-major: a stopped sweep leaves every algorithm alike
            extra = SETTINGS[setting]
            for algo, base in ALGOS.items():
                if a.only is None or algo in a.only:
                    run_one(f"{algo}_{setting}", [*base, *extra], TUNING_SEED, budget, a, "tune")
    elif a.phase == "final":
        budget, best = a.budget or FINAL_BUDGET, tuned(a)
        jobs = {algo: (setting, ALGOS[algo]) for algo, setting in best.items()}
        jobs |= {name: (best[base], over) for name, (base, over) in ABLATION.items() if base in best}
        for seed in a.final_seeds:
            for name, (setting, base) in jobs.items():
                if a.only is None or name in a.only:
                    run_one(f"{name}_{setting}", [*base, *SETTINGS[setting], *FINAL_EXTRA], seed, budget, a, "final")
    if a.phase == "rules":
        selection_rules(a)
    if a.phase == "behaviour":
        text = behaviour(a, a.of)
        (a.out / f"behaviour_{a.of}.md").write_text(text)
        print(text)
        return
    if a.phase == "ship":
        text = ship(a)
        (a.out / "ship.md").write_text(text)
        print(text)
        return
    if a.phase == "time_to_quality":
        text = time_to_quality(a)
        (a.out / "time_to_quality.md").write_text(text)
        print(text)
        return
    if a.phase == "report":
        text = report(a)
        (a.out / "comparison.md").write_text(text)
        print(text)
        return
    text = table(a)
    (a.out / "tuning.md").parent.mkdir(parents=True, exist_ok=True)
    (a.out / "tuning.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
