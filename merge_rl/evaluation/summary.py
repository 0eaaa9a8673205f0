"""Episode-level traffic metrics (:func:`~merge_rl.envs.summary.episode_summary`, the env's) and their
means with 95% intervals over episodes (:func:`aggregate`, from :func:`~merge_rl.stats.mean_ci95`)."""

from __future__ import annotations

from typing import Mapping, Sequence

from merge_rl.envs.summary import HEADLINE_KEYS, SUMMARY_KEYS, episode_summary  # noqa: F401 - re-exported
from merge_rl.stats import mean_ci95


def aggregate(
    rows: Sequence[Mapping], metrics: Sequence[str] = HEADLINE_KEYS, by: Sequence[str] = ("policy", "demand")
) -> list[dict]:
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
