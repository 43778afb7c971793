"""Checks every registered refiner must pass, on both built-in problems (real solves).

A refiner whose ``skip()`` gives a reason (an optional dependency missing) is skipped with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench import registry
from bench.conformance.kkt import kkt_report
from tests.conftest import seeded_instance

PROBLEMS = ("tabletop", "twocar")
# Seeded instances; from uniform starts about 60% of tabletop instances converge (the paper's
# SNOPT: 62%), so the test asks for half of these and checks every success independently.
SEEDS = (0, 4, 5, 6)
SOLVING = [name for name in registry.names("refiner") if name != "none"]


def _refiner(name: str, **settings):
    cls = registry.plugin_class("refiner", name)
    reason = cls.skip()
    if reason:
        pytest.skip(f"{name}: {reason}")
    return cls(settings or None)


@pytest.fixture(scope="module")
def problems():
    return {name: registry.create_problem(name) for name in PROBLEMS}


@pytest.fixture(scope="module")
def reference(problems):
    """IPOPT's solutions from the seeded uniform starts (the cross-check's anchor), solved
    tighter than the default so that its interior-point offset from active bounds stays well
    below the 1e-6 comparison."""
    ipopt = _refiner("ipopt", tol=1e-9, constr_viol_tol=1e-9)
    out = {}
    for name, problem in problems.items():
        for seed in SEEDS:
            y, x0 = seeded_instance(problem, seed)
            out[name, seed] = (y, ipopt.refine(problem, y, x0))
    return out


@pytest.mark.parametrize("pname", PROBLEMS)
@pytest.mark.parametrize("refiner_name", SOLVING)
def test_uniform_starts_converge_to_kkt_points(problems, refiner_name, pname):
    problem = problems[pname]
    refiner = _refiner(refiner_name)
    successes = 0
    for seed in SEEDS:
        y, x0 = seeded_instance(problem, seed)
        result = refiner.refine(problem, y, x0)
        assert result.status in ("converged", "infeasible", "max_iter", "time_limit",
                                 "diverged", "error")
        assert result.solve_time_s > 0 and result.iterations > 0
        if not result.success:
            continue
        successes += 1
        assert result.violation < problem.settings.feasibility_tol
        assert result.objective == pytest.approx(problem.objective(result.x[None], y)[0])
        report = kkt_report(problem, result.x, y)
        assert report.ok(), f"seed {seed}: {report}"
    assert successes >= len(SEEDS) // 2, f"{successes}/{len(SEEDS)} uniform starts succeeded"


@pytest.mark.parametrize("pname", PROBLEMS)
@pytest.mark.parametrize("refiner_name", SOLVING)
def test_started_at_a_solution_stays_there(problems, reference, refiner_name, pname):
    problem = problems[pname]
    refiner = _refiner(refiner_name)
    checked = 0
    for seed in SEEDS:
        y, anchor = reference[pname, seed]
        if not anchor.success:
            continue
        result = refiner.refine(problem, y, anchor.x)
        assert result.success, f"seed {seed}: {result.status} {result.message}"
        assert result.objective == pytest.approx(anchor.objective, rel=1e-6)
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize("refiner_name", SOLVING)
def test_wall_time_limit_is_honoured(problems, refiner_name):
    """A solve that needs many iterations stops at its wall-time limit with that status, after
    fewer iterations than it takes unlimited. How long past the limit it stops is a timing,
    which no test asserts (a loaded machine stretches it); benchmarks measure it."""
    problem = problems["twocar"]
    limit = 0.05
    y, x0 = seeded_instance(problem, 0)
    unlimited = _refiner(refiner_name, max_iter=100_000)
    unlimited.prepare(problem)
    full = unlimited.refine(problem, y, x0)
    refiner = _refiner(refiner_name, time_limit_s=limit, max_iter=100_000)
    refiner.prepare(problem)  # the build is not part of the limit
    result = refiner.refine(problem, y, x0)
    assert result.status == "time_limit", (result.status, result.message)
    assert not result.success
    assert result.solve_time_s + 1e-3 >= limit
    assert result.iterations < full.iterations, (result.iterations, full.iterations)


@pytest.mark.parametrize("refiner_name", registry.names("refiner"))
def test_bad_starts_are_errors_not_crashes(problems, refiner_name):
    problem = problems["tabletop"]
    refiner = _refiner(refiner_name)
    y, x0 = seeded_instance(problem, 0)
    x_nan = x0.copy()
    x_nan[5] = np.nan
    for bad, words in ((x_nan, "non-finite"), (x0[:-1], "needs 161")):
        result = refiner.refine(problem, y, bad)
        assert result.status == "error" and not result.success
        assert words in result.message


def test_none_returns_the_candidate(problems):
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, 0)
    result = registry.plugin_class("refiner", "none")().refine(problem, y, x0)
    np.testing.assert_array_equal(result.x, x0)
    assert result.violation == pytest.approx(problem.violation(x0[None], y)[0])
    assert result.success == (result.violation < 1e-3)
