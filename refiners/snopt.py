"""SNOPT (sparse SQP, the solver of Li et al.) through pydrake's MathematicalProgram.

An optional extra: ``pip install -e '.[snopt]'`` installs the ``drake`` package, whose pydrake
bundles SNOPT. pydrake is imported only inside functions, so this module imports without it
(``skip()`` then says why the refiner cannot run, and ``build`` raises).

The cost and the constraints come from the problem's CasADi expressions (the lifted NLP of
multiple shooting, or the paper's x), compiled once per problem with y as a parameter, with
exact first derivatives. The constraint vector (g; h) goes to SNOPT as a few
:class:`pydrake.solvers.PyFunctionConstraint` blocks of rows, each a CasADi function of the
variables those rows touch returning the values and the Jacobian's non-zeros, declared with
that sparsity pattern, and answered to pydrake as AutoDiffXd values (value from CasADi,
derivatives = Jacobian times the input's derivatives). Blocks, because pydrake's AutoDiffXd
values carry dense derivative vectors: one evaluator over all of w costs rows x variables per
call whatever the sparsity. A cost with a constant gradient (minimum time: J = t) goes in as
a linear cost, so SNOPT sees a linear objective row and no Python call is made for it. The
MathematicalProgram is built once; y lives in a mutable holder the evaluators read, and each
solve passes its own initial guess.

The wall-time limit ``time_limit_s`` is enforced three ways, because none suffices alone
(checked with pydrake 1.51.1, which bundles SNOPT 7.4-1.2):

* the evaluators raise once the wall-clock deadline has passed; pydrake turns that into a SNOPT
  user termination and re-raises, and the solve is ``time_limit`` with the last point
  evaluated. This is what normally stops a long solve, within one evaluation of the limit;
* SNOPT's own ``Time limit`` (INFO 34) is set too, but it counts the process's CPU time (a
  callback that sleeps is never stopped), only with ``Timing level`` > 0, and only between
  major iterations;
* SNOPT can spend minutes inside one QP subproblem without a single callback, where neither
  of those (nor a SIGALRM handler, which Python runs only between bytecodes) can act. So the
  total of minor iterations (``Iterations limit``) gets a budget sized from the time limit and
  the minor-iteration rate seen so far; reaching it (INFO 31) is reported as ``time_limit``.
  The limit can then be overrun, by at most about the budget's slack.

SNOPT's iteration count is not exposed by pydrake (``SnoptSolverDetails`` has info, xmul, F,
Fmul, solve_time), so each solve writes SNOPT's print file, at print level 0 (the exit summary
only), to a private temporary file and reads "No. of major iterations" from it; nothing is
printed to the console.
"""

from __future__ import annotations

import importlib.util
import os
import re
import tempfile
import time
import weakref
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field

from bench.errors import ConfigError
from bench.problem import Problem, SymbolicNLP, Transcription
from bench.refiner import Refiner, RefinerSettings, SolverOutcome, Status

# skip()'s reason; `bench list`, `bench describe-refiner` and `bench solve` put "not installed"
# in front of it themselves.
NOT_INSTALLED = "needs pydrake (the 'drake' package): pip install -e '.[snopt]'"

# SNOPT's INFO codes -> the fixed taxonomy. From the "EXIT conditions" section (8.6) of
# P. E. Gill, W. Murray, M. A. Saunders, E. Wong, "User's Guide for SNOPT Version 7" (the
# reference pydrake's SnoptSolverDetails.info points to); the texts are SNOPT 7.4-1.2's own,
# as bundled in pydrake. EXIT 0 finished successfully, 10 infeasible, 20 unbounded,
# 30 resource limit, 40 numerical difficulties, 50 user-function errors, 60 undefined
# functions, 70 user termination, 80 storage, 90 input, 140 system error.
INFO_MESSAGES: dict[int, str] = {
    1: "optimality conditions satisfied",
    2: "feasible point found",
    3: "requested accuracy could not be achieved",
    4: "weak QP minimizer",
    5: "elastic objective minimized",
    6: "elastic infeasibilities minimized",
    11: "infeasible linear constraints",
    12: "infeasible linear equality constraints",
    13: "nonlinear infeasibilities minimized",
    14: "linear infeasibilities minimized",
    15: "infeasible linear constraints in QP subproblem",
    16: "infeasible nonelastic constraints",
    21: "unbounded objective",
    22: "constraint violation limit reached",
    31: "iteration limit reached",
    32: "major iteration limit reached",
    33: "the superbasics limit is too small",
    34: "time limit reached",
    41: "current point cannot be improved",
    42: "singular basis",
    43: "cannot satisfy the general constraints",
    44: "ill-conditioned null-space basis",
    45: "unable to compute acceptable LU factors",
    51: "incorrect objective derivatives",
    52: "incorrect constraint derivatives",
    53: "the QP Hessian is indefinite",
    54: "incorrect second derivatives",
    55: "incorrect derivatives",
    56: "irregular or badly scaled problem functions",
    61: "undefined function at the first feasible point",
    62: "undefined function at the initial point",
    63: "unable to proceed into undefined region",
    71: "terminated during function evaluation",
    72: "terminated during constraint evaluation",
    73: "terminated during objective evaluation",
    74: "terminated from monitor routine",
    81: "work arrays must have at least 500 elements",
    82: "not enough character storage",
    83: "not enough integer storage",
    84: "not enough real storage",
    91: "invalid input argument",
    92: "basis file dimensions do not match this problem",
    141: "wrong number of basic variables",
    142: "error in basis package",
}


def status_of(info: int) -> Status:
    """The taxonomy status of a SNOPT INFO code.

    1 is a KKT point to the requested tolerances. 3 ("requested accuracy could not be
    achieved": feasible, optimality only to a reduced accuracy) also counts as converged, as
    IPOPT's Solved_To_Acceptable_Level does in refiners/ipopt.py; the independent check on V
    (and the KKT test) still judges the point. 2 (a feasible point, only asked for with
    "Feasible point") is no optimum and counts as an error. 4 (weak QP minimizer) is
    SQOPT's. 5-6 and 11-16 are SNOPT's infeasibility exits (it minimised the elastic or
    nonlinear infeasibilities instead), 21-22 unbounded iterates, 31-32 the minor/major
    iteration limits, 34 the time limit; everything else (33 superbasics limit, 40s numerical
    difficulties, 50s-60s bad or undefined functions, 70s user termination, ...) is an error.
    """
    if info in (1, 3, 4):
        return "converged"
    if info in (5, 6) or 10 <= info <= 19:
        return "infeasible"
    if 20 <= info <= 29:
        return "diverged"
    if info in (31, 32):
        return "max_iter"
    if info == 34:
        return "time_limit"
    return "error"


def message_of(info: int) -> str:
    return f"SNOPT INFO {info}: {INFO_MESSAGES.get(info, 'unknown exit code')}"


class SnoptSettings(RefinerSettings):
    """SNOPT's settings as trajbench exposes them; ``options`` passes any other SNOPT option."""

    transcription: Transcription = Field(
        "multiple_shooting",
        description="States lifted into the NLP (sparse; initialised by rolling the "
        "candidate's controls out), or the paper's x only (dense). A problem without a "
        "multiple-shooting form is solved in its own x either way.",
    )
    major_optimality_tol: float = Field(
        1e-6, gt=0.0, description="SNOPT 'Major optimality tolerance' (scaled dual infeasibility)."
    )
    major_feasibility_tol: float = Field(
        1e-6, gt=0.0,
        description="SNOPT 'Major feasibility tolerance': nonlinear constraint violation.",
    )
    minor_feasibility_tol: float = Field(
        1e-6, gt=0.0,
        description="SNOPT 'Minor feasibility tolerance': bounds and linearised constraints "
        "in the QP subproblems.",
    )
    minor_iter: int = Field(
        500, ge=1, description="SNOPT 'Minor iterations limit': iterations of one QP subproblem."
    )
    total_minor_iter: int | None = Field(
        None, ge=1,
        description="SNOPT 'Iterations limit': all minor iterations of one solve (reaching it "
        "is max_iter). None: a budget sized from the wall-time limit (twice the fastest "
        "minor-iteration rate this build has seen, 5,000 per second before its first "
        "solve), reported as time_limit when reached: SNOPT can loop inside one QP "
        "subproblem without calling back, where no wall clock can stop it.",
    )
    elastic_weight: float = Field(
        100.0, gt=0.0,
        description="SNOPT 'Elastic weight': the weight of the constraint violation when a QP "
        "subproblem is infeasible (SNOPT's default: 1e5). 100 measured best from uniform "
        "starts: two-car 10/10 converged in 10 s against 3/10, tabletop 5/10 (IPOPT's five) "
        "against 2/10, both about 3x faster.",
    )
    hessian: Literal["auto", "full-memory", "limited-memory"] = Field(
        "auto",
        description="SNOPT's quasi-Newton Hessian: full-memory BFGS or limited-memory. "
        "'auto': full memory for single shooting (161 dense variables: two-car from uniform "
        "starts 6/10 converged against 0/10), SNOPT's own choice otherwise (limited memory "
        "above 75 variables; on the lifted two-car NLP full memory was ten times slower).",
    )
    block_rows: int = Field(
        64, ge=1,
        description="Constraint rows per pydrake evaluator. pydrake's AutoDiffXd values carry "
        "dense derivatives, so one evaluator over all of w costs rows x variables per call; "
        "blocks of rows over the few variables they touch are much cheaper (two-car, multiple "
        "shooting: about 15 ms per evaluation with one block, 4 ms with blocks of 64 rows).",
    )
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="Further SNOPT options by their SNOPT names, e.g. {'Scale option': 1}.",
    )


# The budget of minor iterations ('Iterations limit') when total_minor_iter is None: SNOPT's
# "Minor iterations limit" does not bound one QP subproblem (after it, the reduced QP is still
# solved to optimality), and we saw a single QP run for minutes (two-car, seed 1, major
# iteration 115, >25,000 minor iterations and counting) with no callback in between, so
# neither our wall-clock check nor a SIGALRM handler could stop it. Minor iterations ran at
# about 5,000 per second on tabletop and two-car (multiple shooting, one loaded core).
_DEFAULT_MINOR_RATE = 5_000.0  # per second, before a build has seen a solve
_MINOR_BUDGET_FACTOR = 2.0
_MIN_MINOR_BUDGET = 1_000


class _Deadline(Exception):
    """Raised from an evaluator once the wall-clock deadline of a solve has passed."""


@dataclass
class _State:
    """What the evaluators share: the current y, the deadline, the last point evaluated."""

    y: np.ndarray
    w: np.ndarray  # the entries of w the evaluators were last called at
    deadline: float = np.inf
    timed_out: bool = False
    raised: BaseException | None = None  # what an evaluator raised last


@dataclass
class _Built:
    prog: Any
    variables: Any
    solver: Any
    options: dict[str, Any]  # SNOPT options but the minor-iteration budget
    nlp: SymbolicNLP
    state: _State
    print_file: str
    minor_rate: float | None = None  # the fastest minor iterations per second seen


class SnoptRefiner(Refiner):
    """SNOPT (sparse SQP) via pydrake, exact CasADi first derivatives, multiple shooting."""

    name = "snopt"
    description = "SNOPT (sparse SQP, the paper's solver) via pydrake; multiple or single shooting"
    Settings = SnoptSettings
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

        nlp = problem.nlp(self.settings.transcription)
        w, y = nlp.w, nlp.y
        nw = w.shape[0]
        state = _State(y=np.zeros(y.shape[0]), w=np.zeros(nw))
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
            block = _block("snopt_cost", nlp.objective, w, y, np.zeros(1, dtype=int), cost_vars,
                           scalar=True)
            prog.AddCost(PyFunctionCost(int(cost_vars.size), _block_evaluator(block, state)),
                         variables[cost_vars])

        # Constraints: (g; h), split into blocks of rows with a small support each (see
        # _constraint_blocks), every block with its Jacobian's sparsity pattern.
        c = ca.vertcat(nlp.ineq, nlp.eq)
        lb = np.concatenate([np.full(nlp.ineq.shape[0], -np.inf), np.zeros(nlp.eq.shape[0])])
        for index, block in enumerate(_constraint_blocks(c, w, y, self.settings.block_rows)):
            evaluate = _block_evaluator(block, state)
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

    # ---- solve ------------------------------------------------------------------------------
    def solve(self, problem: Problem, built: _Built, y: np.ndarray,
              x0: np.ndarray) -> SolverOutcome:
        nlp, state = built.nlp, built.state
        w0 = nlp.lift(x0, y)
        budget = self._minor_budget(built)
        options = _solver_options(built, budget)
        state.y = np.asarray(y, float).copy()
        state.w, state.timed_out, state.raised = w0.copy(), False, None
        _remove(built.print_file)  # SNOPT appends to its print file
        result, error = None, None
        start = time.perf_counter()
        state.deadline = start + self.settings.time_limit_s
        try:
            result = built.solver.Solve(built.prog, w0, options)
        except Exception as err:  # pydrake re-raises an evaluator's exception as RuntimeError
            error = err
        elapsed = time.perf_counter() - start
        state.deadline = np.inf
        if error is not None and not state.timed_out:
            _reraise_foreign(error, state)
        majors, minors = _iteration_counts(built.print_file)
        if elapsed > 0.05 and minors > 0:
            built.minor_rate = max(built.minor_rate or 0.0, minors / elapsed)
        limit = self.settings.time_limit_s
        if error is not None or result is None:
            w = state.w.copy()  # the last point the evaluators saw
            if state.timed_out:
                status: Status = "time_limit"
                message = (f"wall-time limit of {limit:g} s reached (SNOPT stopped from the "
                           "evaluator)")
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
                        f"{limit:g} s wall-time limit inside SNOPT; {elapsed:.2f} s)")
        w = np.asarray(result.GetSolution(built.variables), float).reshape(-1)
        x = nlp.project(w)
        if status == "converged" and not np.all(np.isfinite(x)):
            status, message = "error", message + " (non-finite solution)"
        return SolverOutcome(x=x, status=status, message=message, iterations=majors,
                             solve_time_s=elapsed)

    def _minor_budget(self, built: _Built) -> int:
        if self.settings.total_minor_iter is not None:
            return self.settings.total_minor_iter
        rate = built.minor_rate or _DEFAULT_MINOR_RATE
        budget = _MINOR_BUDGET_FACTOR * rate * self.settings.time_limit_s
        return int(min(max(budget, _MIN_MINOR_BUDGET), 2**31 - 1))


# ---- helpers ------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Block:
    """Rows of a vector function over the variables ``support`` (indices into w).

    ``fn(w[support], y)`` returns the rows' values and their Jacobian's non-zeros, which sit
    at (jac_rows, jac_cols) of the rows-by-support Jacobian.
    """

    rows: np.ndarray
    support: np.ndarray
    fn: Any
    jac_rows: np.ndarray
    jac_cols: np.ndarray
    scalar: bool


def _block(name: str, expr: Any, w: Any, y: Any, rows: np.ndarray, support: np.ndarray,
           scalar: bool = False) -> _Block:
    import casadi as ca

    local = w[support.tolist()]  # the support's own symbols: a valid function input
    values = expr[rows.tolist()]
    jacobian = ca.jacobian(values, local)
    jac_rows, jac_cols = (np.asarray(v, dtype=int).reshape(-1)
                          for v in jacobian.sparsity().get_triplet())
    # get_triplet lists the non-zeros in CasADi's column-major order, as nonzeros() does
    nonzeros = ca.vertcat(*jacobian.nonzeros()) if jacobian.nnz() else ca.SX(0, 1)
    fn = ca.Function(name, [local, y], [values, nonzeros])
    return _Block(rows=rows, support=support, fn=fn, jac_rows=jac_rows, jac_cols=jac_cols,
                  scalar=scalar)


def _constraint_blocks(c: Any, w: Any, y: Any, block_rows: int) -> list[_Block]:
    """The rows of c in blocks of up to ``block_rows``, each over the variables it touches.

    pydrake hands SNOPT's AutoDiffXd values around with dense derivative vectors, so one
    evaluator over all of w costs O(rows x variables) per evaluation, whatever the sparsity.
    Rows sorted by their last variable and cut into consecutive blocks keep each block's
    support local (in multiple shooting: a few nodes' states and controls, plus t).
    """
    import casadi as ca

    sparsity = ca.jacobian(c, w).sparsity()
    rows, cols = (np.asarray(v, dtype=int) for v in sparsity.get_triplet())
    n_rows = c.shape[0]
    last = np.full(n_rows, -1)
    np.maximum.at(last, rows, cols)
    order = np.argsort(last, kind="stable")
    blocks = []
    for start in range(0, n_rows, block_rows):
        chunk = np.sort(order[start:start + block_rows])
        support = np.unique(cols[np.isin(rows, chunk)])
        if support.size == 0:  # rows constant in w: SNOPT still sees (and checks) them
            support = np.zeros(1, dtype=int)
        blocks.append(_block(f"snopt_constraints_{len(blocks)}", c, w, y, chunk, support))
    return blocks


def _block_evaluator(block: _Block, state: _State) -> Any:
    """A pydrake evaluator of one block: values, and derivatives by the chain rule.

    pydrake calls it with a float array (values only) or an AutoDiffXd array, whose
    derivatives are the identity when SNOPT calls; another seed is multiplied through.
    """
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    fn, support, scalar = block.fn, block.support, block.scalar
    jac_rows, jac_cols = block.jac_rows, block.jac_cols
    n_rows, n_vars = block.rows.size, support.size
    eye = np.eye(n_vars)

    def evaluate(v: np.ndarray) -> Any:
        try:
            return _evaluate(v)
        except BaseException as err:
            state.raised = err
            raise

    def _evaluate(v: np.ndarray) -> Any:
        if time.perf_counter() > state.deadline:
            state.timed_out = True
            raise _Deadline("wall-time limit reached")
        if v.dtype != object:
            out = np.asarray(fn(np.asarray(v, float).reshape(-1), state.y)[0], float)
            return float(out.reshape(-1)[0]) if scalar else out.reshape(-1)
        values = ExtractValue(v).reshape(-1)
        state.w[support] = values
        out, nonzeros = fn(values, state.y)
        grad = np.zeros((n_rows, n_vars))
        grad[jac_rows, jac_cols] = np.asarray(nonzeros, float).reshape(-1)
        seed = ExtractGradient(v)
        if not (seed.shape == eye.shape and np.array_equal(seed, eye)):
            grad = grad @ seed
        result = InitializeAutoDiff(np.asarray(out, float).reshape(-1), grad)
        return result[0, 0] if scalar else result.reshape(-1)

    return evaluate


def _reraise_foreign(error: BaseException, state: _State) -> None:
    """Raise what interrupted a callback from outside (Ctrl-C, a caller's SIGALRM handler).

    pydrake reports an exception raised in a callback as a RuntimeError with its text. The
    evaluators keep the original, but a signal handler can also fire on entry to an evaluator,
    before its try block (the usual case, it seems), where only the text is left:
    KeyboardInterrupt is recognised there.
    """
    raised = state.raised
    chain = raised
    while chain is not None:  # inside a C extension it can surface as a SystemError
        if isinstance(chain, KeyboardInterrupt):
            raise chain
        chain = chain.__cause__ or chain.__context__
    if raised is not None:
        raise raised
    if "KeyboardInterrupt" in str(error):
        raise KeyboardInterrupt from error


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
