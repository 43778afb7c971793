"""The figures benchmarks/recipe_ablation.py reports that are not the problem's own (the
the recipe tables of docs/measurements/models.md#recipe quote them)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.registry import create_problem
from tests.conftest import benchmark_script


@pytest.fixture(scope="module")
def ablation():
    return benchmark_script("recipe_ablation")


def test_spread_is_zero_for_one_path_and_a_uniform_std_for_uniform_samples(ablation):
    problem = create_problem("twocar", {})
    lower, upper = problem.bounds()
    x = np.random.default_rng(0).uniform(lower, upper, size=(40, 10, problem.n))
    # the population variance of 10 uniform draws is 9/10 * 1/12 of the squared range; the mean
    # std sits a little below its root (0.269 here against 0.274)
    assert ablation.spread(problem, x) == pytest.approx(np.sqrt(0.9 / 12), rel=0.05)
    assert ablation.spread(problem, np.repeat(x[:, :1], 10, axis=1)) == pytest.approx(0, abs=1e-12)
    half = x.copy()
    half[..., :] = lower + (x - lower) / 2  # every sample pulled into half its entry's range
    assert ablation.spread(problem, half) == pytest.approx(ablation.spread(problem, x) / 2)


def test_refined_counts_successes_solve_times_and_optima_of_warm_starts(ablation):
    from bench import seeds
    from bench.registry import plugin_class
    from generators.diffusion.evaluation import VALIDATION_STREAM

    problem = create_problem("twocar", {})
    y = seeds.params(problem, VALIDATION_STREAM, 0, range(1))[0]
    lower, upper = problem.bounds()
    start = np.random.default_rng(0).uniform(lower, upper)
    unhurried = {"time_limit_s": 1e5}  # a loaded machine must not turn a solve into a failure
    solution = plugin_class("refiner", "ipopt")(unhurried).refine(problem, y, start)
    assert solution.success
    # a local optimum twice, then a start the refiner refuses (NaN): one problem of 3 samples
    x = np.stack([solution.x, solution.x, np.full(problem.n, np.nan)])
    out = ablation.refined(problem, x, np.tile(y, (3, 1)), 3, "ipopt", unhurried)
    assert out["refined_success"] == pytest.approx(2 / 3)
    assert out["optima_per_problem"] == 1.0  # the two successes are one optimum
    assert out["refined_median_s"] > 0  # the median of two real solves and one refusal (0 s)
    row = {"variant": "base", "seeds": 1, "rows": 3, "train_min": float("nan"),
           **{k: (v, float("nan")) for k, v in {
               "v_mean": 1.0, "v_q25": 0.5, "feasible_permille": 0.0, "goal_satisfied": 0.5,
               "spread": 0.1, "sample_ms_per_candidate": 2.0, **out}.items()}}
    table = ablation.markdown([row], "twocar")
    assert "refined success %" in table.splitlines()[0]
    assert "| 66.7 | " in table and "| 1.00 |" in table


def test_an_unknown_refiner_is_one_line_before_any_training(ablation, monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["recipe_ablation.py", "--problem", "twocar", "--data",
                                     "missing", "--small-data", "missing", "--refine", "ipopx"])
    with pytest.raises(SystemExit) as exit_:
        ablation.main()
    assert exit_.value.code == 2
    assert "unknown refiner 'ipopx'; did you mean 'ipopt'?" in capsys.readouterr().err
