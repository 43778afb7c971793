"""The identity refiner: the candidate comes back unchanged, so raw-sample metrics (V before any
solver) go through the same path and the same independent check as refined ones."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.problem import Problem
from bench.refiner import Refiner, SolverOutcome


class NoRefiner(Refiner):
    """No refinement: success means the raw candidate is already feasible."""

    name = "none"
    description = "No refinement: the candidate unchanged (success = raw candidate feasible)"
    identity = True

    def build(self, problem: Problem) -> Any:
        return None

    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        return SolverOutcome(x=x0.copy(), status="converged",
                             message="no refinement: candidate returned unchanged",
                             iterations=0, solve_time_s=0.0)
