"""One policy on many roads: trained policies and every rule on the presets and on generated roads held
out of training, the same traffic for each (``experiments/general.py``, ``docs/results/general.md``).

A road is a list of overrides. A preset runs at its scenario's demand level (``scenario=cooperative``:
3,030 veh/h at high); a generated road at a factor of its measured discharge
(:func:`merge_rl.evaluation.safety.discharge_vph`; the road mix's ``high`` is 1.2x). Every control has
slots for every AV present (``env.max_agents``), and the same lane changes are left to SUMO
(``env.av_lane_changes``). Rows are written as they come; a job that raised is a row with its error.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import statistics
import traceback
from pathlib import Path
from typing import Sequence

import torch

from merge_rl.evaluation.evaluate import Job, checkpoint_env, compose_eval, policy_env, run_job
from merge_rl.evaluation.safety import discharge_vph, road_overrides
from merge_rl.limits import road_slots
from merge_rl.training.checkpoints import resolve_checkpoint

#: generated roads from this seed on are held out of the training mix (conf/mix/general.yaml)
HELD_OUT_FIRST_SEED = 500
PRESETS = ("lane_drop", "lane_drop_3", "on_ramp")
HIGH_FACTOR = 1.2  # a generated road's high demand, as a multiple of its discharge (the mix's high)
SLOTS = 160  # env.max_agents of every control (at most the road's bumper-to-bumper count): each acts for every AV
ROW_KEYS = (
    "road",
    "kind",
    "policy",
    "seed",
    "flow_vph",
    "mean_delay_s",
    "collisions",
    "emergency_brakes",
    "teleports",
    "merge_success_rate",
    "overflow",
    "vehicles_departed",
    "error",
)


@dataclasses.dataclass(frozen=True)
class Case:
    """One episode: a road (its label and overrides), a policy (a rule, or ``<label>=<checkpoint>``), a seed."""

    road: str
    kind: str  # "preset" | "held_out"
    overrides: tuple[str, ...]
    policy: str
    seed: int
    flow_vph: float


def preset_road(preset: str, lane_changes: str) -> tuple[str, ...]:
    return (f"road={preset}", "scenario=cooperative", "demand=[high]", f"env.av_lane_changes={lane_changes}")


def known_discharge(road: int, path: str | Path) -> float:
    """Generated road ``road``'s discharge [veh/h] as ``experiments/general.py`` recorded it in ``path``
    (its ``discharge.csv``), or measured now when it is not there."""
    path = Path(path)
    if path.is_file():
        with path.open() as f:
            for r in csv.DictReader(f):
                if int(r["road"]) == road and r["discharge_vph"]:
                    return float(r["discharge_vph"])
    return discharge_vph(road)


def generated_road(seed: int, discharge: float, lane_changes: str) -> tuple[tuple[str, ...], float]:
    flow = round(HIGH_FACTOR * discharge, 1)
    over = (
        *road_overrides(seed, "cooperative"),
        "demand=[high]",
        f"env.demand_levels_vph.high={flow}",
        f"env.av_lane_changes={lane_changes}",
    )
    return over, flow


@functools.lru_cache(maxsize=16)
def road_env(overrides: tuple[str, ...]):
    """The evaluation config of a road, with slots for every AV (at most the cars its zone holds)."""
    cfg = compose_eval(list(overrides))
    cfg.env = dataclasses.replace(cfg.env, max_agents=min(SLOTS, road_slots(cfg.env.road_model)))
    cfg.env.validate()
    return cfg


def _job(case: Case) -> Job:
    cfg = road_env(case.overrides)
    if "=" in case.policy:
        ckpt = resolve_checkpoint(case.policy.split("=", 1)[1], "chosen")
        env = policy_env("trained_sampled", "high", cfg.env, checkpoint_env(ckpt))
        return Job("trained_sampled", "high", case.seed, 1, env, str(ckpt), rules=cfg.rules)
    return Job(case.policy, "high", case.seed, 1, policy_env(case.policy, "high", cfg.env), rules=cfg.rules)


def run_case(case: Case) -> dict:
    """The row of one case; an exception becomes its ``error`` (a crash is a finding, never a lost job)."""
    row = {"road": case.road, "kind": case.kind, "policy": case.policy.split("=", 1)[0], "seed": case.seed}
    row.update(flow_vph=case.flow_vph, error="")
    try:
        torch.set_num_threads(1)
        rows, _ = run_job(_job(case))
        row.update({k: rows[0][k] for k in ROW_KEYS if k in rows[0] and k not in ("policy", "seed")})
    except Exception as exc:  # noqa: BLE001 - kept as a row
        row["error"] = traceback.format_exception_only(type(exc), exc)[-1].strip()[:300]
    return {k: row.get(k, "") for k in ROW_KEYS}


def summary(rows: Sequence[dict], reference: str = "lc2013") -> tuple[list[dict], dict]:
    """Per road and policy the mean delay and its ratio to ``reference`` on the same seeds; and per
    policy the median ratio over the held-out roads, its worst road and its collisions."""
    by: dict[tuple[str, str], dict[int, float]] = {}
    kinds, collisions = {}, {}
    for r in rows:
        if r["error"] or r["mean_delay_s"] == "":
            continue
        by.setdefault((r["road"], r["policy"]), {})[int(r["seed"])] = float(r["mean_delay_s"])
        kinds[r["road"]] = r["kind"]
        collisions[r["policy"]] = collisions.get(r["policy"], 0.0) + float(r["collisions"] or 0)
    table = []
    for (road, policy), delays in sorted(by.items()):
        ref = by.get((road, reference), {})
        seeds = sorted(set(delays) & set(ref))
        mean = statistics.fmean(delays[s] for s in seeds) if seeds else float("nan")
        ref_mean = statistics.fmean(ref[s] for s in seeds) if seeds else float("nan")
        table.append(
            {
                "road": road,
                "kind": kinds[road],
                "policy": policy,
                "seeds": len(seeds),
                "mean_delay_s": mean,
                "ratio": mean / ref_mean if ref_mean > 0 else float("nan"),
            }
        )
    per_policy = {}
    for policy in sorted({p for _, p in by}):
        ratios = [t["ratio"] for t in table if t["policy"] == policy and t["kind"] == "held_out"]
        ratios = [x for x in ratios if x == x]
        per_policy[policy] = {
            "held_out_roads": len(ratios),
            "median_ratio": statistics.median(ratios) if ratios else float("nan"),
            "worst_ratio": max(ratios) if ratios else float("nan"),
            "collisions": collisions.get(policy, 0.0),
        }
    return table, per_policy


def markdown(table: Sequence[dict], per_policy: dict, reference: str = "lc2013") -> str:
    """The tables of ``docs/results/general.md``: presets (mean delay and ratio per policy), then per
    policy the held-out roads' median and worst ratio to ``reference``."""
    policies = sorted(per_policy)
    cell = {(t["road"], t["policy"]): t for t in table}
    presets = sorted({t["road"] for t in table if t["kind"] == "preset"})
    out = ["| road | " + " | ".join(policies) + " |", "|---|" + "---|" * len(policies)]
    for road in presets:
        vals = []
        for p in policies:
            t = cell.get((road, p))
            vals.append("" if t is None else f"{t['mean_delay_s']:.1f} ({t['ratio']:.2f})")
        out.append(f"| {road} | " + " | ".join(vals) + " |")
    out += [
        "",
        f"| policy | held-out roads | median ratio to {reference} | worst | collisions |",
        "|---|---|---|---|---|",
    ]
    for p in policies:
        s = per_policy[p]
        out.append(
            f"| {p} | {s['held_out_roads']} | {s['median_ratio']:.3f} | {s['worst_ratio']:.2f} | {s['collisions']:g} |"
        )
    return "\n".join(out) + "\n"
