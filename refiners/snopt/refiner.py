"""The SNOPT refiner: the MathematicalProgram built once per problem (and once in the other
transcription, for a solve that ends infeasible), one solve per start, the minor-iteration
budget that stands in for the wall-time limit inside SNOPT."""

from __future__ import annotations

import importlib.util
import os
import re
import tempfile
import time
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.errors import ConfigError
from bench.nlp import SymbolicNLP, Transcription
from bench.problem import Problem
from bench.refiner import Refiner, SolverOutcome, Status
from refiners.snopt.evaluators import (
    EvaluatorState,
    block_evaluator,
    constraint_blocks,
    make_block,
    noting_interrupts,
    reraise_foreign,
    reraise_interrupt,
)
from refiners.snopt.settings import SnoptSettings
from refiners.snopt.status import message_of, status_of

# skip()'s reason; `bench list`, `bench describe-refiner` and `bench solve` put "not installed"
# in front of it themselves.
NOT_INSTALLED = "needs pydrake (the 'drake' package): pip install -e '.[snopt]'"


# The budget of minor iterations ('Iterations limit') when total_minor_iter is None: SNOPT's
# "Minor iterations limit" does not bound one QP subproblem (after it, the reduced QP is still
# solved to optimality), and we saw a single QP run for minutes (two-car, seed 1, major
# iteration 115, >25,000 minor iterations and counting) with no callback in between, so
# neither our wall-clock check nor a SIGALRM handler could stop it. Minor iterations ran at
# about 5,000 per second on tabletop and two-car (multiple shooting, one loaded core).
_DEFAULT_MINOR_RATE = 5_000.0  # per second, before a build has seen a solve
_MINOR_BUDGET_FACTOR = 2.0
_MIN_MINOR_BUDGET = 1_000


@dataclass
class _Built:
    prog: Any
    variables: Any
    solver: Any
    options: dict[str, Any]  # SNOPT options but the minor-iteration budget
    nlp: SymbolicNLP
    state: EvaluatorState
    print_file: str
    minor_rate: float | None = None  # the fastest minor iterations per second seen
    problem: Problem | None = None
    # the other transcription's program (on_infeasible), built on first need; False: the
    # problem has no other transcription
    fallback: _Built | None | bool = None


class SnoptRefiner(Refiner):
    """SNOPT (sparse SQP) via pydrake, exact CasADi first derivatives, multiple shooting."""

    name = "snopt"
    description = "SNOPT (sparse SQP, the paper's solver) via pydrake; multiple or single shooting"
    Settings = SnoptSettings
    libraries = ("drake",)
    settings: SnoptSettings

    @classmethod
    def skip(cls) -> str | None:
        if importlib.util.find_spec("pydrake") is None:
            return NOT_INSTALLED
        return None

    def snopt_options(self, lifted: bool = True) -> dict[str, Any]:
        """The SNOPT options every solve gets, but the minor-iteration budget and the print
        file; ``lifted``: the NLP is the multiple-shooting one (not the problem's own x)."""
        s = self.settings
        options: dict[str, Any] = {
            "Major optimality tolerance": s.major_optimality_tol,
            "Major feasibility tolerance": s.major_feasibility_tol,
            "Minor feasibility tolerance": s.minor_feasibility_tol,
            "Major iterations limit": s.max_iter,
            "Minor iterations limit": s.minor_iter,
            "Elastic weight": s.elastic_weight,
            # SNOPT's limit is CPU seconds and only checked with timers on; the wall-clock
            # limit is enforced by the evaluators as well (see the module docstring).
            "Time limit": s.time_limit_s,
            "Timing level": 3,
            # CasADi's derivatives are exact: skip SNOPT's finite-difference check.
            "Verify level": -1,
            "Major print level": 0,
            "Minor print level": 0,
            "Solution": "No",
        }
        if s.hessian == "full-memory" or (s.hessian == "auto" and not lifted):
            options["Hessian full memory"] = 1
        elif s.hessian == "limited-memory":
            options["Hessian limited memory"] = 1
        options.update(s.options)
        return options

    # ---- build ------------------------------------------------------------------------------
    def build(self, problem: Problem) -> _Built:
        reason = self.skip()
        if reason:
            raise ConfigError(f"refiner 'snopt' is not installed: {reason}")
        built = self._build(problem, self.settings.transcription)
        built.problem = problem
        return built

    def _fallback(self, built: _Built) -> _Built | None:
        """The other transcription's program, built on first need (its build costs 0.3-7 s:
        a run whose solves never end infeasible never pays for it); None if the problem has
        no other transcription."""
        if built.fallback is None:
            other: Transcription = ("multiple_shooting" if not built.nlp.lifted
                                    else "single_shooting")
            assert built.problem is not None
            nlp = built.problem.nlp(other)
            built.fallback = (self._build(built.problem, other)
                              if nlp.lifted != built.nlp.lifted else False)
        return built.fallback or None

    def _build(self, problem: Problem, transcription: Transcription) -> _Built:
        import casadi as ca
        from pydrake.solvers import (
            MathematicalProgram,
            PyFunctionConstraint,
            PyFunctionCost,
            SnoptSolver,
        )

        solver = SnoptSolver()
        if not solver.available():
            raise ConfigError("refiner 'snopt' cannot run: this pydrake was built without SNOPT")

        nlp = problem.nlp(transcription)
        w, y = nlp.w, nlp.y
        nw = w.shape[0]
        state = EvaluatorState(y=np.zeros(y.shape[0]), w=np.zeros(nw))
        prog = MathematicalProgram()
        variables = prog.NewContinuousVariables(nw, "w")

        # Box bounds: only the entries with a finite bound.
        lower, upper = np.asarray(nlp.lower, float), np.asarray(nlp.upper, float)
        boxed = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper))
        if boxed.size:
            prog.AddBoundingBoxConstraint(lower[boxed], upper[boxed], variables[boxed])

        # Cost: linear when its gradient is constant, else a Python cost on the variables it
        # depends on.
        gradient = ca.gradient(nlp.objective, w)
        cost_vars = np.array(sorted(set(ca.jacobian(nlp.objective, w).sparsity().get_col())),
                             dtype=int)
        if cost_vars.size and not ca.depends_on(gradient, ca.vertcat(w, y)):
            coefficients = np.asarray(ca.evalf(ca.densify(gradient))).reshape(-1)[cost_vars]
            prog.AddLinearCost(coefficients, 0.0, variables[cost_vars])
        elif cost_vars.size:
            block = make_block("snopt_cost", nlp.objective, w, y, np.zeros(1, dtype=int), cost_vars,
                           scalar=True)
            prog.AddCost(PyFunctionCost(int(cost_vars.size), block_evaluator(block, state)),
                         variables[cost_vars])

        # Constraints: (g; h), split into blocks of rows with a small support each (see
        # constraint_blocks), every block with its Jacobian's sparsity pattern.
        c = ca.vertcat(nlp.ineq, nlp.eq)
        lb = np.concatenate([np.full(nlp.ineq.shape[0], -np.inf), np.zeros(nlp.eq.shape[0])])
        for index, block in enumerate(constraint_blocks(c, w, y, self.settings.block_rows)):
            evaluate = block_evaluator(block, state)
            constraint = PyFunctionConstraint(
                int(block.support.size), evaluate, lb[block.rows], np.zeros(block.rows.size),
                f"casadi_constraints_{index}")
            constraint.SetGradientSparsityPattern(
                list(zip(block.jac_rows.tolist(), block.jac_cols.tolist(), strict=True)))
            prog.AddConstraint(constraint, variables[block.support])

        handle, print_file = tempfile.mkstemp(prefix="trajbench-snopt-", suffix=".out")
        os.close(handle)
        options = {key: _option_value(value)
                   for key, value in self.snopt_options(nlp.lifted).items()}
        built = _Built(prog=prog, variables=variables, solver=solver, options=options, nlp=nlp,
                       state=state, print_file=print_file)
        weakref.finalize(built, _remove, print_file)
        return built

    def check_solver(self, problem: Problem, built: _Built) -> str | None:
        """SNOPT refuses an option it does not know only when it solves ("Error setting Snopt
        ... parameter"): one solve of a two-variable program with the same options finds
        that before any worker starts."""
        from pydrake.solvers import MathematicalProgram

        prog = MathematicalProgram()
        w = prog.NewContinuousVariables(2, "w")
        prog.AddQuadraticCost((w[0] - 1.0) ** 2 + w[1] ** 2)
        prog.AddLinearConstraint(w[0] + w[1] <= 3.0)
        try:
            built.solver.Solve(prog, np.zeros(2), _solver_options(built, _MIN_MINOR_BUDGET))
        except RuntimeError as err:
            return f"SNOPT refuses its options: {_first_line(err)}"
        finally:
            _remove(built.print_file)
        return None

    # ---- solve ------------------------------------------------------------------------------
    def solve(self, problem: Problem, built: _Built, y: np.ndarray,
              x0: np.ndarray) -> SolverOutcome:
        limit = self.settings.time_limit_s
        first = self._solve_once(built, y, x0, limit)
        if first.status != "infeasible" or self.settings.on_infeasible == "stop":
            return first
        start = time.perf_counter()
        fallback = self._fallback(built)  # its first build is the solve's time too
        spent = first.solve_time_s + (time.perf_counter() - start)
        if fallback is None or spent >= limit:
            return first
        second = self._solve_once(fallback, y, x0, limit - spent)
        what = "multiple" if built.nlp.lifted else "single"
        return SolverOutcome(
            x=second.x, status=second.status,
            message=f"{second.message} (solved again in the other transcription after "
                    f"{what} shooting ended with {first.message})",
            iterations=first.iterations + second.iterations,
            solve_time_s=spent + second.solve_time_s)

    def _solve_once(self, built: _Built, y: np.ndarray, x0: np.ndarray,
                    limit: float) -> SolverOutcome:
        """One SNOPT solve of ``built`` from x0 within ``limit`` wall seconds."""
        nlp, state = built.nlp, built.state
        w0 = nlp.lift(x0, y)
        budget = self._minor_budget(built, limit)
        options = _solver_options(built, budget)
        state.y = np.asarray(y, float).copy()
        state.w, state.timed_out, state.raised = w0.copy(), False, None
        state.interrupted = False
        _remove(built.print_file)  # SNOPT appends to its print file
        result, error = None, None
        start = time.perf_counter()
        state.deadline = start + limit
        try:
            with noting_interrupts(state):
                result = built.solver.Solve(built.prog, w0, options)
        except Exception as err:  # pydrake re-raises an evaluator's exception as RuntimeError
            error = err
        elapsed = time.perf_counter() - start
        state.deadline = np.inf
        if state.interrupted:  # Ctrl-C, wherever it landed
            raise KeyboardInterrupt
        if error is not None and not state.timed_out:
            reraise_foreign(error, state)
        if error is None:
            reraise_interrupt(state.raised)
        majors, minors = _iteration_counts(built.print_file)
        # Learnt only from solves long in minor iterations: one that spends its time in our
        # callbacks (a learned start: tens of minor iterations in 0.3 s) says little about
        # SNOPT's own rate, and the budget learnt from one once cut a two-car solve from a
        # uniform start at 2.4 s of its 10 s (8,956 minor iterations).
        if elapsed > 0.05 and minors >= _MIN_MINOR_BUDGET:
            built.minor_rate = max(built.minor_rate or 0.0, minors / elapsed)
        if error is not None or result is None:
            w = state.w.copy()  # the last point the evaluators saw
            if state.timed_out:
                status: Status = "time_limit"
                message = (f"wall-time limit of {self.settings.time_limit_s:g} s reached (SNOPT "
                           "stopped from the evaluator)")
            elif elapsed >= limit:  # e.g. a signal handler's exception, past our deadline
                status, message = "time_limit", f"past the wall-time limit: {_first_line(error)}"
            else:
                status, message = "error", _first_line(error)
            return SolverOutcome(x=nlp.project(w), status=status, message=message,
                                 iterations=majors, solve_time_s=elapsed)
        info = int(result.get_solver_details().info)
        status, message = status_of(info), message_of(info)
        if info == 31 and self.settings.total_minor_iter is None and (
                "Iterations limit" not in built.options):
            status = "time_limit"
            message += (f" (the budget of {budget} minor iterations that stands in for the "
                        f"{self.settings.time_limit_s:g} s wall-time limit inside SNOPT; "
                        f"{elapsed:.2f} s)")
        w = np.asarray(result.GetSolution(built.variables), float).reshape(-1)
        x = nlp.project(w)
        if status == "converged" and not np.all(np.isfinite(x)):
            status, message = "error", message + " (non-finite solution)"
        return SolverOutcome(x=x, status=status, message=message, iterations=majors,
                             solve_time_s=elapsed)

    def _minor_budget(self, built: _Built, limit: float) -> int:
        if self.settings.total_minor_iter is not None:
            return self.settings.total_minor_iter
        rate = built.minor_rate or _DEFAULT_MINOR_RATE
        budget = _MINOR_BUDGET_FACTOR * rate * limit
        return int(min(max(budget, _MIN_MINOR_BUDGET), 2**31 - 1))


def _option_value(value: Any) -> Any:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, (int, float, str)):
        return value
    raise ConfigError(f"SNOPT option value {value!r} must be a number or a string")


def _solver_options(built: _Built, minor_budget: int) -> Any:
    from pydrake.solvers import CommonSolverOption, SolverOptions

    options = SolverOptions()
    options.SetOption(CommonSolverOption.kPrintFileName, built.print_file)
    solver_id = built.solver.solver_id()
    for key, value in {"Iterations limit": minor_budget, **built.options}.items():
        options.SetOption(solver_id, key, value)
    return options


_MAJORS = re.compile(r"No\. of major iterations\s+(\d+)")
_MINORS = re.compile(r"No\. of iterations\s+(\d+)")


def _iteration_counts(print_file: str) -> tuple[int, int]:
    """(major, minor) iteration counts from SNOPT's print file; 0 where absent."""
    try:
        with open(print_file, encoding="ascii", errors="replace") as handle:
            text = handle.read()
    except OSError:
        return 0, 0
    majors, minors = _MAJORS.findall(text), _MINORS.findall(text)
    return (int(majors[-1]) if majors else 0), (int(minors[-1]) if minors else 0)


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
