"""benchmarks/refiner_speed.py's paired comparison of two refiners from the same starts, against
a hand count (issue 41's robustness table rests on it)."""

from __future__ import annotations

import numpy as np

from tests.conftest import benchmark_script


def test_the_paired_difference_counts_the_discordant_starts_and_brackets_the_mean():
    script = benchmark_script("refiner_speed")
    base = np.array([1, 1, 0, 0, 1, 1, 1, 0, 1, 1], bool)
    other = np.array([1, 0, 1, 0, 0, 1, 0, 0, 1, 1], bool)
    only_base, only_other, diff, low, high = script.paired_difference(base, other)
    # by hand: starts 1, 4, 6 only base; start 2 only other; (1 - 3) / 10 = -20 points
    assert (only_base, only_other) == (3, 1)
    assert diff == -20.0
    assert -100.0 <= low < diff < high <= 100.0
    # the same successes differ by nothing, with no spread
    assert script.paired_difference(base, base)[2:] == (0.0, 0.0, 0.0)
