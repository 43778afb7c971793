"""Table 1's statistics of a violation V, and the interval of a difference of two means: one
definition for every table, command and plugin that reports them.

A non-finite V (a NaN candidate, a constraint that cannot be evaluated) counts as +inf, an
infeasible candidate: the mean is then inf and the spread undefined (NaN), a quantile is taken
with it as +inf, and the feasible ratio counts it as infeasible. A table that reported the
finite values only would make a generator that fails on some rows look better.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def quantile_with_inf(values: Any, q: float) -> float:
    """The q-quantile, a non-finite value counted as +inf (a quantile between two of them is
    inf, not numpy's inf - inf = NaN with a warning); NaN for no values."""
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.size == 0:
        return math.nan
    with np.errstate(invalid="ignore"):
        value = float(np.quantile(np.where(np.isfinite(v), v, np.inf), q))
    return math.inf if math.isnan(value) else value


def finite_stats(values: Any) -> dict[str, float]:
    """Mean, std (population), 25% quantile and median of the finite values; NaN for none."""
    v = np.asarray(values, dtype=float).reshape(-1)
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        return {"mean": math.nan, "std": math.nan, "q25": math.nan, "median": math.nan}
    return {"mean": float(finite.mean()), "std": float(finite.std()),
            "q25": float(np.quantile(finite, 0.25)), "median": float(np.median(finite))}


def stats_with_inf(values: Any) -> dict[str, float]:
    """:func:`finite_stats` where every value is finite; else with each non-finite value as
    +inf: the mean inf, the std NaN, the quantiles :func:`quantile_with_inf`."""
    v = np.asarray(values, dtype=float).reshape(-1)
    if np.all(np.isfinite(v)):
        return finite_stats(v)
    return {"mean": math.inf, "std": math.nan, "q25": quantile_with_inf(v, 0.25),
            "median": quantile_with_inf(v, 0.5)}


def violation_stats(violation: Any, tol: float) -> dict[str, float]:
    """The paper's Table 1 of V: mean, std, 25% quantile and feasible ratio (per mille,
    V < ``tol``), with the median (DiffuSolve reports it beside the mean), the number of
    samples and how many were non-finite (counted as +inf)."""
    v = np.asarray(violation, dtype=float).reshape(-1)
    stats = stats_with_inf(v)
    return {"samples": int(v.size), "nonfinite": int(np.sum(~np.isfinite(v))),
            "mean": stats["mean"], "std": stats["std"], "q25": stats["q25"],
            "median": stats["median"],
            "feasible_permille": 1e3 * float(np.mean(v < tol)) if v.size else math.nan}


def difference_ci(a: list[float], b: list[float]) -> tuple[float, float, float] | None:
    """mean(a) - mean(b) and its 95% Welch interval (independent models on each side: the
    variances need not agree, the degrees of freedom are Welch-Satterthwaite's); None unless
    both sides have at least two values, all finite."""
    from scipy import stats

    a_, b_ = np.asarray(a, float), np.asarray(b, float)
    if len(a_) < 2 or len(b_) < 2 or not (np.isfinite(a_).all() and np.isfinite(b_).all()):
        return None
    va, vb = a_.var(ddof=1) / len(a_), b_.var(ddof=1) / len(b_)
    diff = float(a_.mean() - b_.mean())
    se = math.sqrt(va + vb)
    if se == 0.0:
        return diff, diff, diff
    dof = (va + vb) ** 2 / (va**2 / (len(a_) - 1) + vb**2 / (len(b_) - 1))
    half = float(stats.t.ppf(0.975, dof)) * se
    return diff, diff - half, diff + half
