"""IPOPT's ``backoff``: solutions that keep a slack on every inequality (real solves).

A minimum-time optimum sits on its active constraints (every tabletop solution of the default
dataset touches the goal disc's rim and an obstacle), so a model that reproduces such data
violates them about half the time. ``backoff`` solves with g(x) <= -backoff instead."""

from __future__ import annotations

import numpy as np
import pytest

from bench.running import registry
from tests.conftest import seeded_instance

BACKOFF = 0.01


@pytest.mark.parametrize("pname", ["tabletop", "twocar"])
def test_backed_off_solutions_keep_the_slack_and_still_count_as_solutions(pname):
    problem = registry.create_problem(pname)
    plain = registry.create("refiner", "ipopt")
    backed = registry.create("refiner", "ipopt", {"backoff": BACKOFF})
    checked = 0
    for seed in (0, 4, 5, 6):
        y, x0 = seeded_instance(problem, seed)
        first = plain.refine(problem, y, x0)
        if not first.success:
            continue
        # the plain optimum touches a constraint; the backed-off one from there keeps its slack
        assert np.max(problem.inequalities(first.x[None], y[None])) > -1e-4
        second = backed.refine(problem, y, first.x)
        assert second.success, f"seed {seed}: {second.status} {second.message}"
        ineq = np.asarray(problem.inequalities(second.x[None], y[None]))[0]
        assert ineq.max() <= -BACKOFF + 1e-6, f"seed {seed}: max g {ineq.max()}"
        assert ineq.max() >= -BACKOFF - 1e-4  # still active, at the tightened bound
        assert second.violation == 0.0
        assert second.objective >= first.objective - 1e-6  # a smaller feasible set
        checked += 1
    assert checked >= 2


def test_backoff_is_refused_when_negative_and_recorded_by_a_dataset(tmp_path):
    from tests.conftest import run_bench

    result = run_bench("solve", "--problem", "tabletop", "--refiner-set", "backoff=-1")
    assert result.returncode == 2 and "backoff" in result.stderr
    assert "Traceback" not in result.stderr
    out = tmp_path / "data"
    result = run_bench("data", "--problem", "tabletop", "--problems", "2", "--starts", "1",
                       "--workers", "1", "--refiner-set", f"backoff={BACKOFF}", "--out", str(out))
    assert result.returncode == 0, result.stderr
    from bench.running import data

    assert data.read_meta(out).spec.refiner_settings["backoff"] == BACKOFF
