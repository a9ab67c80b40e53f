"""Means over seeds with Student's t confidence intervals (the tables' and plots' bands)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import scipy.stats


def t95(dof: float) -> float:
    """The two-sided 95% quantile of Student's t with ``dof`` > 0 degrees of freedom."""
    if dof <= 0:
        raise ValueError(f"degrees of freedom must be positive, not {dof}")
    return float(scipy.stats.t.ppf(0.975, dof))


def _mean_var(values: Sequence[float]) -> tuple[float, float]:
    """Mean and unbiased variance of two or more values."""
    mean = sum(values) / len(values)
    return mean, sum((v - mean) ** 2 for v in values) / (len(values) - 1)


def mean_ci(values: Sequence[float]) -> tuple[float, float | None]:
    """``(mean, half-width of its 95% t-interval)``; the half-width is None for one value."""
    if not values:
        raise ValueError("no values")
    if len(values) == 1:
        return float(values[0]), None
    mean, var = _mean_var(values)
    return mean, t95(len(values) - 1) * math.sqrt(var / len(values))


def difference_ci(a: Sequence[float], b: Sequence[float]) -> tuple[float, float | None]:
    """``mean(a) - mean(b)`` and the half-width of its 95% Welch interval (None unless both
    have two values or more)."""
    if not a or not b:
        raise ValueError("no values")
    if len(a) < 2 or len(b) < 2:
        return sum(a) / len(a) - sum(b) / len(b), None
    (ma, va), (mb, vb) = _mean_var(a), _mean_var(b)
    sa, sb = va / len(a), vb / len(b)
    if sa + sb == 0:
        return ma - mb, 0.0
    dof = (sa + sb) ** 2 / (sa**2 / (len(a) - 1) + sb**2 / (len(b) - 1))
    return ma - mb, t95(dof) * math.sqrt(sa + sb)
