"""The checks every refiner must pass, by real solves: honest statuses, success checked
independently, KKT points, the known optimum of the suite's reference problem, and bad starts
answered with status ``error`` instead of a crash."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, get_args

import numpy as np

from bench.conformance.core import Skip, check
from bench.conformance.kkt import kkt_report
from bench.problem import Problem
from bench.refiner import Refiner, Status

STATUSES = set(get_args(Status))
STARTS = 3  # seeded uniform starts per solving check
TIME_LIMIT_S = 0.5  # the time_limit_s that check_time_limit solves under


@dataclass
class RefinerSubject:
    """A refiner under test and the problem it solves."""

    name: str
    make: Callable[[Mapping[str, Any] | None], Refiner]
    problem: Problem

    def __post_init__(self) -> None:
        self.refiner = self.make(None)
        self._solved: list[tuple[np.ndarray, Any]] | None = None
        self.hangs = False  # a solve was stopped past its time limit: solve nothing more

    def runnable(self) -> None:
        reason = type(self.refiner).skip()
        if reason:
            raise Skip(f"not installed here: {reason}")
        if self.hangs:
            raise Skip("not run: a solve ran on past its time limit and was stopped")

    def solving(self) -> None:
        self.runnable()
        if type(self.refiner).identity:
            raise Skip("an identity refiner does not solve")

    def starts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Seeded (y, x0): one instance and one uniform start per seed."""
        problem = self.problem
        out = []
        for seed in range(STARTS):
            rng = np.random.default_rng(seed)
            y = problem.sample_params(rng, 1)[0]
            out.append((y, rng.uniform(*problem.bounds())))
        return out

    def solved(self) -> list[tuple[np.ndarray, Any]]:
        """(y, result) from :meth:`starts`, solved once and shared by the checks."""
        if self._solved is None:
            self._solved = [(y, self.refiner.refine(self.problem, y, x0))
                            for y, x0 in self.starts()]
        return self._solved

    def optimum(self, y: np.ndarray) -> tuple[np.ndarray, float] | None:
        """(x*, J*) where the problem knows its optimum in closed form, else None."""
        known = getattr(self.problem, "optimum", None)
        return known(y) if callable(known) else None


@check("refiner")
def check_describe(subject: RefinerSubject) -> None:
    """describe() names the refiner and lists every setting with its default."""
    info = subject.refiner.describe()
    assert info["name"] == subject.refiner.name
    settings = set(type(subject.refiner.settings).model_fields)
    assert set(info["settings"]) == settings, f"describe() lists {sorted(info['settings'])}"
    if subject.name and subject.refiner.name != subject.name:
        raise AssertionError(f"registered as '{subject.name}', name says "
                             f"'{subject.refiner.name}'")


@check("refiner")
def check_time_limit(subject: RefinerSubject) -> None:
    """A solve under time_limit_s = 0.5 ends within the grace a run allows past it
    (time_limit_grace_s, 5 s).

    A refiner that ignores its own limit holds a run's worker until the run stops it, and
    its rows say time_limit, whatever it found. The solve runs in a forked process, stopped
    (SIGKILL) at the limit plus the grace, so a refiner that blocks signals cannot hang the
    suite; the solver is built before, untimed, as a run builds it before its solves."""
    import multiprocessing
    import sys
    import time

    from bench.running.config import RunConfig

    subject.runnable()
    if "time_limit_s" not in type(subject.refiner.settings).model_fields:
        raise Skip("its settings have no time_limit_s")
    if "fork" not in multiprocessing.get_all_start_methods():
        raise Skip("needs fork() to stop a solve that runs on")
    grace = RunConfig.model_fields["time_limit_grace_s"].default
    refiner = subject.make({"time_limit_s": TIME_LIMIT_S})
    refiner.prepare(subject.problem)
    y, x0 = subject.starts()[0]
    sys.stdout.flush()  # a forked child would write what is buffered a second time
    sys.stderr.flush()
    child = multiprocessing.get_context("fork").Process(
        target=refiner.refine, args=(subject.problem, y, x0), daemon=True)
    start = time.monotonic()
    child.start()
    child.join(TIME_LIMIT_S + grace)
    elapsed = time.monotonic() - start
    if child.is_alive():
        child.kill()
        child.join()
        subject.hangs = True
        raise AssertionError(f"a solve under time_limit_s={TIME_LIMIT_S} was still running "
                             f"{elapsed:.1f} s later (stopped): the refiner ignores its time "
                             "limit")
    assert child.exitcode == 0, f"the timed solve ended its process (exit code " \
        f"{child.exitcode})"


@check("refiner")
def check_bad_starts(subject: RefinerSubject) -> None:
    """A start with NaN or of the wrong length is status 'error', not a crash."""
    subject.runnable()
    problem = subject.problem
    y, x0 = subject.starts()[0]
    x_nan = x0.copy()
    x_nan[len(x0) // 2] = np.nan
    for bad, words in ((x_nan, "non-finite"), (x0[:-1], f"needs {problem.n}")):
        result = subject.refiner.refine(problem, y, bad)
        assert result.status == "error" and not result.success, \
            f"a bad start gave status {result.status}, success {result.success}"
        assert words in result.message, f"message {result.message!r} lacks {words!r}"


@check("refiner")
def check_outcomes(subject: RefinerSubject) -> None:
    """Every solve ends in the fixed status taxonomy; success means converged and the
    problem's own V below tolerance; J is the problem's objective at the returned x."""
    subject.runnable()
    problem = subject.problem
    objective = problem.symbolic().functions["objective"]
    for i, (y, result) in enumerate(subject.solved()):
        assert result.status in STATUSES, f"start {i}: status {result.status!r}"
        assert result.x.shape == (problem.n,), f"start {i}: x has shape {result.x.shape}"
        assert result.solve_time_s >= 0 and result.iterations >= 0
        violation = problem.violation_casadi(result.x, y)
        assert result.success == (result.status == "converged"
                                  and violation < problem.settings.feasibility_tol), \
            f"start {i}: success {result.success} with status {result.status}, V {violation:.3g}"
        if np.all(np.isfinite(result.x)):
            expected = float(objective(result.x, y))
            assert np.isclose(result.objective, expected, rtol=1e-9, atol=1e-12), \
                f"start {i}: objective {result.objective} is not J(x) = {expected}"


@check("refiner")
def check_converges(subject: RefinerSubject) -> None:
    """From uniform starts it reaches KKT points (checked with multipliers recomputed from
    CasADi); on the reference problem every start reaches the closed-form optimum."""
    subject.solving()
    problem = subject.problem
    solved = subject.solved()
    successes = [(y, r) for y, r in solved if r.success]
    known = subject.optimum(solved[0][0]) is not None
    if known:
        failed = [f"{r.status} ({r.message})" for _, r in solved if not r.success]
        assert not failed, f"{len(failed)} of {len(solved)} starts failed on a convex " \
            f"problem: {failed[0]}"
    assert successes, f"none of {len(solved)} uniform starts succeeded: " \
        + "; ".join(f"{r.status} ({r.message})" for _, r in solved)
    for y, result in successes:
        report = kkt_report(problem, result.x, y)
        assert report.ok(), f"a success is no KKT point: {report}"
        optimum = subject.optimum(y)
        if optimum is not None:
            x_star, j_star = optimum
            assert np.isclose(result.objective, j_star, rtol=1e-6), \
                f"J = {result.objective:.10g}, the optimum is {j_star:.10g}"
            gap = np.abs(result.x - x_star).max()
            assert gap < 1e-4 * max(1.0, np.abs(x_star).max()), \
                f"x is {gap:.3g} from the optimum"


@check("refiner")
def check_stays_at_solution(subject: RefinerSubject) -> None:
    """Started at a solution it succeeds there, with the same objective (1e-6 relative)."""
    subject.solving()
    problem = subject.problem
    anchors = []
    for y, result in subject.solved():
        optimum = subject.optimum(y)
        if optimum is not None:
            anchors.append((y, *optimum))
        elif result.success:
            anchors.append((y, result.x, result.objective))
    if not anchors:
        raise Skip("no solution to start from (no start succeeded)")
    for y, x_star, j_star in anchors:
        result = subject.refiner.refine(problem, y, x_star)
        assert result.success, f"started at a solution: {result.status} ({result.message})"
        assert np.isclose(result.objective, j_star, rtol=1e-6, atol=1e-9), \
            f"started at J = {j_star:.10g}, ended at {result.objective:.10g}"


@check("refiner")
def check_identity(subject: RefinerSubject) -> None:
    """An identity refiner returns the candidate unchanged; success = V below tolerance."""
    subject.runnable()
    if not type(subject.refiner).identity:
        raise Skip("not an identity refiner")
    problem = subject.problem
    y, x0 = subject.starts()[0]
    result = subject.refiner.refine(problem, y, x0)
    assert np.array_equal(result.x, x0), "the candidate came back changed"
    violation = problem.violation_casadi(x0, y)
    assert result.success == (violation < problem.settings.feasibility_tol)
