"""Generators that fail: the wrong shape, an exception, a list, None, a ready() that raises."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.generator import Generator
from bench.problem import Problem


class _Fault(Generator):
    description = "a test generator that misbehaves"

    def _box(self, problem: Problem, m: int, per_problem: int,
             rng: np.random.Generator) -> np.ndarray:
        lower, upper = problem.bounds()
        return rng.uniform(lower, upper, size=(m, per_problem, problem.n))


class WrongShape(_Fault):
    name = "fault_shape"

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> Any:
        return np.zeros((len(y), per_problem, problem.n + 1))


class RaisesInSample(_Fault):
    name = "fault_raise"

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> Any:
        raise ValueError("fault_raise cannot sample")


class ReturnsList(_Fault):
    """Nested Python lists of the right shape: taken as the array they spell."""

    name = "fault_list"

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> Any:
        return self._box(problem, len(y), per_problem, rng).tolist()


class ReturnsNone(_Fault):
    name = "fault_none"

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> Any:
        return None


class RaisesInReady(_Fault):
    name = "fault_ready"

    def ready(self, problem: Problem) -> str | None:
        raise RuntimeError("fault_ready cannot even say whether it is ready")

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> Any:
        raise AssertionError("never reached")
