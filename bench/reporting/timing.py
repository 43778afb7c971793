"""The shifted geometric mean of solve times, the comparison of speed that survives outliers
and failures (Achterberg 2007; Mittelmann's benchmarks; qpbenchmark).

sgm(t) = exp(mean(log(t_a + sh))) - sh over a pair's attempts a, a failed attempt counted at its
refiner's time limit; tables report it as a ratio to the best pair's, so 2.0 reads "twice as
slow as the fastest pair on this run's attempts".

The shift sets the scale below which differences stop counting. As it goes to 0 the mean
becomes the geometric mean, where 2 ms against 4 ms weighs as much as 1 s against 2 s, so
timer noise on the fastest solves moves the ranking; far above the times it becomes the
arithmetic mean, led by the slowest attempts and by the failures counted at the time limit,
the outliers it is meant to resist. qpbenchmark's 10 s follows Mittelmann's benchmarks, whose
solves run for seconds to hours; ours take milliseconds to seconds (medians 0.05-0.2 s in the
leaderboards), so 10 s would be the arithmetic mean here. The shift is 0.01 s
(:data:`TIME_SHIFT_S`): about the fastest warm-started solve and the size of the timing noise
on a loaded 2-core machine, and 1/1000 of the default time limit (10 s). A failure then
weighs log(10.01 / 0.11), about 4.5, against a 0.1 s success, so one failure in 20 attempts
makes a pair about 1.25x slower.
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
