"""Rule sweep: tune the parameterised rule baselines of ``scenario=cooperative`` on a small grid.

    python experiments/rule_sweep.py [--seeds 2000 ... 2009] [--demand medium high]
                                     [--av-share 0.6] [--rules zipper gap_acceptance courtesy]
                                     [--zipper-m 25 50 ...] [--gap-headway-s ...] [--courtesy-gap-m ...]
                                     [--courtesy-distance-m ...] [--overrides env.episode_s=60 ...]
                                     [--out experiments/results]

Each rule with a parameter (``zipper``: ``rules.zipper_m``; ``gap_acceptance``:
``rules.gap_headway_s``; ``courtesy``: ``rules.courtesy_gap_m`` x ``rules.courtesy_distance_m``)
is scored at every point of its grid on TUNING seeds (2000-2009 by default: disjoint from the
evaluation seeds 1000-1009 and from training's small seeds), at the two busiest demand levels
(medium 1.0x and high 1.2x the merge capacity) and the scenario's AV share (0.6), one episode per
(setting, level, seed), through the evaluation's own jobs (:func:`merge_rl.evaluation.evaluate.make_jobs`
/ :func:`~merge_rl.evaluation.evaluate.run_job`, in this process: the same env, policies and metrics
as ``python -m merge_rl.evaluate``, without its files).

Criterion: ``mean_delay_s`` (time loss + insertion delay per vehicle due by the horizon) averaged
over the tuning seeds and the demand levels, equal weight per level; lower is better. Its interval is
the 95% t-interval over seeds of the per-seed level average; "best - default" is the paired difference
(same seeds; :func:`merge_rl.stats.paired_comparison`) to the setting of ``RuleConfig``'s
defaults, when that setting is on the grid (it is on the default grids). Collisions, teleports and
throughput are reported, not optimised.

Writes ``<out>/rule_sweep.json`` and ``<out>/rule_sweep.md`` (one table per rule: setting -> mean
delay and throughput per level, the criterion, collisions and teleports; then the best setting)
and prints the tables. CI runs the plumbing on a tiny budget (``tests/test_benchmarks.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import statistics
import time
from pathlib import Path

from merge_rl.analysis.rules import GRIDS  # rule -> parameter -> values
from merge_rl.config import RuleConfig
from merge_rl.evaluation.evaluate import compose_eval, make_jobs, run_job
from merge_rl.stats import mean_ci95, paired_comparison

SCENARIO = "cooperative"
LEVEL_KEYS = ("mean_delay_s", "throughput_vph", "merge_success_rate")  # means over seeds, per level
COUNT_KEYS = ("collisions", "teleports", "emergency_brakes")  # sums over seeds, per level
CRITERION = (
    "mean_delay_s averaged over the tuning seeds and the demand levels (equal weight per level); lower is better"
)


def score(rule: str, params: dict[str, float], seeds: list[int], demand: list[str], base: list[str]) -> dict:
    """One grid point: every (level, seed) episode of ``rule`` with ``params``, summarised."""
    cfg = compose_eval(
        [
            *base,
            f"policies=[{rule}]",
            f"seeds=[{','.join(map(str, seeds))}]",
            f"demand=[{','.join(demand)}]",
            *(f"rules.{k}={v}" for k, v in params.items()),
        ]
    )
    rows = []
    for job in make_jobs(cfg):
        rows += run_job(dataclasses.replace(job, record=False))[0]
    levels = {}
    for level in demand:
        rs = [r for r in rows if r["demand"] == level]
        delay, half = mean_ci95(r["mean_delay_s"] for r in rs)
        levels[level] = {
            "n": len(rs),
            **{k: statistics.fmean(r[k] for r in rs) for k in LEVEL_KEYS},
            "mean_delay_s_ci95": half,
            **{k: sum(r[k] for r in rs) for k in COUNT_KEYS},
        }
    per_seed = {s: statistics.fmean(r["mean_delay_s"] for r in rows if r["seed"] == s) for s in seeds}
    criterion, half = mean_ci95(per_seed.values())
    return {
        "params": params,
        "criterion_delay_s": criterion,
        "criterion_ci95": half,
        "levels": levels,
        "per_seed_delay_s": {str(s): v for s, v in per_seed.items()},
    }


def sweep_rule(rule: str, grid: dict[str, list[float]], seeds: list[int], demand: list[str], base: list[str]) -> dict:
    names = list(grid)
    default = {k: float(getattr(RuleConfig(), k)) for k in names}
    settings = []
    for values in itertools.product(*(grid[k] for k in names)):
        params = dict(zip(names, map(float, values)))
        settings.append(score(rule, params, seeds, demand, base))
        s = settings[-1]
        print(
            f"  {rule} {_params(params)}: {s['criterion_delay_s']:.2f} s  ("
            + ", ".join(
                f"{lv} {v['mean_delay_s']:.1f} s / {v['throughput_vph']:.0f} veh/h" for lv, v in s["levels"].items()
            )
            + ")",
            flush=True,
        )
    best = min(settings, key=lambda s: s["criterion_delay_s"])
    ref = next((s for s in settings if s["params"] == default), None)
    result = {
        "params": names,
        "grid": {k: [float(v) for v in grid[k]] for k in names},
        "default": default,
        "settings": settings,
        "best": {
            "params": best["params"],
            "criterion_delay_s": best["criterion_delay_s"],
            "criterion_ci95": best["criterion_ci95"],
            "differs_from_default": best["params"] != default,
            "overrides": [f"rules.{k}={_num(v)}" for k, v in best["params"].items()],
        },
        "default_criterion_delay_s": None if ref is None else ref["criterion_delay_s"],
    }
    if ref is not None:  # paired over seeds: the same demand draws for both settings
        rows = [
            {"policy": name, "seed": seed, "delay_s": v}
            for name, setting in (("best", best), ("default", ref))
            for seed, v in setting["per_seed_delay_s"].items()
        ]
        c = paired_comparison(rows, "best", metric="delay_s", reference="default")
        result["best"]["minus_default_s"], result["best"]["minus_default_ci95"] = c["diff_mean"], c["diff_half"]
    return result


def _finite(x):
    """NaN (a half width over one seed) as null: strict JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and x != x else x


def _num(v: float) -> str:
    return f"{v:g}"


def _params(params: dict[str, float]) -> str:
    return ", ".join(f"{k}={_num(v)}" for k, v in params.items())


def _pm(mean: float, half: float, digits: int = 1) -> str:
    return f"{mean:.{digits}f}" if half != half else f"{mean:.{digits}f} ± {half:.{digits}f}"  # NaN: one seed


def rule_markdown(rule: str, r: dict, demand: list[str]) -> str:
    head = [
        *r["params"],
        *(f"delay {lv} [s]" for lv in demand),
        "criterion [s]",
        *(f"throughput {lv} [veh/h]" for lv in demand),
        "collisions",
        "teleports",
    ]
    lines = [f"### {rule}", "", "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for s in r["settings"]:
        mark = " (best)" if s["params"] == r["best"]["params"] else ""
        mark += " (default)" if s["params"] == r["default"] else ""
        cells = [*(_num(s["params"][k]) for k in r["params"])]
        cells[-1] += mark
        cells += [_pm(s["levels"][lv]["mean_delay_s"], s["levels"][lv]["mean_delay_s_ci95"]) for lv in demand]
        cells += [_pm(s["criterion_delay_s"], s["criterion_ci95"], 2)]
        cells += [f"{s['levels'][lv]['throughput_vph']:.0f}" for lv in demand]
        cells += [f"{sum(s['levels'][lv][k] for lv in demand):.0f}" for k in ("collisions", "teleports")]
        lines.append("| " + " | ".join(cells) + " |")
    b = r["best"]
    line = f"\n\nbest: {_params(b['params'])}: {_pm(b['criterion_delay_s'], b['criterion_ci95'], 2)} s"
    if r["default_criterion_delay_s"] is not None:
        line += (
            f"; default {_params(r['default'])}: {r['default_criterion_delay_s']:.2f} s; best - default = "
            f"{_pm(b['minus_default_s'], b['minus_default_ci95'], 2)} s (paired over seeds)"
        )
    else:
        line += f"; default {_params(r['default'])} is not on the grid"
    return "\n".join(lines) + line + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(2000, 2010)), help="tuning seeds")
    p.add_argument(
        "--demand", nargs="+", default=["medium", "high"], help="demand levels (keys of env.demand_levels_vph)"
    )
    p.add_argument("--av-share", type=float, default=None, help="env.av_share (default: the scenario's)")
    p.add_argument("--rules", nargs="+", default=list(GRIDS), choices=list(GRIDS), help="rules to sweep")
    for rule, grid in GRIDS.items():
        for name, values in grid.items():
            p.add_argument(
                f"--{name.replace('_', '-')}",
                type=float,
                nargs="+",
                default=values,
                dest=name,
                help=f"grid of rules.{name} ({rule}); default {' '.join(map(_num, values))}",
            )
    p.add_argument("--overrides", nargs="*", default=[], help="further evaluation overrides, e.g. env.episode_s=60")
    p.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).resolve().parent / "results",
        help="folder for rule_sweep.json and rule_sweep.md",
    )
    a = p.parse_args(argv)

    base = [f"scenario={SCENARIO}", *([f"env.av_share={a.av_share}"] if a.av_share is not None else []), *a.overrides]
    env = compose_eval(base).env
    load_start = os.getloadavg()[0]
    print(
        f"scenario={SCENARIO}, av_share {env.av_share:g}, demand {a.demand}, tuning seeds {a.seeds}, "
        f"{env.episode_s:g} s episodes; criterion: {CRITERION}; load1={load_start:.2f}",
        flush=True,
    )
    wall0 = time.perf_counter()
    rules = {}
    for rule in a.rules:
        grid = {name: getattr(a, name) for name in GRIDS[rule]}
        rules[rule] = sweep_rule(rule, grid, a.seeds, a.demand, base)
    wall = time.perf_counter() - wall0

    config = dict(
        scenario=SCENARIO,
        seeds=a.seeds,
        demand=a.demand,
        demand_levels_vph={lv: env.demand_levels_vph[lv] for lv in a.demand},
        av_share=env.av_share,
        episode_s=env.episode_s,
        episodes_per_seed=1,
        overrides=base,
        criterion=CRITERION,
    )
    best_overrides = [o for r in rules.values() for o in r["best"]["overrides"]]
    result = dict(
        config=config,
        rules=rules,
        best_overrides=best_overrides,
        wall_s=wall,
        load_average_start=load_start,
        load_average_end=os.getloadavg()[0],
    )
    levels = ", ".join(f"{lv} ({v:g} veh/h)" for lv, v in config["demand_levels_vph"].items())
    md = [
        f"## Rule sweep, scenario={SCENARIO}",
        "",
        f"Tuning seeds {a.seeds}, demand {levels}, "
        f"AV share {env.av_share:g}, {env.episode_s:g} s episodes, one per (setting, level, seed). "
        f"Criterion: {CRITERION}. Delays: mean ± 95% half width over seeds; throughput: mean; collisions and "
        f"teleports: totals over the levels and seeds. Generated by `experiments/rule_sweep.py` in {wall:.0f} s.",
        "",
    ]
    md += [rule_markdown(rule, r, a.demand) for rule, r in rules.items()]
    md += ["Tuned overrides: `" + " ".join(best_overrides) + "`", ""]
    text = "\n".join(md)
    print("\n" + text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "rule_sweep.json").write_text(json.dumps(_finite(result), indent=2, allow_nan=False) + "\n")
    (a.out / "rule_sweep.md").write_text(text)
    print(f"wrote {a.out / 'rule_sweep.json'} and {a.out / 'rule_sweep.md'}")


if __name__ == "__main__":
    main()
