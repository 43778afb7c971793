"""An independent first-order (KKT) check of a candidate solution of P_y.

Derivatives come from the problem's CasADi expressions; the multipliers are recomputed here by
non-negative least squares, so nothing is taken from the solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from bench.problem import Problem


@dataclass(frozen=True)
class KKTReport:
    primal: float  # max(0, max g, max |h|, bound violation)
    stationarity: float  # min over lambda >= 0 of |grad J + A^T lambda|_inf / max(1, |grad J|)
    n_active: int

    def ok(self, primal_tol: float = 1e-5, dual_tol: float = 1e-4) -> bool:
        return self.primal <= primal_tol and self.stationarity <= dual_tol


def kkt_report(problem: Problem, x: np.ndarray, y: np.ndarray,
               active_tol: float = 1e-3) -> KKTReport:
    """An epsilon-KKT check: multipliers >= 0 on constraints within ``active_tol`` of active.

    Interior-point solutions keep active constraints slightly inside (g ~ -1e-4 with a small
    multiplier, complementarity ~ the solver's tolerance), so the active set is taken with a
    margin; the constraints are squared distances of order 1 to 10.
    """
    f = problem.symbolic().functions
    grad = np.asarray(f["grad_objective"](x, y)).ravel()
    g = np.asarray(f["ineq"](x, y)).ravel()
    h = np.asarray(f["eq"](x, y)).ravel()
    jac_g = np.asarray(f["jac_ineq"](x, y))
    jac_h = np.asarray(f["jac_eq"](x, y))
    lower, upper = problem.bounds()
    primal = max(0.0, g.max(initial=0.0), np.abs(h).max(initial=0.0),
                 (lower - x).max(), (x - upper).max())
    columns = [jac_g[i] for i in np.flatnonzero(g >= -active_tol)]
    n = problem.n
    eye = np.eye(n)
    columns += [-eye[j] for j in np.flatnonzero(x - lower <= active_tol)]
    columns += [eye[j] for j in np.flatnonzero(upper - x <= active_tol)]
    # equality multipliers are free: split into two non-negative parts
    for row in jac_h:
        columns += [row, -row]
    if columns:
        a = np.column_stack(columns)
        lam, _ = nnls(a, -grad, maxiter=50 * a.shape[1])
        residual = grad + a @ lam
    else:
        residual = grad
    scale = max(1.0, np.abs(grad).max())
    return KKTReport(primal=float(primal), stationarity=float(np.abs(residual).max() / scale),
                     n_active=len(columns))
