"""Table 1's statistics of V, defined once (bench/stats.py) and read the same way by the
tables, ``bench sample`` and the per-model intervals (issue 39: three copies disagreed on a
non-finite V)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.stats import quantile_with_inf, violation_stats

V = np.array([0.0, 0.5, 2.0, np.nan, np.inf, 1e-4, 3.0, 0.25])  # NaN: a candidate not scored


def test_a_non_finite_v_is_an_infeasible_plus_inf_everywhere():
    stats = violation_stats(V, tol=1e-3)
    assert stats["samples"] == 8 and stats["nonfinite"] == 2
    assert stats["mean"] == math.inf and math.isnan(stats["std"])
    as_inf = np.where(np.isfinite(V), V, np.inf)
    assert stats["q25"] == pytest.approx(np.quantile(as_inf, 0.25))
    assert stats["median"] == pytest.approx(np.quantile(as_inf, 0.5))
    assert stats["feasible_permille"] == 250.0  # 0.0 and 1e-4 of 8


def test_bench_sample_and_the_tables_agree_on_every_statistic():
    from bench.cli.sample import violation_summary
    from bench.reporting.tables import Rows, table1

    summary = violation_summary(V.reshape(2, 4), 1e-3)
    n = len(V)
    rows = Rows(model_seed=np.zeros(n, int), instance=np.repeat([0, 1], 4),
                generator=np.full(n, "g"), refiner=np.full(n, "none"), sample=np.tile(range(4), 2),
                v_before=V, success=V < 1e-3, solve_time_s=np.zeros(n), iterations=np.zeros(n),
                objective=np.zeros(n), raw=np.ones(n, bool))
    table = table1(rows, ["g"], 1e-3)[0]
    assert (summary["mean"], summary["p25"], summary["feasible_per_mille"]) == \
        (table["v_mean"], table["v_q25"], table["feasible_permille"])
    assert table["by_model"]["v_mean"] == {0: math.inf}  # per model as pooled, not finite-only


def test_quantiles_of_all_finite_values_are_numpys():
    v = np.random.default_rng(0).exponential(size=101)
    assert quantile_with_inf(v, 0.25) == np.quantile(v, 0.25)
    assert violation_stats(v, 0.5)["std"] == pytest.approx(v.std())
    assert math.isnan(quantile_with_inf([], 0.25))
