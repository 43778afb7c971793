"""The shifted geometric mean of solve times, the comparison of speed that survives outliers
and failures (Achterberg 2007; Mittelmann's benchmarks; qpbenchmark).

sgm(t) = exp(mean(log(t_a + sh))) - sh over a pair's attempts a, a failed attempt counted at its
refiner's time limit; tables report it as a ratio to the best pair's, so 2.0 reads "twice as
slow as the fastest pair on this run's attempts".

The shift is 0.01 s (:data:`TIME_SHIFT_S`), not qpbenchmark's 10 s. It sets the time below
which differences stop counting: qpbenchmark's solves run up to its 1,000 s limit, ours take
5 ms to 5 s (medians 0.05-0.2 s), and a 10 s shift would add the same large number to every
time so that every ratio read 1.0. 0.01 s is about the fastest warm-started solve and the size
of the timing noise on a loaded 2-core machine, so differences below it weigh little while a
0.06 s median against a 0.19 s one still reads as about 2.5x. It is 1/1000 of the default time
limit (10 s), the ratio qpbenchmark keeps (10 s of 1,000 s is 1/100); so a failure weighs
log(10.01 / 0.11), about 4.5, against a 0.1 s success: one failure in 20 attempts costs a pair
a factor of about 1.25.
"""

from __future__ import annotations

import math

import numpy as np

TIME_SHIFT_S = 0.01  # shift of the shifted geometric mean of times, in seconds (see above)


def shifted_geometric_mean(values: np.ndarray, shift: float = TIME_SHIFT_S) -> float:
    """exp(mean(log(v + shift))) - shift of finite, non-negative values; NaN for none."""
    values = np.asarray(values, float)
    if values.size == 0:
        return math.nan
    if np.any(values < 0) or not np.all(np.isfinite(values)):
        raise ValueError("the shifted geometric mean needs finite, non-negative values")
    return float(np.exp(np.mean(np.log(values + shift))) - shift)


def penalised_times(times: np.ndarray, success: np.ndarray, limit: float) -> np.ndarray:
    """Each attempt's time, a failed (or untimed) attempt counted at ``limit``."""
    times = np.asarray(times, float)
    return np.where(np.asarray(success, bool) & np.isfinite(times), times, limit)
