"""95% t-intervals of a mean and of a paired difference: the statistics of evaluation tables,
reports, plots, the comparisons of a policy with the best rule and training's checkpoint choice.
No project imports: it sits below every wing that uses it."""

from __future__ import annotations

import math
import statistics
from typing import Iterable, Mapping, Sequence


def t975(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom (NaN for ``df < 1``)."""
    if df < 1:
        return math.nan
    from scipy import stats  # here, not above: its import takes seconds, and training imports this module

    return float(stats.t.ppf(0.975, df))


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


def paired_comparison(
    rows: Sequence[Mapping],
    policy: str,
    *,
    metric: str = "mean_delay_s",
    demand: str | None = None,
    reference: str | None = None,
) -> dict:
    """``policy`` against the best rule (or against ``reference``), paired by seed: same traffic.

    ``rows``: episode rows with ``policy``, ``seed``, ``metric`` and, with ``demand``, ``demand``
    (the evaluation's ``results.csv``, strings or numbers); one row per policy and seed after
    the ``demand`` filter. Without ``reference`` the candidates are every other policy not named
    ``trained*``; the seeds are those ``policy`` and every candidate have, and the reference is
    the candidate with the lowest mean ``metric`` over them. Pairing removes the traffic's share
    of the spread, which dwarfs the policies' differences. Returns ``seeds``, ``reference``,
    ``policy_mean``, ``reference_mean``, ``ratio`` (of the means; NaN for a zero reference),
    ``diff_mean`` (policy minus reference, per seed), ``diff_half`` and ``diff_ci95`` (its 95%
    t-interval; NaN for one seed) and ``by_seed`` (``{name: {seed: row}}`` of the two policies,
    for further metrics). Raises ``ValueError`` when ``policy`` has no rows or shares no seed.
    """
    where = "" if demand is None else f" at demand {demand!r}"
    by: dict[str, dict[int, Mapping]] = {}
    for r in rows:
        if demand is None or r["demand"] == demand:
            by.setdefault(r["policy"], {})[int(r["seed"])] = r
    if policy not in by:
        raise ValueError(f"no rows of {policy!r}{where}")
    ours = by.pop(policy)
    if reference is None:
        candidates = {p: seeds for p, seeds in by.items() if not p.startswith("trained")}
    else:
        candidates = {reference: by[reference]} if reference in by else {}
    seeds = sorted(set(ours).intersection(*candidates.values())) if candidates else []
    if not seeds:
        raise ValueError(f"no {'rule' if reference is None else repr(reference)} shares seeds with {policy!r}{where}")

    def mean(per_seed: Mapping[int, Mapping]) -> float:
        return statistics.fmean(float(per_seed[s][metric]) for s in seeds)

    ref = min(candidates, key=lambda p: mean(candidates[p]))
    d_mean, d_half = mean_ci95(float(ours[s][metric]) - float(candidates[ref][s][metric]) for s in seeds)
    policy_mean, ref_mean = mean(ours), mean(candidates[ref])
    return {
        "seeds": seeds,
        "reference": ref,
        "policy_mean": policy_mean,
        "reference_mean": ref_mean,
        "ratio": policy_mean / ref_mean if ref_mean else math.nan,
        "diff_mean": d_mean,
        "diff_half": d_half,
        "diff_ci95": (d_mean - d_half, d_mean + d_half),
        "by_seed": {policy: ours, ref: candidates[ref]},
    }


def across_seeds(
    scores: Mapping[str, Sequence[Sequence[float]]],
    pairs: Sequence[tuple[str, str]] = (),
    *,
    reps: int = 2000,
    seed: int = 0,
) -> dict:
    """The field's across-seed summary (Agarwal et al. 2021, ``rliable``): per algorithm the
    interquartile mean of its ``[runs, tasks]`` scores (higher is better) with a stratified
    bootstrap 95% interval, and for each ``(x, y)`` of ``pairs`` the probability that a run of
    ``x`` beats one of ``y`` on a task, with its interval. Returns ``{"iqm": {name: (point, lo,
    hi)}, "improvement": {"x > y": (point, lo, hi)}}``."""
    import warnings

    import numpy as np
    from rliable import library as rly
    from rliable import metrics

    def triple(point, ci) -> tuple[float, float, float]:
        lo, hi = np.ravel(ci)[:2]
        return float(np.ravel(point)[0]), float(lo), float(hi)

    arrays = {k: np.asarray(v, dtype=float) for k, v in scores.items()}
    state = np.random.RandomState(seed)
    with warnings.catch_warnings():  # arch's notice that RandomState will give way to Generator
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = rly.get_interval_estimates(arrays, metrics.aggregate_iqm, reps=reps, random_state=state)
        out = {"iqm": {k: triple(point[k], ci[k]) for k in arrays}, "improvement": {}}
        if pairs:
            paired = {f"{x} > {y}": (arrays[x], arrays[y]) for x, y in pairs}
            p_point, p_ci = rly.get_interval_estimates(
                paired, metrics.probability_of_improvement, reps=reps, random_state=state
            )
            out["improvement"] = {k: triple(p_point[k], p_ci[k]) for k in paired}
    return out
