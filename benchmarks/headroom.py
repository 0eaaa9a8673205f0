"""What any policy can win on a road: the queue bound, the tuned rules and an oracle, side by side.

    python benchmarks/headroom.py [--roads lane_drop on_ramp lane_drop_3] [--drivers krauss krauss_calibrated]
                                  [--av-shares 0.3 0.6] [--levels 0.9 1.0 1.1]
                                  [--tuning-seeds 2000 2001 2002] [--heldout-seeds 1000 ... 1009]
                                  [--grid coarse|full] [--tag screen] [--out benchmarks/results/headroom]
                                  [--tuned-from TAG] [--figure PATH] [--table-only]
                                  [--level-of discharge|max_flow] [--steady]

Why: a learned policy can only beat the best rule by what the road and its drivers leave to win.
Before anything is trained for a bar, each cell (road x drivers x AV share) is scored three ways at
demand levels that are multiples of that road's measured queue discharge with those drivers (the
constant-overload discharge of ``experiments/bottleneck_capacity.py``, read from
``experiments/results/drivers_calibration.json``):

- the **bound**: ``lc2013``'s delay at 0.5x the discharge (free flow, no queue: the time lost to
  the desired-speed spread, insertion and merging) plus the FIFO point queue of
  ``experiments/delay_bound.py`` (:mod:`merge_rl.analysis.bounds`) on the episodes' exact
  departures at the maximum flow before breakdown (a merge that never breaks down). The same queue
  at the measured discharge (a merge broken down throughout) is reported beside it;
- every **rule**, each tuned by its sweep's grid (``--grid full``: ``experiments/rule_sweep.py``'s
  grids, :data:`merge_rl.analysis.rules.GRIDS`, plus ``lc2013``; ``coarse``: a subset of each, for
  a screen of many cells) per level on the tuning seeds;
- the **oracle** (:class:`merge_rl.analysis.oracle.OracleMeter`, swept by
  ``experiments/oracle_metering.py``: it reads SUMO's whole state every decision and eases AVs off
  upstream while the merge area is slow; its lane changes either zipper merges plus, where the road
  has a lane to move to, the move-over courtesy, or SUMO's LC2013's, ``merging=lc2013``: metering
  on top of the ``lc2013`` rule), its grid tuned per level the same way.

Scenario ``cooperative`` (every AV acts; team delay reward) on the ``road``, ``drivers`` and
``env.av_share`` of the cell. With ``--heldout-seeds`` the tuned settings (each rule's and the
oracle's best per level) are scored again on those seeds; the best rule per level is then the one
with the lowest held-out mean delay (the choice favours the rules). Headroom = 1 - oracle / best
rule, with the paired 95% interval of oracle - best rule over the seeds (same traffic).

``--level-of max_flow`` places the levels at multiples of the maximum flow before breakdown instead
(the same measurement's; where the drop is what a policy could win, the levels around it), and
``--steady`` holds each episode's inflow constant (Poisson arrivals at the level's rate: no episode or
per-minute flow factors), as Flow's bottleneck experiments feed their road. On ``road=bottleneck``
(Flow's 4 -> 2 -> 1 lane zipper bottleneck) the inflow is spread evenly over its four lanes
(``env.right_lane_share=0.75``) and the oracle's merge areas are its junctions' (``areas``: the
last one's, before the one-lane exit, or each one's, easing off the AVs upstream of the slow one).

``--tuned-from TAG`` skips the tuning: each cell takes its levels and tuned settings from TAG's cell
(a screen on a few tuning seeds, say) and is only scored on the held-out seeds.

Each cell is written to ``<out>/<tag>/<road>__<drivers>__av<share>.json`` as soon as it is done
(a rerun skips cells already there unless ``--force``); the table of every cell of the tag
(``<out>/headroom_<tag>.md`` and ``.json``) and its figure (``--figure``) are rebuilt from those
files, so two processes may split the cells between them and ``--table-only`` joins them.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import time
from pathlib import Path

from merge_rl.analysis.bounds import episode_departures, queue_delay
from merge_rl.analysis.capacity import ROAD_MERGING_SHARE
from merge_rl.analysis.oracle import OracleMeter, episode_rows, oracle_module
from merge_rl.analysis.rules import GRIDS
from merge_rl.evaluation.evaluate import compose_eval
from merge_rl.stats import paired_comparison

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = "cooperative"
CAPACITY_FILE = ROOT / "experiments" / "results" / "drivers_calibration.json"
RULE_GRIDS = {  # the rule sweep's grids (full) and a subset of each for a screen of many cells (coarse)
    "full": {"lc2013": {}, **GRIDS},
    "coarse": {
        "lc2013": {},
        "zipper": {"zipper_m": [100, 150, 200, 300]},
        "gap_acceptance": {"gap_headway_s": [0.5, 1.0, 1.5]},
        "courtesy": {"courtesy_gap_m": [5, 10], "courtesy_distance_m": [150, 300]},
    },
}
ORACLE_GRIDS = {  # OracleMeter's parameters; move_over_m is swept only where the road has a lane to move to
    "coarse": dict(
        merging=["zipper", "lc2013"],
        zipper_m=[150],
        lanes=["both", "ending"],
        trigger_mps=[10, 14, 18],  # under lc2013 the merge area rarely drops below 15 m/s
        from_m=[100, 250],
        window_m=[150],
        hold_mps=[0],
        move_over_m=[0, 150],
        areas=["first"],
    ),
    "full": dict(
        merging=["zipper", "lc2013"],
        zipper_m=[100, 150, 200],
        lanes=["both", "ending"],
        trigger_mps=[8, 10, 12, 14, 16, 18],
        from_m=[100, 250],
        window_m=[150],
        hold_mps=[0],
        move_over_m=[0, 150],
        areas=["first"],
    ),
}
# on a road with several merge points the merge areas that trigger: the last junction's (the exit's
# one-lane merge) or each junction's own (merge_rl.analysis.oracle.OracleMeter's areas)
MULTI_MERGE_AREAS = ["last", "each"]
LEVEL_OF = {"discharge": "discharge_vph", "max_flow": "max_pre_breakdown_vph"}  # --level-of: the levels' base
STEADY = ["env.flow_episode_jitter=0", "env.flow_segment_jitter=0"]  # --steady: a constant inflow
FREE_FLOW = 0.5  # x the discharge: no queue; lc2013's delay there is the delay that is not queueing
METRICS = ("mean_delay_s", "throughput_vph", "collisions", "emergency_brakes")


def level_name(factor: float) -> str:
    """``x100`` for 1.0x the discharge: a key of ``env.demand_levels_vph`` (no dot: Hydra nests those)."""
    return f"x{round(100 * factor):03d}"


def capacities(road: str, drivers: str) -> dict[str, float]:
    """The measured queue discharge and pre-breakdown maximum [veh/h] of ``road`` with ``drivers``."""
    cells = json.loads(CAPACITY_FILE.read_text())["cells"]
    key = f"{drivers}/{road}"
    if key not in cells:
        raise SystemExit(
            f"no capacity measured for {key} in {CAPACITY_FILE.relative_to(ROOT)}; measure it first: "
            f"python experiments/bottleneck_capacity.py --drivers {drivers} --road {road}"
        )
    c = cells[key]
    return {
        "discharge_vph": c["queue_discharge_constant_overload_vph"]["mean"],
        "max_pre_breakdown_vph": c["max_pre_breakdown_vph"]["mean"],
        "drop_pct": c["drop_pct"]["mean"],
    }


def cell_overrides(
    road: str, drivers: str, av_share: float, base_vph: float, factors: list[float], steady: bool = False
) -> list[str]:
    """The evaluation overrides of a cell, its levels at ``factors`` x ``base_vph`` (and free flow)."""
    share = ROAD_MERGING_SHARE.get(road)  # the capacity's own split of the inflow
    return [
        f"scenario={SCENARIO}",
        f"road={road}",
        f"drivers={drivers}",
        f"env.av_share={av_share}",
        *([f"env.right_lane_share={share}"] if share is not None else []),
        *(STEADY if steady else []),
        *(f"+env.demand_levels_vph.{level_name(f)}={f * base_vph:.0f}" for f in sorted({FREE_FLOW, *factors})),
    ]


def settings(grid: dict[str, list]) -> list[dict]:
    out = []
    for values in itertools.product(*grid.values()):
        point = dict(zip(grid, values))
        if point.get("merging") == "lc2013":  # LC2013 makes the lane changes: the zipper and move-over are moot
            point.update(zipper_m=0, move_over_m=0)
        if point not in out:
            out.append(point)
    return out


def run(base: list[str], policy: str, params: dict, seeds: list[int], levels: list[str]) -> list[dict]:
    """Episode rows of a rule (``policy``, ``params`` its ``rules.*``) or of the oracle (``policy="oracle"``)."""
    extra = [] if policy == "oracle" else [f"rules.{k}={v}" for k, v in params.items()]
    env_of = policy
    if policy == "oracle":  # the env of the rule whose lane changes it takes: zipper's (the env's) or lc2013's
        params = dict(params)
        env_of = params.pop("merging", "zipper")
    cfg = compose_eval(
        [
            *base,
            f"policies=[{env_of}]",
            f"seeds=[{','.join(map(str, seeds))}]",
            f"demand=[{','.join(levels)}]",
            *extra,
        ]
    )
    module = None
    if policy == "oracle":
        env = cfg.env
        module = oracle_module(
            OracleMeter(
                road=env.road_model,
                speed_limit_mps=env.speed_limit_mps,
                neighbour_range_m=env.neighbour_range_m,
                **params,
            )
        )
    rows = episode_rows(cfg, module)
    return [
        {"policy": policy, "params": dict(params, merging=env_of) if policy == "oracle" else params, **r} for r in rows
    ]


def mean_delay(rows: list[dict], level: str) -> float:
    return statistics.fmean(r["mean_delay_s"] for r in rows if r["demand"] == level)


def has_move_over(base: list[str]) -> bool:
    road = compose_eval(base).env.road_model
    return any(lane.move_dir != 0 for lane in road.lanes.values())


def oracle_grid(base: list[str], grid: str) -> dict[str, list]:
    """``ORACLE_GRIDS[grid]`` for the cell's road: the move over only where there is a lane to move to,
    the merge areas of every junction where there are several."""
    out = dict(ORACLE_GRIDS[grid])
    if not has_move_over(base):
        out["move_over_m"] = [0]
    if len(compose_eval(base).env.road_model.merge_points) > 1:
        # every junction's merge area, or the last one's; every AV eases off (on the bottleneck three of
        # the four entry lanes merge: the ending lanes' AVs alone are nearly all of them)
        out.update(areas=MULTI_MERGE_AREAS, lanes=["both"])
    return out


def tune(base: list[str], seeds: list[int], levels: list[str], grid: str, rules: list[str]) -> dict:
    """Every setting of every rule and of the oracle on the tuning seeds; the best per (policy, level)."""
    grids = {rule: settings(RULE_GRIDS[grid][rule]) if RULE_GRIDS[grid][rule] else [{}] for rule in rules}
    grids["oracle"] = settings(oracle_grid(base, grid))
    tried, best = {}, {}
    for policy, points in grids.items():
        tried[policy] = []
        for params in points:
            params = {k: v if isinstance(v, str) else float(v) for k, v in params.items()}
            rows = run(base, policy, params, seeds, levels)
            tried[policy].append(
                {"params": params, "delay_s": {lv: mean_delay(rows, lv) for lv in levels}, "rows": rows}
            )
        best[policy] = {}
        for lv in levels:
            b = min(tried[policy], key=lambda t: t["delay_s"][lv])
            best[policy][lv] = {"params": b["params"], "rows": [r for r in b["rows"] if r["demand"] == lv]}
        print(
            f"  {policy}: "
            + ", ".join(
                f"{lv} {mean_delay(best[policy][lv]['rows'], lv):.2f} s {best[policy][lv]['params']}" for lv in levels
            ),
            flush=True,
        )
    return {
        "tried": {p: [{"params": t["params"], "delay_s": t["delay_s"]} for t in ts] for p, ts in tried.items()},
        "best": best,
    }


def heldout(base: list[str], seeds: list[int], levels: list[str], best: dict) -> dict:
    """Each policy's tuned setting per level, scored on ``seeds``: ``{policy: {level: rows}}``."""
    return {
        policy: {lv: run(base, policy, per_level[lv]["params"], seeds, [lv]) for lv in levels}
        for policy, per_level in best.items()
    }


def compare(rows_by_policy: dict[str, list[dict]], level: str, bound: dict) -> dict:
    """One level of a cell: the best rule, the oracle, the bounds and the headroom with its paired interval."""
    table = [{**r, "policy": p} for p, rows in rows_by_policy.items() for r in rows]
    rules = [p for p in rows_by_policy if p != "oracle"]
    best_rule = min(rules, key=lambda p: statistics.fmean(r["mean_delay_s"] for r in rows_by_policy[p]))
    c = paired_comparison(table, "oracle", metric="mean_delay_s", reference=best_rule)
    stats = {
        p: {m: statistics.fmean(float(r[m]) for r in rows) for m in METRICS} | {"n": len(rows)}
        for p, rows in rows_by_policy.items()
    }
    best = stats[best_rule]["mean_delay_s"]
    lo, hi = c["diff_ci95"]
    return {
        "best_rule": best_rule,
        "best_rule_params": rows_by_policy[best_rule][0]["params"],
        "oracle_params": rows_by_policy["oracle"][0]["params"],
        "policies": stats,
        "oracle_minus_best_s": c["diff_mean"],
        "oracle_minus_best_ci95": [lo, hi],
        "headroom": 1 - c["policy_mean"] / c["reference_mean"],
        # the interval of the difference, as a share of the best rule's mean delay
        "headroom_ci95": [-hi / best, -lo / best],
        "queue_at_discharge_s": bound["discharge"],
        "queue_at_max_flow_s": bound["max_flow"],
        "free_flow_delay_s": bound["free_flow"],
        # no policy queues less than a merge that never breaks down, nor loses less time outside the queue
        # than vehicles do at half the demand
        "bound_s": bound["max_flow"] + bound["free_flow"],
        "bound_headroom": 1 - (bound["max_flow"] + bound["free_flow"]) / best,
    }


def bounds(base: list[str], seeds: list[int], levels: list[str], cap: dict) -> dict:
    env = compose_eval(base).env
    free_flow_s = env.road_model.merge_points[-1] / env.speed_limit_mps  # to the last merge: the exit's
    out = {}
    for lv in levels:
        departures = episode_departures(env, lv, seeds)
        out[lv] = {
            key: statistics.fmean(queue_delay(d, cap[c], free_flow_s, env.episode_s) for d in departures)
            for key, c in (("discharge", "discharge_vph"), ("max_flow", "max_pre_breakdown_vph"))
        }
    free = run(base, "lc2013", {}, seeds, [level_name(FREE_FLOW)])
    for lv in levels:
        out[lv]["free_flow"] = statistics.fmean(r["mean_delay_s"] for r in free)
    return out


def run_cell(road: str, drivers: str, av_share: float, a) -> dict:
    """One cell: tuned on the tuning seeds (or the settings of ``--tuned-from``'s cell), then held out."""
    cap = capacities(road, drivers)
    if a.tuned_from:
        source = cell_path(a.out, a.tuned_from, road, drivers, av_share)
        if not source.exists():
            raise SystemExit(f"{source}: no tuned cell to take the settings from (run --tag {a.tuned_from} first)")
        cell = json.loads(source.read_text())
        factors = [v["factor"] for v in cell["levels"].values()]
        of, steady = cell.get("level_of", "discharge"), cell.get("steady", False)  # the tuned cell's demand
        base = cell_overrides(road, drivers, av_share, cap[LEVEL_OF[of]], factors, steady) + a.overrides
        levels = list(cell["levels"])
        best = {  # the same choice as tune's: the first lowest mean delay of the grid per level
            policy: {lv: {"params": min(tried, key=lambda t: t["delay_s"][lv])["params"]} for lv in levels}
            for policy, tried in cell["tried"].items()
        }
        cost = {k: v for k, v in cell["cost"].items() if k.startswith("tuning")}
        cell.update(tuned_from=a.tuned_from, heldout_seeds=a.heldout_seeds, heldout={}, overrides=base)
    else:
        base = cell_overrides(road, drivers, av_share, cap[LEVEL_OF[a.level_of]], a.levels, a.steady) + a.overrides
        levels = [level_name(f) for f in a.levels]
        wall0, cpu0 = time.perf_counter(), time.process_time()
        tuned = tune(base, a.tuning_seeds, levels, a.grid, a.rules)
        cost = {"tuning_wall_s": time.perf_counter() - wall0, "tuning_cpu_s": time.process_time() - cpu0}
        best = tuned["best"]
        cell = {
            "road": road,
            "drivers": drivers,
            "av_share": av_share,
            "capacity": cap,
            "level_of": a.level_of,
            "steady": a.steady,
            "levels": {
                level_name(f): {"factor": f, "demand_vph": round(f * cap[LEVEL_OF[a.level_of]])} for f in a.levels
            },
            "tuning_seeds": a.tuning_seeds,
            "heldout_seeds": a.heldout_seeds,
            "grid": a.grid,
            "rules": a.rules,
            "overrides": base,
            "tried": tuned["tried"],
            "tuning": {},
            "heldout": {},
        }
        b = bounds(base, a.tuning_seeds, levels, cap)
        for lv in levels:
            cell["tuning"][lv] = compare({p: per[lv]["rows"] for p, per in best.items()}, lv, b[lv])
    if a.heldout_seeds:
        wall1, cpu1 = time.perf_counter(), time.process_time()
        rows = heldout(base, a.heldout_seeds, levels, best)
        cost.update(heldout_wall_s=time.perf_counter() - wall1, heldout_cpu_s=time.process_time() - cpu1)
        b = bounds(base, a.heldout_seeds, levels, cap)
        for lv in levels:
            cell["heldout"][lv] = compare({p: per[lv] for p, per in rows.items()}, lv, b[lv])
        cell["heldout_episodes"] = [
            {k: r[k] for k in ("policy", "demand", "seed", *METRICS)}
            for per in rows.values()
            for rs in per.values()
            for r in rs
        ]
    cell["cost"] = cost | {"load_average_end": os.getloadavg()[0]}
    return cell


def cell_path(out: Path, tag: str, road: str, drivers: str, av_share: float) -> Path:
    return out / tag / f"{road}__{drivers}__av{av_share:g}.json"


def _pct(x: float) -> str:
    return f"{100 * x:.1f}"


def table(cells: list[dict], phase: str) -> list[str]:
    """Markdown rows of every (cell, level) of ``phase`` ("tuning" or "heldout")."""
    bases = {c.get("level_of", "discharge") for c in cells}
    base = {"discharge": "discharge", "max_flow": "max flow before breakdown"}[bases.pop()] if len(bases) == 1 else None
    head = (
        f"| road | drivers | AV share | demand [veh/h] (x {base or 'discharge or max flow'}) | best rule (setting) | best rule delay [s] | "
        "oracle delay [s] | headroom [%] (95% paired) | bound [s]: free flow + queue at max flow (queue at "
        "discharge) | bound headroom [%] | throughput best rule / oracle [veh/h] | collisions / e-brakes oracle | "
        "CPU [s] |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for c in cells:
        for lv, r in c[phase].items():
            level = c["levels"][lv]
            br, orc = r["policies"][r["best_rule"]], r["policies"]["oracle"]
            setting = ", ".join(
                f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in r["best_rule_params"].items()
            )
            lo, hi = r["headroom_ci95"]
            cost = c["cost"].get(f"{phase}_cpu_s", float("nan"))
            lines.append(
                f"| {c['road']} | {c['drivers']} | {c['av_share']:g} | {level['demand_vph']:,} ({level['factor']:.1f}"
                f"{'' if base else ' ' + c.get('level_of', 'discharge')}{', steady' if c.get('steady') else ''}) | "
                f"{r['best_rule']}{f' ({setting})' if setting else ''} | {br['mean_delay_s']:.2f} | "
                f"{orc['mean_delay_s']:.2f} | **{_pct(r['headroom'])}** ({_pct(lo)} to {_pct(hi)}) | "
                f"{r['free_flow_delay_s']:.2f} + {r['queue_at_max_flow_s']:.2f} ({r['queue_at_discharge_s']:.2f}) | "
                f"{_pct(r['bound_headroom'])} | "
                f"{br['throughput_vph']:.0f} / {orc['throughput_vph']:.0f} | "
                f"{orc['collisions']:g} / {orc['emergency_brakes']:g} | {cost:.0f} |"
            )
    return lines


def write_table(out: Path, tag: str, figure: Path | None) -> None:
    cells = [json.loads(p.read_text()) for p in sorted((out / tag).glob("*.json"))]
    if not cells:
        raise SystemExit(f"no cells in {out / tag}")
    md = [f"## Headroom ({tag})", ""]
    for phase, seeds_key in (("heldout", "heldout_seeds"), ("tuning", "tuning_seeds")):
        done = [c for c in cells if c[phase]]
        if done:
            seeds = sorted({s for c in done for s in c[seeds_key]})
            md += [
                f"### {'Held-out' if phase == 'heldout' else 'Tuning'} seeds {seeds[0]}-{seeds[-1]} ({len(seeds)})",
                "",
            ]
            md += table(done, phase) + [""]
    md += [
        "Headroom = 1 - oracle / best rule (mean delay), its interval the paired 95% t-interval of oracle - best "
        "rule over the seeds as a share of the best rule's delay. Bound: lc2013's delay at 0.5x the levels' base "
        "(free flow: no queue) plus the point queue's delay at the maximum flow before breakdown (a merge that never "
        "breaks down), on the same seeds; bound headroom = 1 - bound / best rule. The queue at the discharge (a merge "
        "broken down throughout) is shown for reference. CPU: the phase's CPU time for the cell (one process, "
        "one core; the bound's free-flow runs not counted). Generated by `benchmarks/headroom.py`.",
        "",
    ]
    (out / f"headroom_{tag}.md").write_text("\n".join(md))
    summary = [
        {k: c[k] for k in ("road", "drivers", "av_share", "capacity", "levels", "cost")}
        | {
            ph: {lv: {k: v for k, v in r.items() if k != "policies"} for lv, r in c[ph].items()}
            for ph in ("tuning", "heldout")
        }
        for c in cells
    ]
    (out / f"headroom_{tag}.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("\n".join(md))
    if figure:
        plot(cells, figure)


FLOOR_PCT = -30  # the figure's lowest headroom; a cell further down is labelled with its value


def plot(cells: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phase = "heldout" if any(c["heldout"] for c in cells) else "tuning"
    cells = [c for c in cells if c[phase]]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(cells) + 2), 4.5))
    levels = sorted({lv for c in cells for lv in c[phase]})
    width = 0.8 / len(levels)
    for k, lv in enumerate(levels):
        xs, ys, errs, bound = [], [], [[], []], []
        for i, c in enumerate(cells):
            if lv not in c[phase]:
                continue
            r = c[phase][lv]
            xs.append(i + (k - (len(levels) - 1) / 2) * width)
            ys.append(100 * r["headroom"])
            errs[0].append(100 * (r["headroom"] - r["headroom_ci95"][0]))
            errs[1].append(100 * (r["headroom_ci95"][1] - r["headroom"]))
            bound.append(100 * r["bound_headroom"])
        factor = cells[0]["levels"].get(lv, {}).get("factor", lv)
        ax.bar(xs, ys, width, yerr=errs, capsize=2, label=f"oracle, {factor}x discharge")
        for x, y in zip(xs, ys):
            if y < FLOOR_PCT:  # off the axis: its value written at the floor
                ax.annotate(
                    f"{y:.0f}%", (x, FLOOR_PCT), xytext=(0, 2), textcoords="offset points", ha="center", fontsize=6
                )
        ax.scatter(xs, bound, marker="_", s=120, color="k", zorder=3, label="bound" if k == 0 else None)
    ax.set_ylim(FLOOR_PCT, 60)
    ax.axhline(15, color="r", ls="--", lw=1, label="15%")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(range(len(cells)))
    ax.set_xticklabels([f"{c['road']}\n{c['drivers']}\nAV {c['av_share']:g}" for c in cells], fontsize=7)
    ax.set_ylabel("headroom over the best rule [%]")
    ax.set_title(
        f"What any policy can win: oracle vs tuned rules ({'held-out' if phase == 'heldout' else 'tuning'} seeds)"
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--roads", nargs="+", default=["lane_drop", "on_ramp", "lane_drop_3"])
    p.add_argument("--drivers", nargs="+", default=["krauss", "krauss_calibrated"])
    p.add_argument("--av-shares", type=float, nargs="+", default=[0.3, 0.6])
    p.add_argument("--levels", type=float, nargs="+", default=[0.9, 1.0, 1.1], help="multiples of --level-of")
    p.add_argument(
        "--level-of",
        choices=list(LEVEL_OF),
        default="discharge",
        help="the levels' base: the queue discharge at a constant overload, or the maximum flow before breakdown",
    )
    p.add_argument("--steady", action="store_true", help="a constant inflow: no episode or per-minute flow factors")
    p.add_argument("--tuning-seeds", type=int, nargs="+", default=[2000, 2001, 2002])
    p.add_argument("--heldout-seeds", type=int, nargs="*", default=[], help="e.g. 1000 ... 1009; none: tuning only")
    p.add_argument("--rules", nargs="+", default=list(RULE_GRIDS["full"]), choices=list(RULE_GRIDS["full"]))
    p.add_argument("--grid", choices=list(ORACLE_GRIDS), default="coarse", help="the rules' and the oracle's grids")
    p.add_argument("--overrides", nargs="*", default=[], help="further evaluation overrides (every cell)")
    p.add_argument("--tag", default="screen", help="the cells' folder under --out and the table's name")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "headroom")
    p.add_argument("--figure", type=Path, default=None)
    p.add_argument(
        "--tuned-from",
        default=None,
        metavar="TAG",
        help="take each cell's tuned settings (and levels) from the cells of TAG instead of tuning; with --heldout-seeds",
    )
    p.add_argument("--force", action="store_true", help="recompute cells already written")
    p.add_argument("--table-only", action="store_true", help="only rebuild the table and figure from the cells")
    a = p.parse_args(argv)
    if not a.table_only:
        for road, drivers, av in itertools.product(a.roads, a.drivers, a.av_shares):
            path = cell_path(a.out, a.tag, road, drivers, av)
            if path.exists() and not a.force:
                print(f"{path.relative_to(a.out)}: done already", flush=True)
                continue
            if a.tuned_from and not cell_path(a.out, a.tuned_from, road, drivers, av).exists():
                print(f"{road} x {drivers} x AV {av:g}: not in {a.tuned_from}, skipped", flush=True)
                continue
            print(
                f"{road} x {drivers} x AV {av:g}: "
                + (f"tuned in {a.tuned_from}" if a.tuned_from else f"tuning on {a.tuning_seeds}"),
                flush=True,
            )
            cell = run_cell(road, drivers, av, a)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(cell, indent=1) + "\n")
            tmp.replace(path)  # a cell file is whole or absent
    write_table(a.out, a.tag, a.figure)


if __name__ == "__main__":
    main()
