"""Checks every registered problem must pass (parametrised over `bench list`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ShapeError
from bench.ocp import OptimalControlProblem
from bench.running import registry

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)


def _candidates(problem, rng: np.random.Generator, m: int, spread: float = 1.0) -> np.ndarray:
    """Random points in (and, with spread > 1, around) the box bounds."""
    lower, upper = problem.bounds()
    mid, half = (lower + upper) / 2, (upper - lower) / 2 * spread
    return rng.uniform(mid - half, mid + half, size=(m, problem.n))


def test_dimensions_are_consistent(problem):
    nlp = problem.symbolic()
    lower, upper = problem.bounds()
    assert lower.shape == upper.shape == (problem.n,)
    assert np.all(lower < upper)
    assert nlp.w.shape == (problem.n, 1) and nlp.y.shape == (problem.k, 1)
    assert nlp.ineq.shape[0] == problem.n_ineq
    assert nlp.eq.shape[0] == problem.n_eq
    assert [b.start for b in problem.x_layout()] == list(
        np.cumsum([0] + [b.size for b in problem.x_layout()])[:-1]
    )


def test_violation_by_family_adds_up_to_v(problem):
    """The families the tables split V by cover every constraint once and sum to V; a
    non-finite candidate is +inf in every family."""
    rng = np.random.default_rng(3)
    y = problem.sample_params(rng, 6)
    x = _candidates(problem, rng, 6, spread=1.5)
    x[0, -1] = np.nan
    by_family = problem.violation_by_family(x, y)
    assert list(by_family) == problem.constraint_families()
    assert set(problem.constraint_families()) == {g.family for g in problem.constraint_groups()}
    total = sum(by_family.values())
    assert np.all(np.isinf(total[0])) and all(np.isinf(v[0]) for v in by_family.values())
    np.testing.assert_allclose(total[1:], problem.violation(x, y)[1:], rtol=1e-9, atol=1e-12)


def test_sampler_is_seeded_and_in_range(problem):
    a = problem.sample_params(np.random.default_rng(7), 25)
    b = problem.sample_params(np.random.default_rng(7), 25)
    c = problem.sample_params(np.random.default_rng(8), 25)
    assert a.shape == (25, problem.k)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    for j, spec in enumerate(problem.param_space()):
        assert np.all((a[:, j] >= spec.low) & (a[:, j] <= spec.high)), spec.name


@settings(max_examples=15, deadline=None)
@given(seed=SEEDS, spread=st.sampled_from([0.5, 1.0, 1.5]))
def test_casadi_and_torch_agree(problem_name, seed, spread):
    problem = registry.create_problem(problem_name)
    rng = np.random.default_rng(seed)
    y = problem.sample_params(rng, 4)
    x = _candidates(problem, rng, 4, spread)
    objective, ineq, eq = problem.evaluate(x, y)
    violation = problem.violation(x, y)
    f = problem.symbolic().functions
    for i in range(len(x)):
        np.testing.assert_allclose(float(f["objective"](x[i], y[i])), objective[i],
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(f["ineq"](x[i], y[i])).ravel(), ineq[i],
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(f["eq"](x[i], y[i])).ravel(), eq[i],
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(problem.violation_casadi(x[i], y[i]), violation[i],
                                   rtol=1e-9, atol=1e-9)


def test_violation_is_relaxed_sum_of_inequalities(problem):
    rng = np.random.default_rng(0)
    y = problem.sample_params(rng, 8)
    x = _candidates(problem, rng, 8)
    _, ineq, eq = problem.evaluate(x, y)
    relax = problem.settings.violation_relax
    expected = np.maximum(ineq - relax, 0).sum(1) + np.abs(eq).sum(1)
    np.testing.assert_allclose(problem.violation(x, y), expected, rtol=1e-12)


def test_violation_gradcheck_away_from_kinks(problem):
    rng = np.random.default_rng(1)
    y = torch.tensor(problem.sample_params(rng, 2))
    x = torch.tensor(_candidates(problem, rng, 2, spread=0.8))
    gap = (problem.inequalities(x, y) - problem.settings.violation_relax).abs().min()
    assert gap > 1e-4, "test points must lie away from the kinks of max(0, .)"
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda z: problem.violation(z, y), (x,), eps=1e-6,
                                    atol=1e-5, rtol=1e-4, fast_mode=True)


def test_float32_matches_float64(problem):
    rng = np.random.default_rng(2)
    y = problem.sample_params(rng, 16)
    x = _candidates(problem, rng, 16)
    v64 = problem.violation(torch.tensor(x), torch.tensor(y))
    v32 = problem.violation(torch.tensor(x, dtype=torch.float32),
                            torch.tensor(y, dtype=torch.float32))
    assert v32.dtype == torch.float32
    np.testing.assert_allclose(v32.numpy(), v64.numpy(), rtol=1e-3, atol=1e-3)


def test_non_finite_sample_is_infeasible_not_a_crash(problem):
    rng = np.random.default_rng(3)
    y = problem.sample_params(rng, 3)
    x = _candidates(problem, rng, 3)
    x[0, problem.n // 2] = np.nan
    x[1, 0] = np.inf
    v = problem.violation(x, y)
    assert v[0] == math.inf and v[1] == math.inf and np.isfinite(v[2])
    assert not problem.is_feasible(x, y)[:2].any()
    assert problem.violation_casadi(x[0], y[0]) == math.inf


def test_wrong_shapes_raise_clear_errors(problem):
    rng = np.random.default_rng(4)
    y = problem.sample_params(rng, 2)
    x = _candidates(problem, rng, 2)
    with pytest.raises(ShapeError, match=rf"x must have shape \(B, {problem.n}\)"):
        problem.violation(x[:, :-1], y)
    with pytest.raises(ShapeError, match="y must have shape"):
        problem.violation(x, y[:, :-1])
    with pytest.raises(ShapeError, match="y must have shape"):
        problem.violation(x, np.vstack([y, y]))
    with pytest.raises(ShapeError):
        problem.violation_casadi(x[0, :-1], y[0])
    # one y for the whole batch broadcasts
    np.testing.assert_allclose(problem.violation(x, y[0]),
                               problem.violation(x, np.vstack([y[0], y[0]])))


def test_multiple_shooting_is_the_same_nlp(problem):
    if not isinstance(problem, OptimalControlProblem):
        pytest.skip("not an optimal-control problem")
    rng = np.random.default_rng(5)
    y = problem.sample_params(rng, 3)
    x = _candidates(problem, rng, 3)
    lifted = problem.multiple_shooting()
    _, ineq, _ = problem.evaluate(x, y)
    states = problem.rollout(x, y)
    f = lifted.functions
    for i in range(len(x)):
        w = lifted.lift(x[i], y[i])
        np.testing.assert_allclose(lifted.project(w), x[i])
        np.testing.assert_allclose(w[problem.n:], states[i, 1:].reshape(-1), rtol=1e-10)
        assert np.abs(np.asarray(f["eq"](w, y[i]))).max() < 1e-10
        np.testing.assert_allclose(np.asarray(f["ineq"](w, y[i])).ravel(), ineq[i],
                                   rtol=1e-9, atol=1e-9)
        assert float(f["objective"](w, y[i])) == pytest.approx(x[i, 0])


@pytest.mark.parametrize("transcription", ["single_shooting", "multiple_shooting"])
def test_every_transcription_maps_x_to_w_and_back(problem, transcription):
    """Problem.nlp is the only way a refiner reaches an NLP: its lift and project carry a
    candidate into w and back unchanged, whichever transcription (single shooting: w = x)."""
    rng = np.random.default_rng(6)
    y = problem.sample_params(rng, 1)[0]
    x = _candidates(problem, rng, 1)[0]
    nlp = problem.nlp(transcription)
    w = nlp.lift(x, y)
    assert w.shape == (nlp.w.shape[0],) and nlp.lower.shape == nlp.upper.shape == w.shape
    assert nlp.lifted == (w.size > problem.n)
    np.testing.assert_array_equal(nlp.project(w), x)
    if not nlp.lifted:
        assert nlp is problem.symbolic()


def test_describe_has_the_documented_keys(problem):
    info = problem.describe()
    for key in ("name", "n", "k", "x_layout", "integrator", "horizon", "bounds", "settings"):
        assert key in info
    assert info["n"] == problem.n and info["k"] == problem.k
    assert sum(b["size"] for b in info["x_layout"]) == problem.n


def test_registered_under_its_own_name(problem_name, problem):
    assert problem.name == problem_name
    assert problem.description
    if isinstance(problem, OptimalControlProblem):
        assert problem.nx == len(problem.state_names) > 0
        assert problem.nu == len(problem.control_names) > 0


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_tensor_rollout_matches_component_path_and_casadi(problem_name, integrator):
    """The batched (B, nx) rollout that V uses is the same mathematics as the component-wise
    expressions CasADi sees, for either integrator."""
    from bench.problem import Problem

    base = registry.create_problem(problem_name)
    if not isinstance(base, OptimalControlProblem):
        pytest.skip("not an optimal-control problem")
    problem = registry.create_problem(problem_name, {"integrator": integrator})
    assert problem._vectorised()
    rng = np.random.default_rng(11)
    y = problem.sample_params(rng, 5)
    x = _candidates(problem, rng, 5)
    xt, yt = torch.tensor(x), torch.tensor(y)
    fast = problem._evaluate_torch(xt, yt)
    slow = Problem._evaluate_torch(problem, xt, yt)
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-11, atol=1e-11)
    ineq = problem.symbolic().functions["ineq"]
    for i in range(len(x)):
        np.testing.assert_allclose(np.asarray(ineq(x[i], y[i])).ravel(), fast[1][i].numpy(),
                                   rtol=1e-9, atol=1e-9)


def test_a_subclass_that_overrides_step_keeps_its_own_step():
    from problems.twocar import TwoCar

    calls = []

    class Counted(TwoCar):
        def step(self, s, u, y, dt, ops):
            calls.append(1)
            return super().step(s, u, y, dt, ops)

    problem, reference = Counted(), TwoCar()
    assert not problem._vectorised()
    rng = np.random.default_rng(2)
    y = problem.sample_params(rng, 3)
    x = _candidates(problem, rng, 3)
    np.testing.assert_allclose(problem.violation(x, y), reference.violation(x, y), rtol=1e-11)
    np.testing.assert_allclose(problem.rollout(x, y), reference.rollout(x, y), rtol=1e-11)
    assert len(calls) == 2 * problem.horizon
