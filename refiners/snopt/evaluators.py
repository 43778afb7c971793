"""The pydrake evaluators: blocks of constraint rows as CasADi functions of the variables they
touch, answered as AutoDiffXd values, and the wall-clock deadline they enforce."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np


class _Deadline(Exception):
    """Raised from an evaluator once the wall-clock deadline of a solve has passed."""


@dataclass
class EvaluatorState:
    """What the evaluators share: the current y, the deadline, the last point evaluated."""

    y: np.ndarray
    w: np.ndarray  # the entries of w the evaluators were last called at
    deadline: float = np.inf
    timed_out: bool = False
    raised: BaseException | None = None  # what an evaluator raised last
    interrupted: bool = False  # a SIGINT (Ctrl-C) arrived during the solve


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


def make_block(name: str, expr: Any, w: Any, y: Any, rows: np.ndarray, support: np.ndarray,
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


def constraint_blocks(c: Any, w: Any, y: Any, block_rows: int) -> list[_Block]:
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
        blocks.append(make_block(f"snopt_constraints_{len(blocks)}", c, w, y, chunk, support))
    return blocks


def block_evaluator(block: _Block, state: EvaluatorState) -> Any:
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


def reraise_interrupt(raised: BaseException | None) -> None:
    """Raise a KeyboardInterrupt that an evaluator saw, even when SNOPT then returned
    normally (a callback's failure can end the solve as a status, not an exception, so the
    interrupt would be lost: Ctrl-C must stop the run)."""
    chain = raised
    while chain is not None:  # inside a C extension it can surface as a SystemError
        if isinstance(chain, KeyboardInterrupt):
            raise chain
        chain = chain.__cause__ or chain.__context__


def reraise_foreign(error: BaseException, state: EvaluatorState) -> None:
    """Raise what interrupted a callback from outside (Ctrl-C, a caller's SIGALRM handler).

    pydrake reports an exception raised in a callback as a RuntimeError with its text. The
    evaluators keep the original, but a signal handler can also fire on entry to an evaluator,
    before its try block (the usual case, it seems), where only the text is left:
    KeyboardInterrupt is recognised there.
    """
    raised = state.raised
    reraise_interrupt(raised)
    if raised is not None:
        raise raised
    if "KeyboardInterrupt" in str(error):
        raise KeyboardInterrupt from error


@contextmanager
def noting_interrupts(state: EvaluatorState) -> Iterator[None]:
    """While SNOPT runs, note each SIGINT (Ctrl-C) before Python's handler turns it into a
    KeyboardInterrupt. One that lands on entry to an evaluator, before its try block, can
    reach pydrake as a failed callback without its text, and SNOPT then returns as if nothing
    happened; the note lets the refiner raise it all the same. Main thread only (signals are
    delivered there), and only where SIGINT has a Python handler."""
    import signal
    import threading

    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        yield
        return

    def noting(signum: int, frame: Any) -> Any:
        state.interrupted = True
        return previous(signum, frame)

    signal.signal(signal.SIGINT, noting)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
