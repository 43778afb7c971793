"""The run's answer to "which warm start?" in one sentence, from the best-of-K curves of its
rows (:func:`bench.reporting.best_of_k.curves`): what one refined sample buys, per pair.

The rule, applied to each pair's first refined sample (K = 1; a generator whose candidates come
ranked from one draw pays for the whole draw): among the pairs whose success is within
:data:`SUCCESS_SLACK` of the best pair's, and whose mean objective gap is within
:data:`GAP_SLACK` of the smallest among those, the one with the smallest median time from
parameters to a first solution (sampling and one solve; to the millisecond, a tie going to
the higher success). The sentence gives its success and
mean gap with 95% intervals (a bootstrap over the test problems and model seeds,
:func:`first_sample_intervals`), and the fastest pair of all for comparison.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.reporting.tables import BOOTSTRAP_RESAMPLES

SUCCESS_SLACK = 0.05  # five percentage points of first-solve success
GAP_SLACK = 0.01  # one percentage point of mean objective gap


def first_sample_intervals(success: np.ndarray, gap: np.ndarray,
                           seed: int = 0) -> tuple[tuple[float, float], tuple[float, float]]:
    """95% percentile intervals of the share of successes and of the mean gap (over the
    successes), ``success`` and ``gap`` one entry per instance (and model seed), under
    resampling of those entries."""
    n = len(success)
    if n < 2:
        return (math.nan, math.nan), (math.nan, math.nan)
    picks = np.random.default_rng(seed).integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))
    shares = success[picks].mean(axis=1)
    gaps = np.where(success[picks], gap[picks], np.nan)
    counted = np.isfinite(gaps).any(axis=1)
    means = np.nanmean(gaps[counted], axis=1) if counted.any() else np.array([math.nan])
    low_s, high_s = np.quantile(shares, [0.025, 0.975])
    low_g, high_g = np.quantile(means, [0.025, 0.975])
    return (float(low_s), float(high_s)), (float(low_g), float(high_g))


def choose(curves: Sequence[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """(the recommended pair, the fastest pair) by the module's rule; None without a pair that
    succeeded at all."""
    usable = [c for c in curves if len(c["k"]) and c["success"][0] > 0
              and math.isfinite(c["gap_mean"][0]) and math.isfinite(c["wall_median"][0])]
    if not usable:
        return None
    top = max(c["success"][0] for c in usable)
    near = [c for c in usable if c["success"][0] >= top - SUCCESS_SLACK - 1e-12]
    least_gap = min(c["gap_mean"][0] for c in near)
    good = [c for c in near if c["gap_mean"][0] <= least_gap + GAP_SLACK + 1e-12]
    chosen = min(good, key=lambda c: (round(float(c["wall_median"][0]), 3), -c["success"][0]))
    fastest = min(usable, key=lambda c: c["wall_median"][0])
    return chosen, fastest


def sentence(curves: Sequence[dict[str, Any]], problem: str) -> str | None:
    """The answer as one markdown paragraph; None when no pair succeeded."""
    picked = choose(curves)
    if picked is None:
        return None
    chosen, fastest = picked
    (s_low, s_high), (g_low, g_high) = chosen["first_intervals"]
    text = (f"**Which warm start for {problem}:** `{chosen['generator']}` with "
            f"`{chosen['refiner']}`. Its first refined sample succeeds on "
            f"{100 * chosen['success'][0]:.1f}% of the problems (95% CI "
            f"{100 * s_low:.1f}-{100 * s_high:.1f}%) and lands "
            f"{100 * chosen['gap_median'][0]:.2f}% (median) and "
            f"{100 * chosen['gap_mean'][0]:.2f}% (mean, 95% CI "
            f"{100 * g_low:.2f}-{100 * g_high:.2f}%) above the best objective found, "
            f"{chosen['wall_median'][0]:.3f} s (median) from parameters to a first solution: "
            f"the fastest pair within {100 * SUCCESS_SLACK:g} points of the best first-solve "
            f"success and {100 * GAP_SLACK:g} point of the smallest mean gap among those "
            "(Table 3b, K = 1).")
    if fastest is not chosen:
        text += (f" The fastest of all, `{fastest['generator']}` with `{fastest['refiner']}` "
                 f"({fastest['wall_median'][0]:.3f} s), succeeds on "
                 f"{100 * fastest['success'][0]:.1f}% and lands "
                 f"{100 * fastest['gap_mean'][0]:.2f}% (mean) above.")
    return text
