"""The figures benchmarks/recipe_ablation.py reports that are not the problem's own (the
README's recipe tables quote them)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from bench.running.registry import create_problem
from tests.conftest import REPO


@pytest.fixture(scope="module")
def ablation():
    spec = importlib.util.spec_from_file_location("recipe_ablation",
                                                  REPO / "benchmarks" / "recipe_ablation.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
