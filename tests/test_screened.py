"""``screened``: a pool of another generator's candidates, ranked before any solve."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from bench.errors import ConfigError
from bench.registry import create, create_problem
from bench.seeds import held_out_params
from generators.screened import ScreenedGenerator


def _scored(v: list[float], j: list[float]) -> SimpleNamespace:
    """A stand-in problem whose V and J of candidate i are v[i] and j[i] (x holds i)."""
    def violation(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.asarray(v)[x[:, 0].astype(int)]

    def objective(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.asarray(j)[x[:, 0].astype(int)]

    def objective_and_violation(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return objective(x, y), violation(x, y)

    return SimpleNamespace(objective_and_violation=objective_and_violation,
                           settings=SimpleNamespace(feasibility_tol=1e-3))


def test_feasible_candidates_come_first_by_objective_then_the_rest_by_violation() -> None:
    problem = _scored(v=[0.5, 0.0, 2.0, 0.0, 1e-4, 0.1], j=[1.0, 7.0, 0.5, 5.0, 6.0, 9.0])
    x = np.arange(6, dtype=float).reshape(1, 6, 1)
    order = ScreenedGenerator().rank(problem, x, np.zeros((1, 1)))
    # feasible: 3 (J 5), 4 (J 6), 1 (J 7); then 5 (V 0.1), 0 (V 0.5), 2 (V 2)
    assert order.tolist() == [[3, 4, 1, 5, 0, 2]]
    by_v = ScreenedGenerator({"score": "violation"}).rank(problem, x, np.zeros((1, 1)))
    assert by_v.tolist() == [[1, 3, 4, 5, 0, 2]]  # ties in draw order


def test_a_nan_objective_ranks_last_among_the_feasible() -> None:
    problem = _scored(v=[0.0, 0.0, 0.0], j=[float("nan"), 2.0, 1.0])
    order = ScreenedGenerator().rank(problem, np.arange(3.0).reshape(1, 3, 1), np.zeros((1, 1)))
    assert order.tolist() == [[2, 1, 0]]


@pytest.mark.parametrize("name", ["tabletop", "twocar"])
def test_the_screens_one_evaluation_gives_the_problems_objective_and_violation(name: str) -> None:
    # the CasADi path (a pool) and the torch path (past SMALL_BATCH rows) agree with
    # objective() and violation(); a non-finite row: V = inf, J NaN
    from bench.problem import SMALL_BATCH

    problem = create_problem(name)
    lower, upper = problem.bounds()
    rng = np.random.default_rng(0)
    for rows in (20, SMALL_BATCH + 1):
        x = rng.uniform(lower, upper, (rows, problem.n))
        y = np.repeat(held_out_params(problem, 0, 1, "validation"), rows, axis=0)
        x[3, 5] = np.nan
        j, v = problem.objective_and_violation(x, y)
        keep = np.arange(rows) != 3
        xt, yt = torch.as_tensor(x), torch.as_tensor(y)  # torch in: the torch path
        np.testing.assert_allclose(j[keep], problem.objective(xt, yt).numpy()[keep], rtol=1e-12)
        np.testing.assert_allclose(v[keep], problem.violation(xt, yt).numpy()[keep], rtol=1e-9,
                                   atol=1e-12)
        assert v[3] == np.inf and np.isnan(j[3])
        np.testing.assert_array_equal(problem.violation(x, y), v)  # numpy in: this value


def test_a_nan_constraint_value_is_infeasible_on_both_paths() -> None:
    # CasADi's fmax(NaN, 0) is 0: V computed inside the graph called a NaN constraint
    # satisfied; V from g and h by violation_of keeps the NaN, which becomes +inf
    problem = create_problem("tabletop", {"horizon": 10})
    lower, upper = problem.bounds()
    x = np.random.default_rng(0).uniform(lower, upper, (2, problem.n))
    y = np.repeat(held_out_params(problem, 0, 1), 2, axis=0)
    nan_g = np.zeros((problem.n_ineq, 2))
    nan_g[0, 1] = np.nan
    real = problem._casadi_mapped(2)

    class NanInG:
        def __call__(self, *args):
            j, g, h = real(*args)
            return j, np.asarray(g) + nan_g, h

    problem._casadi_maps[2] = NanInG()
    try:
        _, v = problem.objective_and_violation(x, y)
        assert np.isfinite(v[0]) and v[1] == np.inf
    finally:
        del problem._casadi_maps[2]


def test_it_returns_the_best_k_of_its_base_pool_on_a_real_problem() -> None:
    problem = create_problem("tabletop", {"horizon": 10})
    y = held_out_params(problem, 0, 2)
    screened = create("generator", "screened", {"base": "uniform", "pool": 12, "fallback": ""})
    x = screened.sample(problem, y, 4, seed=3)
    assert x.shape == (2, 4, problem.n)
    # the same pool, drawn as screened draws it: its base seed is the first draw of its rng
    base_seed = int(np.random.default_rng(3).integers(0, 2**63 - 1))
    pool = create("generator", "uniform").sample(problem, y, 12, base_seed)
    for i in range(2):
        v = problem.violation(pool[i], np.repeat(y[i:i + 1], 12, axis=0))
        # uniform tabletop candidates are all infeasible: the four lowest V, in order
        np.testing.assert_array_equal(x[i], pool[i][np.argsort(v)[:4]])
    assert screened.ranks_candidates and screened.per_model_seed is False


def test_a_pool_smaller_than_k_only_orders_the_draw() -> None:
    problem = create_problem("tabletop", {"horizon": 10})
    y = held_out_params(problem, 0, 1)
    x = create("generator", "screened", {"base": "uniform", "pool": 0, "fallback": ""}).sample(
        problem, y, 5, seed=1)
    base_seed = int(np.random.default_rng(1).integers(0, 2**63 - 1))
    pool = create("generator", "uniform").sample(problem, y, 5, base_seed)
    assert sorted(map(tuple, x[0])) == sorted(map(tuple, pool[0]))


def test_a_pool_without_a_feasible_candidate_is_screened_with_the_fallbacks() -> None:
    """Only the problems whose pool holds no feasible candidate ask the fallback for a pool
    (of the same size), and the two pools are ranked together; the others keep their own."""
    problem = _scored(v=[0.5, 0.2, 0.9, 0.0, 0.3, 0.0], j=[1.0, 1.0, 1.0, 4.0, 1.0, 8.0])
    problem.name, problem.n = "scored", 1
    pools = np.array([[0, 1, 2], [3, 4, 0]], float)[..., None]   # row 0: none feasible
    asked = []

    def fallback_sample(problem, y, count, seed):
        asked.append((y.tolist(), count))
        return np.array([[5, 4, 1]], float)[..., None]

    screened = ScreenedGenerator({"base": "uniform", "pool": 3})
    screened.base = SimpleNamespace(sample=lambda problem, y, count, seed: pools,
                                    ready=lambda problem: None)
    screened.fallback = SimpleNamespace(sample=fallback_sample, ready=lambda problem: None)
    y = np.array([[10.0], [11.0]])
    x = screened._sample(problem, y, 2, np.random.default_rng(0))
    assert asked == [([[10.0]], 3)]
    # row 0: the fallback's feasible 5 first, then the union's least V (1: 0.2, then 1 again)
    assert x[:, :, 0].tolist() == [[5.0, 1.0], [3.0, 4.0]]
    screened.fallback = None  # fallback '': the pool is ranked by V alone
    assert screened._sample(problem, y, 2, np.random.default_rng(0))[0, :, 0].tolist() == [1, 0]


def test_the_fallback_is_left_out_where_it_cannot_sample(capsys) -> None:
    screened = create("generator", "screened", {"base": "uniform"})
    problem = create_problem("cartpole")  # no constraint-aware model ships for it
    assert screened.ready(problem) is None
    assert "no fallback 'guided' on 'cartpole'" in capsys.readouterr().err
    assert not screened._can_fall_back(problem)
    with pytest.raises(ConfigError, match="fallback must be another generator"):
        create("generator", "screened", {"fallback": "screened"})


def test_its_base_must_be_another_generator() -> None:
    with pytest.raises(ConfigError, match="base must be another generator"):
        create("generator", "screened", {"base": "screened"})


def test_the_default_is_guided_on_the_vanilla_model_and_a_named_base_takes_its_own() -> None:
    from generators.screened import RECIPE

    screened = create("generator", "screened")
    assert (screened.settings.base, screened.settings.pool) == ("guided", 20)
    assert screened.settings.base_settings == RECIPE
    base = screened.base.resolved(create_problem("tabletop"))  # the tuned sampler, 5 steps
    assert (base.base, base.sampler, base.steps, base.polish_steps, base.redraw,
            base.violation_backend) == ("ddpm", "dpm", 5, 100, 2, "fast")
    assert create("generator", "screened", {"base": "uniform"}).settings.base_settings == {}
    assert create("generator", "screened", {"pool": 5}).base.settings.base == "ddpm"


@pytest.mark.parametrize("name", ["tabletop", "twocar"])
def test_the_leaderboard_configs_screen_with_the_recipe_and_each_seeds_model(name: str) -> None:
    import tomllib
    from pathlib import Path

    from generators.screened import ONE_STEP, RECIPE

    config = Path(__file__).resolve().parents[1] / "leaderboards" / "configs" / f"{name}.toml"
    settings = tomllib.loads(config.read_text())["generator_settings"]["screened"]
    base = dict(settings["base_settings"])
    assert base.pop("checkpoint") == f"runs/{name}-ddpm-seed{{seed}}/best.safetensors"
    assert base == RECIPE
    assert settings["fallback_settings"] == {
        "checkpoint": f"runs/{name}-constrained-seed{{seed}}/best.safetensors",
        "violation_backend": "fast"}  # the C polish loop for the fallback's pool too
    one_step = tomllib.loads(config.read_text())["generator_settings"]["screened[one-step]"]
    base = dict(one_step["base_settings"])
    assert base.pop("checkpoint") == f"runs/{name}-distilled-seed{{seed}}/best.safetensors"
    assert base == ONE_STEP
    assert one_step["fallback_settings"] == settings["fallback_settings"]
