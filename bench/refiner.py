"""The Refiner base class: a candidate x0 for P_y in, a locally optimal x or an honest failure out.

Success follows qpbenchmark's rule: the solver says it converged AND an independent check
agrees, here the problem's own violation V(x, y) (computed by the problem, not the solver)
below the problem's feasibility tolerance.

A refiner builds its solver once per problem (parametric in y, on the NLP that
:meth:`bench.problem.Problem.nlp` gives for its transcription, moving between the problem's x
and the NLP's w only through that NLP's ``lift`` and ``project``) and reuses it for every
(y, x0); that set-up is timed separately and never counted in a solve.
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Literal, get_args, get_type_hints

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bench.errors import BenchError, ConfigError, PluginError, first_line
from bench.problem import Problem
from bench.settings import coerce_settings, describe_fields

Status = Literal["converged", "infeasible", "max_iter", "time_limit", "diverged", "error"]
STATUSES: tuple[str, ...] = get_args(Status)


class RefinerSettings(BaseModel):
    """Settings every refiner has; a refiner subclasses this with its own. No setting takes
    NaN or an infinity (a subclass inherits that): an infinite time limit would leave a hung
    solve no end, and a manifest stores it as null."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    # solvers keep iteration counts in 32-bit integers
    max_iter: int = Field(1000, ge=1, le=2**31 - 1, description="Iteration limit of one solve.")
    time_limit_s: float = Field(10.0, gt=0.0, le=1e6,
                                description="Wall-time limit of one solve (at most 10^6 s).")


@dataclass
class SolverOutcome:
    """What a refiner's solver reports, before the independent check."""

    x: np.ndarray
    status: Status
    message: str
    iterations: int
    solve_time_s: float


@dataclass
class RefineResult:
    """One refinement: the solver's account and the problem's independent check.

    Every field but ``x`` is a column of a run's rows, under its own name unless its metadata
    names another (``column``), holding its metadata's ``failed`` value in the row of a call
    that did not run or raised (:func:`result_row`, :func:`failure_row`); ``x`` is the vector
    column of the same name. A field added here is a column of every run."""

    x: np.ndarray
    status: Status
    success: bool = field(metadata={"failed": False})
    message: str
    solve_time_s: float  # a failure's: the time it took to fail
    setup_time_s: float = field(metadata={"failed": 0.0})
    iterations: int = field(metadata={"failed": 0})
    objective: float = field(metadata={"failed": math.nan})
    violation: float = field(metadata={"column": "v_after", "failed": math.inf})


def result_columns() -> dict[str, type]:
    """The row column of each field of :class:`RefineResult` but ``x``, with its Python type
    (a status is text)."""
    hints = get_type_hints(RefineResult)
    out = {}
    for item in fields(RefineResult):
        if item.name == "x":
            continue
        kind = hints[item.name]
        out[item.metadata.get("column", item.name)] = str if kind is Status else kind
    return out


def result_row(result: RefineResult) -> dict[str, Any]:
    """A refinement as a row's fields (:func:`result_columns`, and ``x`` as floats)."""
    row: dict[str, Any] = {item.metadata.get("column", item.name): getattr(result, item.name)
                           for item in fields(RefineResult) if item.name != "x"}
    row["x"] = np.asarray(result.x, float)
    return row


def failure_row(status: str, message: str, x0: np.ndarray, elapsed: float) -> dict[str, Any]:
    """The row's fields for a call that did not run or raised after ``elapsed`` seconds: no
    x (NaN), each other field its ``failed`` value."""
    row: dict[str, Any] = {item.metadata.get("column", item.name): item.metadata["failed"]
                           for item in fields(RefineResult) if "failed" in item.metadata}
    row.update(status=status, message=message, solve_time_s=elapsed,
               x=np.full_like(np.asarray(x0, float), np.nan))
    return row


class Refiner(abc.ABC):
    """Turns a candidate into a locally optimal solution of P_y (or a classified failure).

    Attributes:
        name: the registry name (also the entry-point name).
        description: one line for ``bench list``.
        Settings: the pydantic model of this refiner's settings.
        identity: the candidate comes back unchanged. Its rows are the raw samples: every
            benchmark run includes the identity refiner, Table 1 is computed from its rows and
            Table 2 leaves them out (a subclass of an identity refiner is one too).
        default: the refiner a command uses when none is named (``bench solve``, ``bench
            data``; ``bench run`` runs each default one). Only the class's own declaration
            counts, so a subclass of a default refiner is not a default too.
        libraries: distributions whose versions a run's manifest records beside the core's
            (the solver library, e.g. ``("osqp",)``): what it takes to reproduce its numbers.
        margin_setting: the name of the setting that solves with every inequality tightened
            to g(x) <= -m, so that solutions keep the slack m (None: the refiner keeps none);
            ``bench data --backoff`` and a problem preset's ``margin`` set it.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    Settings: ClassVar[type[RefinerSettings]] = RefinerSettings
    identity: ClassVar[bool] = False
    default: ClassVar[bool] = False
    libraries: ClassVar[tuple[str, ...]] = ()
    margin_setting: ClassVar[str | None] = None

    def __init__(self, settings: RefinerSettings | Mapping[str, Any] | None = None) -> None:
        self.settings = coerce_settings(self.Settings, settings, "refiner", self.name)
        self._prepared: dict[int, tuple[Problem, Any, float]] = {}

    def effective_settings(self, problem: Problem) -> dict[str, Any]:
        """The settings this refiner solves ``problem`` with, after every default it resolves
        per problem (a run's manifest records them); by default its settings."""
        return self.settings.model_dump(mode="json")

    @classmethod
    def skip(cls) -> str | None:
        """Why this refiner cannot run here (e.g. an optional dependency is missing), or None."""
        return None

    # ---- what a subclass provides -------------------------------------------------------
    @abc.abstractmethod
    def build(self, problem: Problem) -> Any:
        """The solver for ``problem``, parametric in y; called once per problem."""

    @abc.abstractmethod
    def solve(self, problem: Problem, built: Any, y: np.ndarray, x0: np.ndarray) -> SolverOutcome:
        """One solve from x0 for parameters y, with its own wall time measured inside."""

    # ---- the public entry point -----------------------------------------------------------
    def prepare(self, problem: Problem) -> float:
        """Build (once) the solver for ``problem``; returns the build time in seconds."""
        key = id(problem)
        if key not in self._prepared:
            start = time.perf_counter()
            built = self.build(problem)
            # keep the problem alive so its id is not reused while the entry exists
            self._prepared[key] = (problem, built, time.perf_counter() - start)
        return self._prepared[key][2]

    def check_solver(self, problem: Problem, built: Any) -> str | None:
        """Why the solver ``built`` for ``problem`` cannot run as configured (e.g. an option or
        a linear solver the solver refuses), or None. :meth:`preflight` calls it once, in the
        main process, so such a mistake is one line before any worker starts; by default
        nothing is checked."""
        return None

    def preflight(self, problem: Problem) -> None:
        """Build the solver for ``problem`` here and now and check it (:meth:`check_solver`):
        a refiner that cannot build or refuses its settings is one error naming it, before
        any work starts. The build is kept, so a solve in this process reuses it."""
        try:
            self.prepare(problem)
            reason = self.check_solver(problem, self._prepared[id(problem)][1])
        except BenchError:
            raise
        except (Exception, SystemExit) as err:  # a plugin's build can fail in any way
            raise PluginError(f"refiner '{self.name}' failed to build its solver for "
                              f"'{problem.name}': {first_line(err)}") from err
        if reason:
            raise ConfigError(f"refiner '{self.name}' cannot run: {reason}")

    def refine(self, problem: Problem, y: Any, x0: Any) -> RefineResult:
        """Refine x0 for P_y. Bad input (wrong length, NaN) gives status ``error``, not a crash."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        y = np.asarray(y, dtype=float).reshape(-1)
        problem_error = _input_error(problem, y, x0)
        if problem_error:
            return self._failed(x0, problem_error)
        setup = self.prepare(problem)
        outcome = self.solve(problem, self._prepared[id(problem)][1], y, x0)
        if not isinstance(outcome, SolverOutcome):
            return self._failed(x0, f"solve returned {type(outcome).__name__}, not a "
                                "SolverOutcome")
        if outcome.status not in STATUSES:
            return self._failed(x0, f"solver status {outcome.status!r} is not one of "
                                f"{', '.join(STATUSES)}", outcome)
        try:
            x = np.asarray(outcome.x, dtype=float).reshape(-1)
        except (TypeError, ValueError) as err:
            return self._failed(x0, f"solver returned an x that is not an array of numbers "
                                f"({err})", outcome)
        if x.shape != (problem.n,):
            return self._failed(x0, f"solver returned x of shape {x.shape}, not ({problem.n},)",
                                outcome)
        status, message = outcome.status, outcome.message
        if status == "converged" and not np.all(np.isfinite(x)):
            # the solver's word against its own x: an x with NaN or inf solves nothing
            status, message = "error", f"non-finite x reported as converged ({message})"
        objective, violation = _check(problem, x, y)
        success = status == "converged" and violation < problem.settings.feasibility_tol
        return RefineResult(
            x=x, status=status, success=bool(success), message=message,
            solve_time_s=outcome.solve_time_s, setup_time_s=setup,
            iterations=outcome.iterations, objective=objective, violation=violation,
        )

    def _failed(self, x0: np.ndarray, message: str,
                outcome: SolverOutcome | None = None) -> RefineResult:
        return RefineResult(
            x=x0, status="error", success=False, message=message,
            solve_time_s=outcome.solve_time_s if outcome else 0.0, setup_time_s=0.0,
            iterations=outcome.iterations if outcome else 0, objective=math.nan,
            violation=math.inf,
        )

    def describe(self) -> dict[str, Any]:
        """Name, description and settings with their defaults (``bench describe-refiner``)."""
        return {"name": self.name, "description": self.description,
                "settings": describe_fields(self.Settings, self.settings), "skip": self.skip()}



def _input_error(problem: Problem, y: np.ndarray, x0: np.ndarray) -> str:
    if x0.shape != (problem.n,):
        return f"x0 has {x0.size} values; {problem.name} needs {problem.n}"
    if y.shape != (problem.k,):
        return f"y has {y.size} values; {problem.name} needs {problem.k}"
    if not np.all(np.isfinite(x0)):
        return "x0 has non-finite entries (NaN or inf)"
    if not np.all(np.isfinite(y)):
        return "y has non-finite entries (NaN or inf)"
    return ""


def _check(problem: Problem, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """J and V at x by the problem itself, independently of the solver."""
    if not np.all(np.isfinite(x)):
        return math.nan, math.inf
    objective = float(problem.symbolic().functions["objective"](x, y))
    return objective, problem.violation_casadi(x, y)
