"""What the problem checks are run on (:mod:`bench.conformance.problems`): the problem under
test, random candidates in its box, and the comparison every check uses."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from bench.problem import Problem

TOL = 1e-9  # CasADi against torch in float64, and one transcription against the other


@dataclass
class ProblemSubject:
    """A problem under test: how to build it (with other settings too) and how hard to try."""

    name: str
    make: Callable[[Mapping[str, Any] | None], Problem]
    registered: bool = True
    draws: int = 3  # seeded random draws in the checks that sample candidates
    sampler_rows: int = 1024  # rows the sampler check draws, over four seeds

    @cached_property
    def problem(self) -> Problem:
        return self.make(None)


def candidates(problem: Problem, rng: np.random.Generator, m: int,
               spread: float = 1.0) -> np.ndarray:
    """Random points in (and, with spread > 1, around) the box bounds."""
    lower, upper = problem.bounds()
    mid, half = (lower + upper) / 2, (upper - lower) / 2 * spread
    return rng.uniform(mid - half, mid + half, size=(m, problem.n))


def assert_close(actual: Any, expected: Any, what: str, tol: float = TOL) -> None:
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    gap = np.abs(actual - expected)
    bound = tol + tol * np.abs(expected)
    bad = ~(gap <= bound)
    if bad.any():
        i = np.unravel_index(int(np.argmax(np.where(bad, gap, -1))), gap.shape)
        raise AssertionError(f"{what}: {int(bad.sum())} of {gap.size} entries differ by more "
                             f"than {tol:g} (relative); the worst at {tuple(map(int, i))}: "
                             f"{actual[i]!r} against {expected[i]!r}")


def is_ocp(problem: Problem) -> bool:
    from bench.ocp import OptimalControlProblem

    return isinstance(problem, OptimalControlProblem)
