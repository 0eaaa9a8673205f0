"""The safety suite: every control on generated roads near their capacity, counting what went wrong.

A road drawn by hand tests only what its author thought of, so the suite draws ``n`` roads from
:mod:`merge_rl.scenario.generate` and, on each, measures the road's *discharge* (SUMO's own drivers,
no AVs, fed well above capacity: the flow it passes once a queue stands, :func:`discharge_vph`), then
runs every rule of each action set, ``trained_sampled`` of each shipped policy and the random policy
at 1.0-1.2x that discharge (the factor drawn per road and seed), ``seeds`` seeds each. A row per
episode: collisions by where SUMO saw them (lane / junction), emergency brakes, teleports, merge
success, the vehicles that never got on; a job that raised is a row with its error (a crash is a
finding, never skipped), and a road the project refuses (:class:`~merge_rl.scenario.road.RoadError`)
is one row naming the lane and why.

``python experiments/safety.py`` runs it and writes the table of ``docs/results/safety.md``;
``tests/test_safety.py`` runs a small one.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from merge_rl.config import ConfigError
from merge_rl.evaluation.evaluate import Job, checkpoint_env, compose_eval, policy_env, run_job
from merge_rl.policies import rule
from merge_rl.scenario.generate import generate_road
from merge_rl.scenario.road import RoadError

_ROOT = Path(__file__).resolve().parents[2]
#: the shipped policies, each with the action set (scenario) it acts in
SHIPPED = {
    "poca": ("default", _ROOT / "pretrained" / "poca"),
    "cooperative": ("cooperative", _ROOT / "pretrained" / "cooperative"),
    "cooperative_mappo": ("cooperative", _ROOT / "pretrained" / "cooperative_mappo"),
    "cooperative_ippo": ("cooperative", _ROOT / "pretrained" / "cooperative_ippo"),
}
SCENARIO_ACTIONS = {"default": "merge", "cooperative": "cooperative"}
DISCHARGE_FLOW_PER_LANE_VPH = 2600.0  # the overload that makes a queue stand (a lane carries ~2,000-2,400)
FACTOR_RANGE = (1.0, 1.2)  # the demand of a case, as a multiple of the road's discharge
ROW_KEYS = (
    "road",
    "layout",
    "accel_end",
    "through_lanes",
    "seed",
    "scenario",
    "policy",
    "factor",
    "flow_vph",
    "discharge_vph",
    "collisions",
    "lane_collisions",
    "junction_collisions",
    "emergency_brakes",
    "teleports",
    "merge_success_rate",
    "stuck_at_end",
    "waiting_to_merge_at_end",
    "vehicles_departed",
    "mean_delay_s",
    "error",
)


@dataclasses.dataclass(frozen=True)
class Case:
    """One episode of the suite: a road, a seed, a scenario, a policy (a rule or a shipped checkpoint)."""

    road: int
    seed: int
    scenario: str
    policy: str  # a rule's name, or "trained_sampled:<shipped name>"
    factor: float
    flow_vph: float
    episode_s: float


def rules_of(scenario: str) -> list[str]:
    """Every registered rule that acts in ``scenario``'s action set (``random`` among them)."""
    from merge_rl.config import _rules

    actions = SCENARIO_ACTIONS[scenario]
    return [name for name, r in _rules().items() if actions in r.action_sets]


def suite_policies(shipped: Sequence[str] | None = None) -> list[tuple[str, str]]:
    """``(scenario, policy)`` pairs: every rule of each action set and ``trained_sampled`` of each shipped policy."""
    out = [(sc, name) for sc in SCENARIO_ACTIONS for name in rules_of(sc)]
    for name in SHIPPED if shipped is None else shipped:
        out.append((SHIPPED[name][0], f"trained_sampled:{name}"))
    return out


def road_overrides(road_seed: int, scenario: str = "default") -> list[str]:
    """The overrides of generated road ``road_seed`` in ``scenario``: its speed limit is the env's too (the
    AVs' top speed and the observation's scale), and every AV on it holds a slot."""
    g = generate_road(road_seed)
    return [*g.overrides, f"scenario={scenario}", f"env.speed_limit_mps={g.speed_mps}", "env.max_agents=64"]


def discharge_vph(road_seed: int, episode_s: float = 300.0, warmup_s: float = 150.0) -> float:
    """The discharge [veh/h] of generated road ``road_seed`` (:func:`road_discharge_vph`)."""
    g = generate_road(road_seed)
    return road_discharge_vph(road_overrides(road_seed), g.features["through_lanes"], episode_s, warmup_s)


def road_discharge_vph(
    overrides: Sequence[str], through_lanes: int, episode_s: float = 300.0, warmup_s: float = 150.0
) -> float:
    """A road's discharge [veh/h] (``overrides`` select it): SUMO's drivers only (LC2013, no AVs), at a
    steady overload of :data:`DISCHARGE_FLOW_PER_LANE_VPH` per through lane, the vehicles leaving the
    road after ``warmup_s``."""
    from merge_rl.envs import MergeEnv
    from merge_rl.envs.merge_env import metrics_dict

    flow = DISCHARGE_FLOW_PER_LANE_VPH * through_lanes
    cfg = compose_eval(
        [
            *overrides,
            *rule("lc2013").env_overrides,
            "env.av_share=0",
            "env.flow_episode_jitter=0",
            "env.flow_segment_jitter=0",
            f"env.episode_s={episode_s}",
            "demand=[high]",
            f"env.demand_levels_vph.high={flow}",
        ]
    )
    env = MergeEnv(dataclasses.replace(cfg.env, demand="high"))
    try:
        env.set_seed(0)
        with torch.no_grad():
            r = env.rollout(10**7, break_when_any_done=True)
        d = metrics_dict(r["next", "metrics"])
        after = d["sim_time"] > warmup_s + 1e-6
        return float(d["arrived"][after].sum()) * 3600.0 / (episode_s - warmup_s)
    finally:
        env.close()


def _factor(road_seed: int, seed: int) -> float:
    return float(np.random.default_rng([road_seed, seed, 43]).uniform(*FACTOR_RANGE))


def make_cases(
    road_seed: int, discharge: float, seeds: Sequence[int], episode_s: float, policies: Sequence[tuple[str, str]]
) -> list[Case]:
    out = []
    for seed in seeds:
        f = _factor(road_seed, seed)
        out += [Case(road_seed, seed, sc, p, f, round(f * discharge, 1), episode_s) for sc, p in policies]
    return out


@functools.lru_cache(maxsize=8)
def _base_config(road: int, scenario: str, episode_s: float, flow_vph: float):
    return compose_eval(
        [
            *road_overrides(road, scenario),
            f"env.episode_s={episode_s}",
            "demand=[high]",
            f"env.demand_levels_vph.high={flow_vph}",
        ]
    )


def _job(case: Case) -> Job:
    cfg = _base_config(case.road, case.scenario, case.episode_s, case.flow_vph)
    if case.policy.startswith("trained_sampled:"):
        path = SHIPPED[case.policy.split(":", 1)[1]][1]
        from merge_rl.training.checkpoints import resolve_checkpoint

        ckpt = resolve_checkpoint(path, "chosen")
        env = policy_env("trained_sampled", "high", cfg.env, checkpoint_env(ckpt))
        return Job("trained_sampled", "high", case.seed, 1, env, str(ckpt), rules=cfg.rules)
    return Job(case.policy, "high", case.seed, 1, policy_env(case.policy, "high", cfg.env), rules=cfg.rules)


def _road_row(road_seed: int) -> dict:
    f = generate_road(road_seed).features
    return {
        "road": road_seed,
        "layout": f["layout"],
        "accel_end": f.get("accel_end", ""),
        "through_lanes": f["through_lanes"],
    }


def run_case(case: Case, discharge: float) -> dict:
    """The row of one case; an exception becomes the row's ``error`` (its last line), never a lost job."""
    row = {**_road_row(case.road), "seed": case.seed, "scenario": case.scenario, "policy": case.policy}
    row.update(factor=round(case.factor, 3), flow_vph=case.flow_vph, discharge_vph=round(discharge, 1), error="")
    try:
        torch.set_num_threads(1)
        rows, _ = run_job(_job(case))
        s = rows[0]
        row.update({k: s[k] for k in ROW_KEYS if k in s and k not in ("policy", "seed")})
    except Exception as exc:  # noqa: BLE001 - a crash is a finding: kept as a row
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        row["error"] = last[:300]
    return {k: row.get(k, "") for k in ROW_KEYS}


def run_cases(cases: Sequence[Case], discharge: float) -> list[dict]:
    """The rows of ``cases`` in order, in this process (one road, seed and scenario share a config)."""
    return [run_case(c, discharge) for c in cases]


def _discharge_or_refusal(road_seed: int, episode_s: float, warmup_s: float) -> tuple[float | None, str]:
    torch.set_num_threads(1)
    try:
        return discharge_vph(road_seed, episode_s, warmup_s), ""
    except (RoadError, ConfigError) as exc:
        return None, str(exc)


def safety_suite(
    roads: Sequence[int],
    seeds: Sequence[int] = (1000, 1001),
    episode_s: float = 180.0,
    workers: int = 2,
    shipped: Sequence[str] | None = None,
    progress: Callable[[dict], None] | None = None,
    discharge_s: tuple[float, float] = (300.0, 150.0),
) -> tuple[list[dict], list[dict]]:
    """``(rows, refusals)`` of the suite on ``roads`` (generated road seeds): one row per case (see
    :data:`ROW_KEYS`), one refusal ``{"road", "reason"}`` per road the project cannot control;
    ``discharge_s``: the discharge measurement's horizon and warm-up [s]."""
    policies = suite_policies(shipped)
    rows: list[dict] = []
    refusals: list[dict] = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        measured = {pool.submit(_discharge_or_refusal, r, *discharge_s): r for r in roads}
        cases = {}
        for fut in as_completed(measured):
            r = measured[fut]
            discharge, reason = fut.result()
            if discharge is None:
                refusals.append({"road": r, "reason": reason})
                continue
            groups: dict[tuple, list[Case]] = {}
            for case in make_cases(r, discharge, seeds, episode_s, policies):
                groups.setdefault((case.seed, case.scenario), []).append(case)
            for group in groups.values():
                cases[pool.submit(run_cases, group, discharge)] = group
        for fut in as_completed(cases):
            for row in fut.result():
                rows.append(row)
                if progress is not None:
                    progress(row)
    key = {p: i for i, (_, p) in enumerate(policies)}
    rows.sort(key=lambda r: (r["road"], r["seed"], r["scenario"], key.get(r["policy"], 0)))
    refusals.sort(key=lambda r: r["road"])
    return rows, refusals


def summary_rows(rows: Sequence[dict]) -> list[dict]:
    """Per (scenario, policy): episodes, vehicles and the counts of what went wrong, summed."""
    out: dict[tuple, dict] = {}
    for r in rows:
        s = out.setdefault(
            (r["scenario"], r["policy"]),
            {
                "scenario": r["scenario"],
                "policy": r["policy"],
                "episodes": 0,
                "errors": 0,
                "vehicles": 0.0,
                "collisions": 0.0,
                "lane_collisions": 0.0,
                "junction_collisions": 0.0,
                "emergency_brakes": 0.0,
                "teleports": 0.0,
                "stuck": [],
            },
        )
        s["episodes"] += 1
        if r["error"]:
            s["errors"] += 1
            continue
        for k in ("collisions", "lane_collisions", "junction_collisions", "emergency_brakes", "teleports"):
            s[k] += float(r[k])
        s["vehicles"] += float(r["vehicles_departed"])
        s["stuck"].append(float(r["stuck_at_end"]))
    for s in out.values():
        st = s.pop("stuck")
        s["mean_stuck_at_end"] = float(np.mean(st)) if st else math.nan
    return list(out.values())


def markdown_table(rows: Sequence[dict], refusals: Sequence[dict]) -> str:
    """The suite's table: per policy, collisions (lane / junction), emergency brakes and teleports per
    1,000 vehicles, errors; then the refusals by cause."""
    lines = [
        "| scenario | policy | episodes | vehicles | collisions (lane / junction) | emergency brakes / 1000 veh | "
        "teleports / 1000 veh | standing at a stop line at the end (mean) | errors |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary_rows(rows):
        per = 1000.0 / max(s["vehicles"], 1.0)
        lines.append(
            f"| {s['scenario']} | {s['policy']} | {s['episodes']} | {s['vehicles']:.0f} | "
            f"{s['collisions']:.0f} ({s['lane_collisions']:.0f} / {s['junction_collisions']:.0f}) | "
            f"{s['emergency_brakes'] * per:.2f} | {s['teleports'] * per:.2f} | {s['mean_stuck_at_end']:.1f} | "
            f"{s['errors']} |"
        )
    if refusals:
        causes: dict[str, int] = {}
        for r in refusals:
            cause = r["reason"].split(":")[0][:120]
            causes[cause] = causes.get(cause, 0) + 1
        lines += ["", "| refused: cause | roads |", "|---|---|"]
        lines += [f"| {c} | {n} |" for c, n in sorted(causes.items(), key=lambda kv: -kv[1])]
    return "\n".join(lines) + "\n"
