"""Every registered problem passes the shipped conformance suite (bench.conformance, what
`bench check` runs), check by check; plus what the optimal-control API promises beyond it."""

from __future__ import annotations

import warnings
from functools import cache

import numpy as np
import pytest
import torch

from bench import registry
from bench.conformance import ReferenceTransfer, check_plugin, checks, run_check
from bench.conformance.problems import ProblemSubject, candidates
from bench.errors import ConfigError
from bench.ocp import OptimalControlProblem

PROBLEM_CHECKS = checks("problem")


@cache
def _subject(name: str) -> ProblemSubject:
    """One subject per problem for the whole session (its NLPs are built once)."""
    cls = registry.plugin_class("problem", name)
    return ProblemSubject(name=name, make=lambda extra: cls(extra or None), draws=2,
                          sampler_rows=64)


@pytest.mark.parametrize("check", PROBLEM_CHECKS, ids=lambda c: c.name)
def test_problem_passes_the_shipped_check(problem_name, check):
    result = run_check(check, _subject(problem_name))
    if result.outcome == "skipped":
        pytest.skip(result.message)
    assert result.outcome == "passed", f"{check.name}: {result.message}"


def test_the_reference_problem_passes_every_check_from_its_class():
    report = check_plugin("problem", ReferenceTransfer)
    assert report.ok, [(r.check, r.message) for r in report.results if r.outcome != "passed"]
    # not registered, and it declares no symmetries
    assert {r.check for r in report.results if r.outcome == "skipped"} == {"registered",
                                                                          "symmetries"}


# ---- an equality-constrained toy problem (the suite's reference problem) ---------------------
@pytest.fixture(scope="module")
def reference():
    return ReferenceTransfer()


def test_reference_layout_fixed_final_time_and_equalities(reference):
    """Fixed T: x = (u^1, ..., u^N) only; equalities at nodes 1..N and at the final node."""
    assert reference.fixed_final_time and reference.n == reference.horizon * reference.nu
    assert [b.name for b in reference.x_layout()] == ["u"]
    assert reference.final_time(np.zeros(reference.n)) == 1.0
    assert reference.n_eq == reference.horizon + 2
    assert reference.n_ineq == 2 * (reference.horizon + 1)
    assert "fixed" in reference.describe()["final_time"]


def test_reference_torch_casadi_and_both_transcriptions_agree(reference):
    """CasADi = torch to 1e-9 for J, g, h and V; multiple shooting keeps every equality and
    has the same objective as the problem's own."""
    rng = np.random.default_rng(0)
    y = reference.sample_params(rng, 4)
    x = candidates(reference, rng, 4)
    objective, ineq, eq = reference.evaluate(x, y)
    single, lifted = reference.nlp("single_shooting"), reference.nlp("multiple_shooting")
    assert lifted.n_problem_eq == reference.n_eq == eq.shape[1]
    for i in range(len(x)):
        fs, fl = single.functions, lifted.functions
        w = lifted.lift(x[i], y[i])
        np.testing.assert_allclose(float(fs["objective"](x[i], y[i])), objective[i], rtol=1e-9)
        np.testing.assert_allclose(float(fl["objective"](w, y[i])), objective[i], rtol=1e-9)
        np.testing.assert_allclose(np.asarray(fs["eq"](x[i], y[i])).ravel(), eq[i], rtol=1e-9,
                                   atol=1e-9)
        h = np.asarray(fl["eq"](w, y[i])).ravel()
        np.testing.assert_allclose(h[:reference.n_eq], eq[i], rtol=1e-9, atol=1e-9)
        assert np.abs(h[reference.n_eq:]).max() < 1e-12  # defects of the lifted start
        np.testing.assert_allclose(np.asarray(fl["ineq"](w, y[i])).ravel(), ineq[i], rtol=1e-9,
                                   atol=1e-9)
        np.testing.assert_allclose(reference.violation_casadi(x[i], y[i]),
                                   reference.violation(x[i:i + 1], y[i])[0], rtol=1e-9,
                                   atol=1e-12)


def test_running_cost_is_the_integral_of_u_squared(reference):
    """J = sum_i |F^i|^2 dt exactly (zero-order hold, RK4 quadrature), torch and CasADi."""
    rng = np.random.default_rng(1)
    y = reference.sample_params(rng, 3)
    x = candidates(reference, rng, 3)
    dt = 1.0 / reference.horizon
    expected = (x**2).sum(axis=1) * dt
    np.testing.assert_allclose(reference.objective(x, y), expected, rtol=1e-12)
    f = reference.symbolic().functions["objective"]
    np.testing.assert_allclose([float(f(x[i], y[i])) for i in range(3)], expected, rtol=1e-12)


def test_the_closed_form_optimum_is_feasible_and_stationary(reference):
    from bench.conformance.kkt import kkt_report

    y = reference.sample_params(np.random.default_rng(2), 1)[0]
    x_star, j_star = reference.optimum(y)
    assert reference.violation(x_star[None], y)[0] == 0.0
    assert np.abs(reference.equalities(x_star[None], y)).max() < 1e-12
    assert reference.objective(x_star[None], y)[0] == pytest.approx(j_star, rel=1e-12)
    assert kkt_report(reference, x_star, y).ok()


def test_equalities_are_relaxed_like_inequalities(reference):
    """V has max(0, |h| - r): an equality off by less than r costs nothing, by more costs
    the excess."""
    y = reference.sample_params(np.random.default_rng(3), 1)[0]
    x_star, _ = reference.optimum(y)
    relax = reference.settings.violation_relax
    # scale the optimum: p_x,N = d becomes (1 + e) d, so h_N = e d (the other rows stay 0)
    for e, expected in ((0.5 * relax / y[0], 0.0), (3 * relax / y[0], 2 * relax)):
        v = reference.violation((1 + e) * x_star[None], y)[0]
        assert v == pytest.approx(expected, abs=1e-9)


def test_an_override_of_expressions_keeps_its_equalities_in_multiple_shooting():
    """A problem that adds an equality by overriding expressions() (issue 14, point 4): the
    lifted NLP keeps it (it was silently dropped)."""

    class Extra(ReferenceTransfer):
        def expressions(self, x, y, ops):
            objective, ineq, eq = super().expressions(x, y, ops)
            return objective, ineq, [*eq, x[0] - x[1]]

    problem = Extra()
    lifted = problem.nlp("multiple_shooting")
    assert lifted.n_problem_eq == problem.symbolic().eq.shape[0] == problem.n_eq + 1
    x = candidates(problem, np.random.default_rng(4), 1)[0]
    y = problem.sample_params(np.random.default_rng(4), 1)[0]
    h = np.asarray(lifted.functions["eq"](lifted.lift(x, y), y)).ravel()
    assert h[lifted.n_problem_eq - 1] == pytest.approx(x[0] - x[1])


def test_free_final_time_defaults_to_minimum_time():
    """Without a running or terminal cost J = t, x[0] is t, and t_min < t_max is required."""

    class Free(ReferenceTransfer):
        terminal_cost = OptimalControlProblem.terminal_cost
        running_cost = OptimalControlProblem.running_cost
        cost_formula = OptimalControlProblem.cost_formula

    problem = Free({"final_time": None, "t_min": 0.5, "t_max": 2.0})
    assert not problem.fixed_final_time and problem.n == 1 + problem.horizon * problem.nu
    x = candidates(problem, np.random.default_rng(5), 3)
    y = problem.sample_params(np.random.default_rng(5), 3)
    np.testing.assert_allclose(problem.objective(x, y), x[:, 0])
    assert problem.cost_formula() == "J = t (minimum final time)"
    with pytest.raises(ConfigError, match="t_min and t_max"):
        Free({"final_time": None})


def test_the_old_forms_of_dynamics_and_cost_still_work():
    """Plugins written before issue 14: dynamics(s, u, ops) and cost(t, s, y, ops)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")

        class Old(ReferenceTransfer):
            def dynamics(self, s, u, ops):
                return [s[2], s[3], u[0], u[1]]

            def cost(self, t, s_final, y, ops):
                return 2.0 * t

    assert {str(w.message).split(" is ")[0] for w in caught} >= {"Old.dynamics(s, u, ops)",
                                                                 "Old.cost"}
    problem = Old()
    rng = np.random.default_rng(6)
    x, y = candidates(problem, rng, 2), problem.sample_params(rng, 2)
    expected = 2.0 + (x**2).sum(axis=1) / problem.horizon
    np.testing.assert_allclose(problem.objective(x, y), expected, rtol=1e-12)


def test_a_group_relaxation_is_used_by_v(problem_name):
    """V relaxes each row by its group's own relax where one is set (the quadrotor's 0.02
    goal, 0.01 obstacles), else by violation_relax."""
    problem = _subject(problem_name).problem
    relax_g, relax_h = problem.relaxations()
    expected = []
    for group in problem.constraint_groups():
        value = problem.settings.violation_relax if group.relax is None else group.relax
        expected.append((group.kind, np.full(group.count, value)))
    for kind, relax in (("ineq", relax_g), ("eq", relax_h)):
        parts = [v for k, v in expected if k == kind]
        np.testing.assert_array_equal(relax, np.concatenate(parts) if parts else np.zeros(0))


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
    x = candidates(problem, rng, 3)
    np.testing.assert_allclose(problem.violation(x, y), reference.violation(x, y), rtol=1e-11)
    np.testing.assert_allclose(problem.rollout(x, y), reference.rollout(x, y), rtol=1e-11)
    assert len(calls) == 2 * problem.horizon


def test_float32_torch_path_keeps_dtype_for_equalities(reference):
    x = torch.tensor(candidates(reference, np.random.default_rng(7), 2), dtype=torch.float32)
    y = torch.tensor(reference.sample_params(np.random.default_rng(7), 2), dtype=torch.float32)
    assert reference.equalities(x, y).dtype == torch.float32
    assert reference.violation(x, y).dtype == torch.float32
