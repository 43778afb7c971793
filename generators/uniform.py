"""Uniform sampling in the problem's box bounds: the paper's baseline (Tables 1 and 2)."""

from __future__ import annotations

import numpy as np

from bench.generator import Generator
from bench.problem import Problem


class UniformGenerator(Generator):
    """x ~ U[lower, upper] independently per entry; ignores y."""

    name = "uniform"
    description = "Uniform in the box bounds of x (the paper's baseline)"
    default = True  # bench solve's start unless --init names another
    baseline = True  # what learned starts are measured against (Table 3b)

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> np.ndarray:
        lower, upper = problem.bounds()
        return rng.uniform(lower, upper, size=(len(y), per_problem, problem.n))
