"""Performance and data profiles and the shifted geometric mean, on rows small enough to work
out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.reporting import profiles, table_text, tables
from bench.reporting.timing import TIME_SHIFT_S, shifted_geometric_mean


def _rows() -> tables.Rows:
    """Pairs (a, r) and (b, r), two instances x two samples. Instance 0: a solves in 1 s and
    2 s, b in 4 s and fails; instance 1: a fails twice, b solves in 3 s and 6 s."""
    times = np.array([1.0, 2.0, 4.0, 0.5, 9.0, 9.0, 3.0, 6.0])
    success = np.array([1, 1, 1, 0, 0, 0, 1, 1], bool)
    return tables.Rows(
        model_seed=np.zeros(8, int), instance=np.array([0, 0, 0, 0, 1, 1, 1, 1]),
        generator=np.array(["a", "a", "b", "b"] * 2), refiner=np.array(["r"] * 8),
        sample=np.array([0, 1] * 4), v_before=np.ones(8), success=success,
        solve_time_s=times, iterations=np.array([5, 10, 20, 7, 3, 3, 15, 40]),
        objective=np.ones(8), sample_time_s=np.array([0.5, 0.5, 0.0, 0.0] * 2),
        raw=np.zeros(8, bool))


def test_performance_profile_by_hand():
    """Best times: 1 s on instance 0, 3 s on instance 1. Ratios of a: 1, 2, inf, inf; of b:
    4, inf, 1, 2. A failure never counts, however fast it failed (b's 0.5 s)."""
    a, b = profiles.performance_profiles(_rows(), [("a", "r"), ("b", "r")])
    assert (a.label, a.attempts, b.attempts) == ("a + r", 4, 4)
    assert [a.at(t) for t in (0.99, 1, 1.99, 2, 100, math.inf)] == [0, .25, .25, .5, .5, .5]
    assert [b.at(t) for t in (1, 2, 3.99, 4, math.inf)] == [.25, .5, .5, .75, .75]


def test_sampling_time_moves_the_reference():
    """With sampling + solve: a costs 1.5 and 2.5 on instance 0, b 4; b 3 and 6 on instance
    1. Best 1.5 and 3: a's ratios 1 and 5/3, b's 8/3 and 1, 2."""
    a, b = profiles.performance_profiles(_rows(), [("a", "r"), ("b", "r")], with_sampling=True)
    assert a.at(1) == .25 and a.at(5 / 3) == .5 and a.at(1.6) == .25
    assert b.at(2) == .5 and b.at(8 / 3) == .75


def test_data_profile_counts_successes_within_k_iterations():
    a, b = profiles.data_profiles(_rows(), [("a", "r"), ("b", "r")])
    assert [a.at(k) for k in (4, 5, 10, 1000)] == [0, .25, .5, .5]
    assert [b.at(k) for k in (14, 15, 20, 40)] == [0, .25, .5, .75]


def test_shifted_geometric_mean_by_hand():
    assert shifted_geometric_mean(np.array([1.0, 4.0]), shift=0.0) == pytest.approx(2.0)
    # shift 1: sqrt(2 * 5) - 1
    assert shifted_geometric_mean(np.array([1.0, 4.0]), shift=1.0) == pytest.approx(
        math.sqrt(10) - 1)
    assert math.isnan(shifted_geometric_mean(np.array([])))
    with pytest.raises(ValueError):
        shifted_geometric_mean(np.array([1.0, math.inf]))


def test_table2_ratio_to_best_counts_failures_at_the_time_limit():
    """a: 1, 2, then two failures at the 10 s limit; b: 4, a failure, 3, 6."""
    rows = _rows()
    t2 = {r["generator"]: r for r in tables.table2(rows, ["a", "b"], ["r"], {"r": 10.0})}

    def sgm(values: list[float]) -> float:
        return math.exp(np.mean(np.log(np.array(values) + TIME_SHIFT_S))) - TIME_SHIFT_S

    a, b = sgm([1, 2, 10, 10]), sgm([4, 10, 3, 6])  # a is the faster: 3.78 s against 5.19 s
    assert t2["a"]["time_sgm"] == pytest.approx(a) and t2["b"]["time_sgm"] == pytest.approx(b)
    assert t2["a"]["time_sgm_ratio"] == 1.0 and t2["b"]["time_sgm_ratio"] == pytest.approx(b / a)
    # sampling is paid on a failure too: a's attempts cost 1.5, 2.5, 10.5 and 10.5
    assert t2["a"]["with_sampling_sgm"] == pytest.approx(sgm([1.5, 2.5, 10.5, 10.5]))
    assert t2["b"]["with_sampling_sgm_ratio"] == pytest.approx(b / sgm([1.5, 2.5, 10.5, 10.5]))
    [(title, header, cells)] = [t for t in table_text.all_tables(rows, ["a", "b"], ["r"], 1e-3,
                                                             {"r": 10.0})
                                if t[0].startswith("Table 2:")]
    assert "shift 0.01 s" in title
    column = header.index("shifted geo. mean time: x best (s)")
    assert {row[1]: row[column] for row in cells} == {"a": f"1.00 ({a:.3f})",
                                                      "b": f"{b / a:.2f} ({b:.3f})"}


def test_the_reference_is_the_instance_across_model_seeds():
    """Every model seed sees the same held-out instances: a model-free pair that ran once
    (seed 0) and a model pair on seeds 0 and 1 share one best time per instance."""
    rows = tables.Rows(
        model_seed=np.array([0, 0, 1]), instance=np.zeros(3, int),
        generator=np.array(["free", "model", "model"]), refiner=np.array(["r"] * 3),
        sample=np.zeros(3, int), v_before=np.ones(3), success=np.ones(3, bool),
        solve_time_s=np.array([2.0, 4.0, 1.0]), iterations=np.ones(3, int),
        objective=np.ones(3), raw=np.zeros(3, bool))
    free, model = profiles.performance_profiles(rows, [("free", "r"), ("model", "r")])
    assert free.at(1.99) == 0 and free.at(2) == 1
    assert model.at(1) == .5 and model.at(4) == 1
