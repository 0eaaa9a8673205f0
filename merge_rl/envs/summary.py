"""Episode-level traffic metrics from the env's per-step ``"metrics"`` vectors, and their means
with 95% intervals over episodes (:func:`mean_ci95`, :func:`aggregate`)."""
from __future__ import annotations

import math
from typing import Iterable, Mapping, Sequence

import torch

from merge_rl.envs.merge_env import METRICS, metrics_dict

SUMMARY_KEYS = (
    "merge_success_rate",  # merged / (merged + failed + stuck at the lane end when the episode ends)
    "collisions_per_1000_veh",
    "emergency_brakes_per_1000_veh",
    "mean_speed_mps",  # vehicle-weighted over the episode
    "throughput_vph",  # vehicles reaching the end of the road per hour
    "mean_travel_time_s",  # of the vehicles that arrived
    "teleports",
    "stuck_at_end",
    "overflow",
    "vehicles_departed",
    "vehicles_arrived",
    "collisions",  # counts behind the per-1000 rates
    "emergency_brakes",
)
HEADLINE_KEYS = SUMMARY_KEYS[:6]  # the metrics of design.md section 5, in table order


def episode_summary(metrics: torch.Tensor, episode_s: float) -> dict[str, float]:
    """Summarise one episode; ``metrics`` is ``[T, len(METRICS)]`` (the ``("next","metrics")`` rows)."""
    assert metrics.shape[-1] == len(METRICS), metrics.shape
    m = {k: v.double() for k, v in metrics_dict(metrics).items()}
    departed = m["departed"].sum().item()
    arrived = m["arrived"].sum().item()
    merged, failed = m["merges"].sum().item(), m["merge_failures"].sum().item()
    stuck = m["stuck"][-1].item() if len(m["stuck"]) else 0.0
    veh = m["vehicles"].sum().item()
    per_1000 = 1000.0 / max(departed, 1.0)
    return {
        "merge_success_rate": merged / max(merged + failed + stuck, 1.0),
        "collisions_per_1000_veh": m["collisions"].sum().item() * per_1000,
        "emergency_brakes_per_1000_veh": m["emergency_brakes"].sum().item() * per_1000,
        "mean_speed_mps": (m["mean_speed"] * m["vehicles"]).sum().item() / max(veh, 1.0),
        "throughput_vph": arrived * 3600.0 / episode_s,
        "mean_travel_time_s": m["travel_time_sum"].sum().item() / max(arrived, 1.0),
        "teleports": m["teleports"].sum().item(),
        "stuck_at_end": stuck,
        "overflow": m["overflow"].sum().item(),
        "vehicles_departed": departed,
        "vehicles_arrived": arrived,
        "collisions": m["collisions"].sum().item(),
        "emergency_brakes": m["emergency_brakes"].sum().item(),
    }


# Two-sided 95% quantiles of Student's t (scipy.stats.t.ppf(0.975, df)) for df = 1..30, then rows
# at df = 30, 40, 60, 120, 1000; between rows the lower row's value (slightly conservative).
# Hard-coded: scipy is not a dependency.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)
_T975_LARGE = ((1000, 1.962), (120, 1.980), (60, 2.000), (40, 2.021), (30, 2.042))


def t975(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom (NaN for ``df < 1``)."""
    if df < 1:
        return math.nan
    if df <= len(_T975):
        return _T975[df - 1]
    return next(q for limit, q in _T975_LARGE if df >= limit)


def mean_ci95(values: Iterable[float]) -> tuple[float, float]:
    """``(mean, half_width)`` of the 95% t-interval of the mean; half width NaN for one value."""
    v = [float(x) for x in values]
    n = len(v)
    if n == 0:
        return math.nan, math.nan
    mean = sum(v) / n
    if n == 1:
        return mean, math.nan
    sd = math.sqrt(sum((x - mean) ** 2 for x in v) / (n - 1))
    return mean, t975(n - 1) * sd / math.sqrt(n)


def aggregate(rows: Sequence[Mapping], metrics: Sequence[str] = HEADLINE_KEYS,
              by: Sequence[str] = ("policy", "demand")) -> list[dict]:
    """One dict per group of ``rows`` (first-seen order): the ``by`` keys, ``n`` and for each metric
    ``<metric>_mean`` and ``<metric>_ci95`` (half width of the 95% interval, over episodes)."""
    groups: dict[tuple, list[Mapping]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in by), []).append(r)
    out = []
    for key, members in groups.items():
        row: dict = dict(zip(by, key))
        row["n"] = len(members)
        for m in metrics:
            row[f"{m}_mean"], row[f"{m}_ci95"] = mean_ci95(r[m] for r in members)
        out.append(row)
    return out
