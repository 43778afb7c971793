"""Refiners that fail: in build(), with a NaN x called converged, by raising, by hanging with
their signals blocked, by crashing their process."""

from __future__ import annotations

import signal
import time
from typing import Any

import numpy as np

from bench.problem import Problem
from bench.refiner import Refiner, SolverOutcome


class _Fault(Refiner):
    description = "a test refiner that misbehaves"

    def build(self, problem: Problem) -> Any:
        return None


class RaisesInBuild(_Fault):
    name = "fault_build"

    def build(self, problem: Problem) -> Any:
        raise RuntimeError("fault_build cannot build")

    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        raise AssertionError("never reached")


class NanConverged(_Fault):
    name = "fault_nan"

    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        return SolverOutcome(x=np.full(problem.n, np.nan), status="converged",
                             message="fault_nan says converged", iterations=1,
                             solve_time_s=0.0)


class RaisesInSolve(_Fault):
    name = "fault_raise"

    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        raise RuntimeError("fault_raise exploded")


class HangsWithSignalsBlocked(_Fault):
    """Stuck where no signal reaches it (as a C extension holding the process can be): the
    worker's own alarm never fires, SIGTERM neither."""

    name = "fault_hang"

    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM, signal.SIGTERM,
                                                  signal.SIGINT})
        time.sleep(3600)
        raise AssertionError("never reached")


class Segfaults(_Fault):
    name = "fault_crash"

    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        import ctypes

        ctypes.string_at(0)  # reads address 0: SIGSEGV
        raise AssertionError("never reached")
