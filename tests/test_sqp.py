"""The SQP refiner: its two QP backends agree, it converges to KKT points, its QP is set up once
per problem and updated in place, and bad starts do not crash it (real solves, small sizes)."""

from __future__ import annotations

import numpy as np
import pytest

from bench import registry
from bench.conformance.kkt import kkt_report
from refiners.sqp import CvxpyQp, OsqpQp, SqpRefiner, evaluate
from tests.conftest import seeded_instance


@pytest.fixture(scope="module")
def problems():
    return {name: registry.create_problem(name) for name in ("tabletop", "twocar")}


@pytest.fixture(scope="module")
def solutions(problems):
    """An SQP solution of tabletop and twocar, seed 0, from a uniform start."""
    refiner = SqpRefiner()
    out = {}
    for name, problem in problems.items():
        y, x0 = seeded_instance(problem, 0)
        out[name] = (y, x0, refiner.refine(problem, y, x0))
    return out


def test_registered_under_its_name():
    assert registry.plugin_class("refiner", "sqp") is SqpRefiner
    assert SqpRefiner.name == "sqp" and SqpRefiner.description


@pytest.mark.parametrize("name", ["tabletop", "twocar"])
def test_uniform_start_converges_to_a_kkt_point(problems, solutions, name):
    problem = problems[name]
    y, _, result = solutions[name]
    assert result.status == "converged", result.message
    assert result.success and result.violation < problem.settings.feasibility_tol
    assert result.objective == pytest.approx(problem.objective(result.x[None], y)[0])
    report = kkt_report(problem, result.x, y)
    assert report.ok(), report


def test_osqp_and_cvxpy_backends_give_the_same_step(problems, solutions):
    """One QP at a fixed iterate near a tabletop solution, solved both ways."""
    problem = problems["tabletop"]
    y, _, result = solutions["tabletop"]
    x = result.x.copy()
    x[1:] += np.random.default_rng(1).normal(0.0, 0.05, x.size - 1)
    refiner = SqpRefiner()
    built = refiner.build(problem)
    state = refiner.start(problem, built, y, problem.clip(x))
    point = evaluate(built.model, state.w, y)
    qp = refiner.subproblem(built, point, y, state, eps=1e-9, time_limit=10.0)
    m = built.model
    direct = OsqpQp(m.P, m.A).solve(qp)
    through_cvxpy = CvxpyQp(m.P, m.A).solve(qp)
    assert direct.status == through_cvxpy.status == "solved"
    assert np.abs(direct.d).max() > 1e-3  # a real step, not the trivial one
    np.testing.assert_allclose(direct.d, through_cvxpy.d, atol=1e-4)
    np.testing.assert_allclose(direct.lam, through_cvxpy.lam, atol=1e-3)


def test_a_loose_qp_is_accepted_only_when_its_own_kkt_residual_is_small(problems, solutions):
    """ADMM at eps 1e-2 then polishing: the step taken passes the QP's KKT test at qp.accept
    (checked here with the solver's residual and against a tight solve)."""
    from dataclasses import replace

    problem = problems["tabletop"]
    y, _, result = solutions["tabletop"]
    x = result.x.copy()
    x[1:] += np.random.default_rng(1).normal(0.0, 0.05, x.size - 1)
    refiner = SqpRefiner()
    built = refiner.build(problem)
    state = refiner.start(problem, built, y, problem.clip(x))
    point = evaluate(built.model, state.w, y)
    m = built.model
    tight = OsqpQp(m.P, m.A).solve(refiner.subproblem(built, point, y, state, eps=1e-9,
                                                      time_limit=10.0))
    qp = replace(refiner.subproblem(built, point, y, state, eps=1e-2, time_limit=10.0),
                 accept=1e-8, retries=4, eps_min=1e-6)
    solver = OsqpQp(m.P, m.A)
    loose = solver.solve(qp)
    assert loose.status == "solved"
    assert solver.residual(qp, loose.d, loose.lam) <= 1e-8
    np.testing.assert_allclose(loose.d, tight.d, atol=1e-5)
    assert solver.residual(qp, loose.d + 1e-3, loose.lam) > 1e-5  # the test has teeth
    assert solver.residual(qp, loose.d, -loose.lam) > 1e-5


def test_cvxpy_backend_solves_too(problems, solutions):
    problem = problems["tabletop"]
    y, _, anchor = solutions["tabletop"]
    result = SqpRefiner({"qp_backend": "cvxpy"}).refine(problem, y, anchor.x)
    assert result.success, result.message
    assert result.objective == pytest.approx(anchor.objective, rel=1e-6)


def test_qp_is_set_up_once_per_problem_and_updated_in_place(problems, solutions, monkeypatch):
    import osqp

    calls = {"setup": 0, "update": 0}
    setup, update = osqp.OSQP.setup, osqp.OSQP.update

    def counting_setup(self, *args, **kwargs):
        calls["setup"] += 1
        return setup(self, *args, **kwargs)

    def counting_update(self, *args, **kwargs):
        calls["update"] += 1
        return update(self, *args, **kwargs)

    monkeypatch.setattr(osqp.OSQP, "setup", counting_setup)
    monkeypatch.setattr(osqp.OSQP, "update", counting_update)
    problem = problems["tabletop"]
    y, _, anchor = solutions["tabletop"]
    refiner = SqpRefiner()
    first = refiner.refine(problem, y, anchor.x)
    after_first = dict(calls)
    x = problem.clip(anchor.x + np.random.default_rng(2).normal(0.0, 0.05, anchor.x.size))
    second = refiner.refine(problem, y, x)
    assert first.success and second.success
    assert 1 <= after_first["setup"] <= 2  # the QP and its elastic form, in build
    assert calls["setup"] == after_first["setup"]  # no new set-up for the second solve
    assert calls["update"] - after_first["update"] >= second.iterations  # values in place
    refiner.refine(problems["twocar"], *solutions["twocar"][:2])
    assert calls["setup"] == 2 * after_first["setup"]  # a new problem gets its own


def test_a_solve_does_not_depend_on_the_solves_before_it(problems):
    """The QP solvers are reused from solve to solve (above), and each solve starts from their
    state right after set-up: the same start gives the same x, bit for bit, on a fresh refiner
    and after other solves (before, two-car solves ended up to 1e-8 apart, so a run's SQP rows
    depended on which solves each worker had done first)."""
    problem = problems["twocar"]
    y, x0 = seeded_instance(problem, 2)
    fresh = SqpRefiner().refine(problem, y, x0)
    used = SqpRefiner()
    for seed in (0, 1):
        used.refine(problem, *seeded_instance(problem, seed))
    again = used.refine(problem, y, x0)
    assert fresh.status == again.status and fresh.iterations == again.iterations
    assert np.array_equal(fresh.x, again.x), np.abs(fresh.x - again.x).max()


def test_started_at_its_solution_it_stays(problems, solutions):
    problem = problems["twocar"]
    y, _, anchor = solutions["twocar"]
    result = SqpRefiner().refine(problem, y, anchor.x)
    assert result.success and result.iterations <= 5
    assert result.objective == pytest.approx(anchor.objective, rel=1e-6)


@pytest.mark.parametrize("settings", [{"hessian": "bfgs"}, {"transcription": "single_shooting"},
                                      {"elastic_equalities": "always"}])
def test_other_settings_converge_from_a_perturbed_solution(problems, solutions, settings):
    problem = problems["tabletop"]
    y, _, anchor = solutions["tabletop"]
    x = problem.clip(anchor.x + np.random.default_rng(3).normal(0.0, 0.02, anchor.x.size))
    result = SqpRefiner({**settings, "time_limit_s": 20.0}).refine(problem, y, x)
    assert result.success, result.message
    assert kkt_report(problem, result.x, y).ok()


def test_bad_starts_are_errors_or_honest_failures(problems):
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, 0)
    refiner = SqpRefiner({"max_iter": 20})
    bad = x0.copy()
    bad[3] = np.nan
    assert refiner.refine(problem, y, bad).status == "error"
    far = refiner.refine(problem, y, np.full(problem.n, 1e3))  # far outside the box: clipped
    assert far.status in ("converged", "infeasible", "max_iter", "time_limit", "diverged",
                          "error")
    lower, upper = problem.bounds()
    assert np.all(far.x >= lower) and np.all(far.x <= upper)


def test_settings_are_validated():
    from bench.errors import ConfigError

    with pytest.raises(ConfigError):
        SqpRefiner({"qp_backend": "gurobi"})
    with pytest.raises(ConfigError):
        SqpRefiner({"no_such_setting": 1})


def test_converges_on_the_cartpole_from_perturbed_optima():
    """Issue 14: SQP used to stop at max_iter near the cart-pole's optimum (a shift delta ~ 1-6
    damped every step, the l1 merit rejected full steps); now it converges in a few steps."""
    problem = registry.create_problem("cartpole")
    ipopt = registry.create("refiner", "ipopt")
    sqp = SqpRefiner()
    for seed in range(3):
        rng = np.random.default_rng(200 + seed)
        y = problem.sample_params(rng, 1)[0]
        anchor = ipopt.refine(problem, y, rng.uniform(*problem.bounds()))
        assert anchor.success
        start = problem.clip(anchor.x + rng.normal(0.0, 0.05, problem.n))
        result = sqp.refine(problem, y, start)
        assert result.success, (seed, result.status, result.message)
        assert result.iterations <= 30, result.iterations
        assert result.objective == pytest.approx(anchor.objective, rel=1e-5)
        assert kkt_report(problem, result.x, y).ok()


def test_an_inconsistent_first_qp_on_the_cartpole_is_solved_elastically():
    """Issue 14: from some uniform starts the cart-pole's linearised terminal equalities are out
    of reach of the boxed controls, so the first QP is infeasible; its elastic form relaxed only
    the inequalities, stayed infeasible and SQP stopped with 'error' at iteration 1 (4 of 50
    held-out starts). Such a QP is now solved with the equalities relaxed too (h + Jh d = p - q)."""
    from bench import seeds
    from refiners.sqp.qp import elastic

    problem = registry.create_problem("cartpole")
    y = seeds.held_out_params(problem, 1, 1)[0]
    rng = np.random.default_rng(seeds.start_seed(seeds.TEST, 1, 0, 0))
    x0 = rng.uniform(*problem.bounds())
    refiner = SqpRefiner()
    built = refiner.build(problem)
    m = built.model
    state = refiner.start(problem, built, y, x0)
    point = evaluate(m, state.w, y)
    qp = refiner.subproblem(built, point, y, state, 1e-3, 10.0)
    assert built.qp.solve(qp).status == "infeasible"
    assert built.elastic.solve(elastic(m, qp, state.nu_e)).status == "infeasible"
    res, level = refiner.step(built, point, qp, state)
    assert level == 2 and res.status == "solved"
    relaxed = built.elastic_all.solve(elastic(m, qp, state.nu_e, equalities=True))
    assert relaxed.status == "solved"
    d, p, q = np.split(relaxed.d, [m.n, m.n + m.n_ineq])[0], *np.split(
        relaxed.d[m.n + m.n_ineq:], 2)
    assert min(p.min(), q.min()) >= -1e-6 and (p + q).max() > 1e-3  # some equality relaxed
    ad = m.jac.mv(point.Ax, d)
    assert np.abs(point.h + ad[:m.n_eq] - (p - q)).max() < 1e-3
    for each in (refiner, SqpRefiner({"elastic_equalities": "always"})):
        result = each.refine(problem, y, x0)
        assert result.status == "converged", result.message
        assert kkt_report(problem, result.x, y).ok()


def test_a_line_search_stuck_far_from_feasible_relaxes_every_constraint_and_goes_on():
    """Two-car, held-out uniform starts on which SQP with elastic_equalities=when_needed ended
    'infeasible' after three failed line searches (4 of 50 on the development machine: 17, 28,
    31, 49): after_failure, the default, then relaxes every constraint of an inconsistent QP
    and converges (all four there; at least one of them asked here, whatever the CPU)."""
    from bench import seeds

    assert SqpRefiner().settings.elastic_equalities == "after_failure"
    problem = registry.create_problem("twocar")
    lower, upper = problem.bounds()
    refiner = SqpRefiner()
    results = []
    for s in (17, 28):
        y = seeds.held_out_params(problem, s, 1)[0]
        x0 = np.random.default_rng(seeds.start_seed(seeds.TEST, s, 0, 0)).uniform(lower, upper)
        results.append(refiner.refine(problem, y, x0))
    assert any(r.success for r in results), [(r.status, r.message) for r in results]
    solved = next(r for r in results if r.success)
    assert kkt_report(problem, solved.x, seeds.held_out_params(problem, (17, 28)[
        results.index(solved)], 1)[0]).ok
