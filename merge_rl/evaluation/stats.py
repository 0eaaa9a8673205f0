"""95% t-intervals of a mean: the statistics of evaluation tables, reports and plots."""
from __future__ import annotations

import math
from typing import Iterable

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
