"""Sequential quadratic programming (SQP) with OSQP subproblems set up once per problem.

At an iterate w with multipliers lam the step d solves the QP subproblem

    min_d 1/2 d'(H + mu I)d + grad f(w)'d   s.t.   l <= A d <= u,
    A = [Jh; Jg; E],   l = [-h; -inf; lo - w_E],   u = [-h; -g; hi - w_E],

E selecting the variables with a finite box bound. H is the exact Lagrangian Hessian made
positive definite: far from a KKT point by a Gershgorin diagonal shift (robust), near one as
H + rho A_W'A_W + delta I (A_W the equality and predicted-active rows, which leaves the QP's
solution unchanged, delta from the LDL' inertia as in IPOPT), so the local rate is Newton's;
or a damped block-BFGS approximation. mu is a proximal term, x10 after short steps and /10
after full ones. A and H keep CasADi's structural sparsity (explicit zeros included), so OSQP
is set up once per problem in :meth:`SqpRefiner.build` and each QP only updates values in
place, warm-started from the previous step and multipliers, with OSQP's rho restored (a rho
adapted to the previous QP made the next one ~10x slower). ADMM runs at a loose tolerance and
polishes; the polished solution is taken when its own QP KKT residual is below a fraction of
the NLP's (the active set was found), else ADMM continues at eps / 10 and polishes again.
Steps are globalised by Armijo backtracking on the l1 merit
phi(w) = f + nu_h |h|_1 + nu_g |max(0, g)|_1 (Powell's penalty rule). A QP
whose linearised constraints are inconsistent is replaced by its elastic version
(g + Jg d <= v, v >= 0, cost + nu_e sum v).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np
import scipy.sparse as sp
from pydantic import Field

from bench.problem import Problem, SymbolicNLP, Transcription
from bench.refiner import Refiner, RefinerSettings, SolverOutcome, Status

LOG = logging.getLogger(__name__)
QpStatus = Literal["solved", "inaccurate", "infeasible", "time_limit", "failed"]


class SqpSettings(RefinerSettings):
    """Settings of the SQP refiner."""

    transcription: Transcription = Field(
        "multiple_shooting", description="NLP solved: states lifted into w (sparse, default), "
        "or the paper's single-shooting x (dense Hessian).")
    hessian: Literal["exact_convexified", "bfgs"] = Field(
        "exact_convexified", description="H: exact Lagrangian Hessian made positive definite "
        "(see exact_below), or damped (Powell) BFGS on H's diagonal blocks.")
    exact_below: float = Field(0.1, ge=0.0, description="How the exact H becomes positive "
                               "definite: while the KKT residual is above this, a Gershgorin "
                               "diagonal shift (robust, far from a solution); below it, H + rho "
                               "A_W'A_W + delta I with delta from LDL' inertia (as IPOPT).")
    inertia_decrease: float = Field(1 / 3, gt=0.0, le=1.0, description="After delta = 0 "
                                    "fails, the first shift tried is this x the last one.")
    inertia_min: float = Field(1e-4, gt=0.0, description="Smallest non-zero shift tried.")
    augment: float = Field(100.0, ge=0.0, description="rho of rho A_W'A_W, A_W the equality "
                           "and predicted-active rows: leaves the QP's solution unchanged but "
                           "makes H convex where only the reduced Hessian is.")
    qp_backend: Literal["osqp", "cvxpy"] = Field(
        "osqp", description="QP solver: OSQP's own API (set up once, updated in place), or the "
        "same QP through cvxpy with OSQP underneath (rebuilt per QP; for cross-checking).")
    tol_primal: float = Field(1e-8, gt=0.0, description="KKT test, primal: max(|h|, g+) <= "
                              "this (tight: lifted defects add up along the rollout).")
    tol_stationarity: float = Field(1e-6, gt=0.0, description="KKT test, dual: |grad L|_inf / "
                                    "max(1, |grad f|_inf) and max |lam_i g_i| <= this.")
    hessian_floor: float = Field(1e-8, gt=0.0, description="Smallest eigenvalue margin of "
                                 "the convexified H (before the proximal term).")
    prox_init: float = Field(1.0, ge=0.0, description="Initial proximal term mu (prox_min "
                             "if the start is feasible).")
    prox_min: float = Field(1e-4, gt=0.0, description="Smallest mu (mu / 10 after a full step).")
    prox_max: float = Field(1e6, gt=0.0, description="Largest mu (mu x 10 after a step < 1/2).")
    elastic: Literal["fallback", "always"] = Field(
        "fallback", description="Solve the elastic QP (inequalities relaxed by slacks at an l1 "
        "cost nu_e, always feasible) only when the QP is infeasible, or at every iteration.")
    elastic_penalty: float = Field(10.0, gt=0.0, description="Initial weight nu_e of the "
                                   "elastic QP; x10 while it makes no linearised progress.")
    penalty_max: float = Field(1e6, gt=0.0, description="Largest nu_e; multipliers above it "
                               "mark a nearly inconsistent QP, solved elastically instead.")
    armijo: float = Field(1e-4, gt=0.0, lt=0.5, description="Sufficient-decrease constant.")
    backtrack: float = Field(0.5, gt=0.0, lt=1.0, description="Step shrink per backtrack.")
    max_backtracks: int = Field(20, ge=1, description="Backtracks before a step counts failed.")
    qp_eps_max: float = Field(1e-2, gt=0.0, description="Loosest OSQP eps_abs = eps_rel: "
                              "the first ADMM tolerance of a QP (/10 after a failed or short "
                              "step).")
    qp_eps_min: float = Field(1e-5, gt=0.0, description="Tightest OSQP eps_abs = eps_rel.")
    qp_eps_factor: float = Field(1e-2, gt=0.0, description="A polished QP solution is "
                                 "accepted when its own KKT residual is <= factor x the NLP's "
                                 "KKT residual (inexact Newton); also the residual schedule.")
    qp_eps_schedule: Literal["loose_first", "residual"] = Field(
        "loose_first", description="OSQP's first eps: eps_max (tightened /10 down to eps_min "
        "while the polished solution fails the QP KKT test), or clip(factor * KKT residual).")
    qp_polish: bool = Field(True, description="OSQP's polishing (active-set refinement): "
                            "accurate steps and multipliers from loose ADMM tolerances.")
    qp_check_termination: int = Field(10, ge=1, description="OSQP checks termination every "
                                      "this many ADMM iterations.")
    qp_rho: float = Field(0.1, gt=0.0, description="OSQP's step size rho at the start of "
                          "every QP (see qp_rho_reset); OSQP adapts it within the QP.")
    qp_rho_reset: Literal["qp", "solve"] = Field(
        "qp", description="Restore qp_rho before every QP, or only at the start of a solve "
        "(a rho adapted to one QP made the next one take ~10x more ADMM iterations here).")
    qp_rescues: int = Field(2, ge=0, description="When the QP is still not accepted at "
                            "eps_min, continue ADMM at eps / 10 with rho set to OSQP's own "
                            "estimate, this many times (near a solution ADMM stalled at the "
                            "default rho).")
    qp_max_iter: int = Field(4000, ge=1, description="OSQP iteration limit per QP.")
    qp_polish_retries: int = Field(3, ge=0, description="When polishing fails or its solution "
                                   "fails the QP KKT test, continue ADMM with eps / 10 (down "
                                   "to eps_min) and polish again, this many times.")


# ---- the NLP and the QP's fixed patterns ------------------------------------------------------
class Compiled:
    """A CasADi Function evaluated through its zero-copy buffer: dense inputs in, the
    nonzeros of each output out (numpy arrays, copied)."""

    def __init__(self, name: str, inputs: list[ca.SX], outputs: list[ca.SX]) -> None:
        self.function = ca.Function(name, inputs, outputs)
        self.buffer, self.run = self.function.buffer()
        self.args = [np.zeros(x.numel()) for x in inputs]
        self.res = [np.zeros(self.function.nnz_out(i)) for i in range(len(outputs))]
        for i, arg in enumerate(self.args):
            self.buffer.set_arg(i, memoryview(arg))
        for i, res in enumerate(self.res):
            self.buffer.set_res(i, memoryview(res))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for slot, value in zip(self.args, args, strict=True):
            slot[:] = value
        self.run()
        return [res.copy() for res in self.res]


@dataclass
class Model:
    """Compiled derivatives of one NLP and the fixed sparsity of its QP subproblem."""

    first: Compiled  # (w, y) -> f, g, h, grad f, nonzeros of A
    values: Compiled  # (w, y) -> f, g, h
    hess: Compiled  # (w, y, lam, r) -> nonzeros of triu(H + A'diag(r)A) on P's pattern
    A: sp.csc_matrix
    P: sp.csc_matrix
    n_eq: int
    n_ineq: int
    bounded: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    lift: Callable[[np.ndarray, np.ndarray], np.ndarray]
    project: Callable[[np.ndarray], np.ndarray]
    blocks: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.jac = Pattern(self.A)

    @property
    def n(self) -> int:
        return self.P.shape[0]

    @property
    def n_con(self) -> int:
        return self.n_eq + self.n_ineq

    @property
    def diag(self) -> np.ndarray:
        """Positions of the diagonal among P's nonzeros."""
        return np.flatnonzero(self.P.indices == _columns(self.P))


def _columns(M: sp.csc_matrix) -> np.ndarray:
    return np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))


class Pattern:
    """Products with a matrix given as its nonzeros on a fixed CSC pattern (np.bincount; no
    scipy matrix built per product, which cost more than the product itself)."""

    def __init__(self, M: sp.csc_matrix) -> None:
        self.shape = M.shape
        self.rows, self.cols = M.indices.astype(np.intp), _columns(M)
        self.diag = np.flatnonzero(self.rows == self.cols)

    def mv(self, data: np.ndarray, x: np.ndarray) -> np.ndarray:
        """M x."""
        return np.bincount(self.rows, data * x[self.cols], minlength=self.shape[0])

    def rmv(self, data: np.ndarray, y: np.ndarray) -> np.ndarray:
        """M' y."""
        return np.bincount(self.cols, data * y[self.rows], minlength=self.shape[1])

    def sym_mv(self, data: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(M + M' - diag M) x: the symmetric matrix whose upper triangle M holds."""
        off = data.copy()
        off[self.diag] = 0.0
        return self.mv(data, x) + self.rmv(off, x)


def _csc(expr: ca.SX) -> sp.csc_matrix:
    """The structural pattern of a CasADi matrix as scipy CSC (explicit zeros kept)."""
    colind, row = expr.sparsity().get_ccs()
    return sp.csc_matrix((np.zeros(len(row)), np.asarray(row), np.asarray(colind)),
                         shape=expr.shape)


def _hessian_blocks(hess: sp.csc_matrix) -> list[np.ndarray]:
    """Diagonal blocks for BFGS: connected components of H's graph once hub variables (linked
    to more than n/8 others, e.g. the final time) are cut out; one block if H is dense."""
    n = hess.shape[0]
    graph = abs(hess) + abs(hess.T)
    graph.setdiag(0)
    hubs = np.diff(graph.tocsc().indptr) > max(16, n // 8)
    if hubs.sum() > n // 4:
        return [np.arange(n)]
    keep = sp.diags((~hubs).astype(float))
    _, label = sp.csgraph.connected_components(keep @ graph @ keep + sp.eye(n), directed=False)
    return [np.flatnonzero(label == c) for c in range(label.max() + 1)]


def _model(nlp: SymbolicNLP, hessian: str) -> Model:
    """Compile f, g, h, grad f, A = [Jh; Jg; E] and the Lagrangian Hessian, once."""
    w, y = nlp.w, nlp.y
    n = w.shape[0]
    bounded = np.flatnonzero(np.isfinite(nlp.lower) | np.isfinite(nlp.upper))
    select = ca.DM(ca.Sparsity.triplet(len(bounded), n, list(range(len(bounded))),
                                       [int(j) for j in bounded]), 1.0)
    a_expr = ca.vertcat(ca.jacobian(nlp.eq, w), ca.jacobian(nlp.ineq, w), ca.SX(select))
    lam = ca.SX.sym("lam", nlp.eq.shape[0] + nlp.ineq.shape[0])
    weights = ca.SX.sym("r", a_expr.shape[0])
    lagrangian = nlp.objective + ca.dot(lam, ca.vertcat(nlp.eq, nlp.ineq))
    exact = ca.hessian(lagrangian, w)[0]
    h_triu = ca.triu(exact + ca.mtimes(a_expr.T, ca.mtimes(ca.diag(weights), a_expr)))
    pattern = h_triu.sparsity() + ca.Sparsity.diag(n)
    blocks = []
    if hessian == "bfgs":  # the block-diagonal pattern of the BFGS blocks
        blocks = _hessian_blocks(_csc(ca.triu(exact)) + sp.eye(n))
        pairs = [(int(i), int(j)) for b in blocks for i in b for j in b if i <= j]
        pattern = ca.Sparsity.triplet(n, n, [i for i, _ in pairs], [j for _, j in pairs])
    p_expr = ca.project(h_triu, pattern)
    dense = [ca.densify(e) for e in (nlp.objective, nlp.ineq, nlp.eq)]
    return Model(
        first=Compiled("sqp_first", [w, y], [*dense, ca.densify(ca.gradient(nlp.objective, w)),
                                             a_expr]),
        values=Compiled("sqp_values", [w, y], dense),
        hess=Compiled("sqp_hess", [w, y, lam, weights], [p_expr]),
        A=_csc(a_expr), P=_csc(p_expr), n_eq=nlp.eq.shape[0], n_ineq=nlp.ineq.shape[0],
        bounded=bounded, lo=nlp.lower[bounded], hi=nlp.upper[bounded],
        lift=nlp.lift, project=nlp.project, blocks=blocks)


# ---- Hessian approximations ---------------------------------------------------------------
def convexify(P: sp.csc_matrix, data: np.ndarray, floor: float) -> np.ndarray:
    """Gershgorin shift: H_ii += max(0, sum_j!=i |H_ij| - H_ii + floor), so H >= floor I."""
    rows, cols = P.indices, _columns(P)
    off = rows != cols
    mag = np.abs(data[off])
    radius = np.bincount(rows[off], mag, P.shape[0]) + np.bincount(cols[off], mag, P.shape[0])
    diag = np.flatnonzero(~off)
    out = data.copy()
    out[diag] += np.maximum(0.0, radius[cols[diag]] - data[diag] + floor)
    return out


class InertiaCorrection:
    """delta >= 0 with H + delta I positive definite, found as IPOPT does: LDL' (QDLDL) of
    H + delta I on the fixed pattern, no negative or zero pivot accepted; the first try is
    0, then delta_last / 3 (or 1e-4) growing x8 up to delta_max."""

    def __init__(self, P: sp.csc_matrix, delta_max: float = 1e8, decrease: float = 1 / 3,
                 delta_min: float = 1e-4) -> None:
        self.P, self.diag = P, np.flatnonzero(P.indices == _columns(P))
        self.M = sp.csc_matrix((np.zeros(P.nnz), P.indices, P.indptr), shape=P.shape)
        self.solver: object | None = None
        self.last, self.delta_max = 0.0, delta_max
        self.decrease, self.delta_min = decrease, delta_min

    def positive_definite(self, data: np.ndarray) -> bool:
        """Does triu(data) have n positive pivots (Sylvester: H is positive definite)?"""
        import qdldl

        M = self.M
        M.data[:] = data
        try:
            if self.solver is None:
                self.solver = qdldl.Solver(M, upper=True)
            else:
                self.solver.update(M, upper=True)
        except RuntimeError:  # a zero pivot
            return False
        return bool(np.all(self.solver.factors()[1] > 0))

    def __call__(self, data: np.ndarray, floor: float) -> np.ndarray | None:
        """data + delta on the diagonal, or None when even delta_max fails."""
        delta = 0.0
        while delta <= self.delta_max:
            out = data.copy()
            out[self.diag] += delta + floor
            if self.positive_definite(out):
                self.last = delta
                return out
            delta = 8 * delta if delta > 0 else max(self.last * self.decrease, self.delta_min)
        return None


class BlockBfgs:
    """Damped BFGS (Powell) per diagonal block B_b: B+ = B - Bss'B/s'Bs + rr'/s'r,
    r = theta y + (1 - theta) Bs, theta = 1 unless s'y < 0.2 s'Bs."""

    def __init__(self, P: sp.csc_matrix, blocks: list[np.ndarray]) -> None:
        self.blocks = blocks
        self.B = [np.eye(len(b)) for b in blocks]
        where = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(P.indices, _columns(P),
                                                                        strict=True))}
        self.slots = []
        for b in blocks:
            tri = np.triu_indices(len(b))
            self.slots.append((tri, np.array([where[int(b[i]), int(b[j])]
                                              for i, j in zip(*tri, strict=True)])))
        self.nnz = P.nnz

    def data(self) -> np.ndarray:
        """The nonzeros of triu(B) on P's pattern."""
        out = np.zeros(self.nnz)
        for B, (tri, slot) in zip(self.B, self.slots, strict=True):
            out[slot] = B[tri]
        return out

    def update(self, s: np.ndarray, y: np.ndarray) -> None:
        """One damped update of every block from s = w+ - w, y = grad L(w+) - grad L(w)."""
        for k, b in enumerate(self.blocks):
            sb, yb, B = s[b], y[b], self.B[k]
            bs = B @ sb
            sbs = float(sb @ bs)
            if sbs <= 1e-14 * max(1.0, float(sb @ sb)):
                continue
            sy = float(sb @ yb)
            theta = 1.0 if sy >= 0.2 * sbs else 0.8 * sbs / (sbs - sy)
            r = theta * yb + (1.0 - theta) * bs
            self.B[k] = B - np.outer(bs, bs) / sbs + np.outer(r, r) / float(sb @ r)


# ---- QP backends ------------------------------------------------------------------------------
@dataclass
class Qp:
    """min 1/2 d'Pd + q'd s.t. lower <= A d <= upper, as the nonzeros of P and A on their
    fixed patterns, with OSQP's tolerance, polishing, limits and a warm start (d, y)."""

    Px: np.ndarray
    q: np.ndarray
    Ax: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    warm: tuple[np.ndarray, np.ndarray]
    eps: float = 1e-3
    polish: bool = True
    time_limit: float = 1e10
    max_iter: int = 4000
    check_termination: int = 10
    retries: int = 1
    accept: float = 0.0  # a polished solution with QP KKT residual <= this is final
    eps_min: float = 1e-4  # retries tighten eps down to this
    rescues: int = 0  # then, while still not accepted, tries with OSQP's rho estimate


@dataclass
class QpResult:
    """A QP step d, its multipliers y (P d + q + A'y = 0) and a coarse status."""

    d: np.ndarray
    y: np.ndarray
    status: QpStatus
    iterations: int


OSQP_STATUS: dict[str, QpStatus] = {
    "solved": "solved", "solved inaccurate": "inaccurate",
    "maximum iterations reached": "inaccurate", "primal infeasible": "infeasible",
    "primal infeasible inaccurate": "infeasible", "run time limit reached": "time_limit"}


class OsqpQp:
    """OSQP on fixed P, A patterns: set up once, then only values are updated in place."""

    def __init__(self, P: sp.csc_matrix, A: sp.csc_matrix, rho: float = 0.1,
                 rho_each_qp: bool = True) -> None:
        import osqp

        self.P, self.A = P, A
        self.p_pattern, self.a_pattern = Pattern(P), Pattern(A)
        self.rho, self.rho_each_qp, self.rho_moved = rho, rho_each_qp, False
        self.solver = osqp.OSQP()
        # placeholder values (P = I, A = ones): what is fixed here is the patterns
        diagonal = (P.indices == _columns(P)).astype(float)
        self.solver.setup(sp.csc_matrix((diagonal, P.indices, P.indptr), shape=P.shape),
                          np.zeros(P.shape[0]),
                          sp.csc_matrix((np.ones(A.nnz), A.indices, A.indptr), shape=A.shape),
                          -np.ones(A.shape[0]), np.ones(A.shape[0]), verbose=False,
                          warm_starting=True)

    def reset(self) -> None:
        """OSQP's default rho, so a solve does not depend on the ones before it."""
        self.solver.update_settings(rho=self.rho)
        self.rho_moved = False

    def residual(self, qp: Qp, d: np.ndarray, y: np.ndarray) -> float:
        """The QP's own KKT residual at (d, y): bound violation of A d, |P d + q + A'y|_inf
        and complementarity (y > 0 only at A d = upper, y < 0 only at A d = lower)."""
        ad = self.a_pattern.mv(qp.Ax, d)
        primal = np.maximum(np.maximum(qp.lower - ad, ad - qp.upper), 0.0).max(initial=0.0)
        dual = np.abs(self.p_pattern.sym_mv(qp.Px, d) + qp.q
                      + self.a_pattern.rmv(qp.Ax, y)).max(initial=0.0)
        slack_u = np.where(np.isfinite(qp.upper), qp.upper - ad, 1.0)
        slack_l = np.where(np.isfinite(qp.lower), ad - qp.lower, 1.0)
        comp = max((np.maximum(y, 0.0) * np.abs(slack_u)).max(initial=0.0),
                   (np.maximum(-y, 0.0) * np.abs(slack_l)).max(initial=0.0))
        return float(max(primal, dual, comp))

    def solve(self, qp: Qp) -> QpResult:
        """Update the values in place, warm-start from (d, y) and solve at eps with polishing.
        A polished solution whose own KKT residual is at most qp.accept is final (the active
        set was found: it is the QP's solution); otherwise ADMM carries on from its iterate
        with eps / 10, qp.retries times at most, and the last solution is returned."""
        if self.rho_each_qp and self.rho_moved:  # a rho adapted to the last QP slows this one
            self.solver.update_settings(rho=self.rho)  # (a refactorisation: only if it moved)
            self.rho_moved = False
        self.solver.update(Px=qp.Px, Ax=qp.Ax, q=qp.q, l=qp.lower, u=qp.upper)
        self.solver.warm_start(x=qp.warm[0], y=qp.warm[1])
        eps, iterations, retries, rescues = qp.eps, 0, qp.retries, qp.rescues
        while True:
            self.solver.update_settings(eps_abs=eps, eps_rel=eps, polishing=qp.polish,
                                        time_limit=qp.time_limit, max_iter=qp.max_iter,
                                        check_termination=qp.check_termination)
            res = self.solver.solve(raise_error=False)
            iterations += int(res.info.iter)
            self.rho_moved = self.rho_moved or res.info.rho_updates > 0
            status = OSQP_STATUS.get(res.info.status, "failed")
            if not qp.polish or status != "solved":
                break
            if res.info.status_polish == 1 and self.residual(qp, res.x, res.y) <= qp.accept:
                break
            if eps > qp.eps_min and retries > 0:
                retries -= 1
                eps = max(eps / 10, qp.eps_min)
            elif rescues > 0 and qp.accept < eps:  # ADMM stalls: OSQP's own rho estimate
                rescues -= 1
                self.solver.update_settings(rho=float(np.clip(res.info.rho_estimate, 1e-6,
                                                              1e6)))
                self.rho_moved = True
                eps = max(eps / 10, qp.accept, 1e-10)
            else:
                break
        return QpResult(np.array(res.x), np.array(res.y), status, iterations)


class CvxpyQp:
    """The same QP built afresh through cvxpy, solved by OSQP underneath (cross-check)."""

    def __init__(self, P: sp.csc_matrix, A: sp.csc_matrix) -> None:
        self.P, self.A = P, A

    def reset(self) -> None:
        """Nothing is kept between QPs."""

    def solve(self, qp: Qp) -> QpResult:
        """min 1/2 d'Pd + q'd s.t. A_eq d = u_eq, A d <= u, A d >= l (finite rows only)."""
        import cvxpy as cp

        upper = sp.csc_matrix((qp.Px, self.P.indices, self.P.indptr), shape=self.P.shape)
        full = (upper + upper.T - sp.diags(upper.diagonal())).tocsc()
        A = sp.csr_matrix(sp.csc_matrix((qp.Ax, self.A.indices, self.A.indptr),
                                        shape=self.A.shape))
        n, m = len(qp.q), len(qp.lower)
        d = cp.Variable(n)
        eq = np.flatnonzero(qp.lower == qp.upper)
        hi = np.flatnonzero(np.isfinite(qp.upper) & (qp.lower != qp.upper))
        lo = np.flatnonzero(np.isfinite(qp.lower) & (qp.lower != qp.upper))
        cons = [A[eq] @ d == qp.upper[eq], A[hi] @ d <= qp.upper[hi], A[lo] @ d >= qp.lower[lo]]
        objective = 0.5 * cp.quad_form(d, cp.psd_wrap(full)) + qp.q @ d
        problem = cp.Problem(cp.Minimize(objective), cons)
        try:
            problem.solve(solver=cp.OSQP, eps_abs=qp.eps, eps_rel=qp.eps, polishing=qp.polish,
                          time_limit=qp.time_limit, max_iter=qp.max_iter, verbose=False,
                          check_termination=qp.check_termination)
        except cp.error.SolverError:
            return QpResult(np.zeros(n), np.zeros(m), "failed", 0)
        status: QpStatus = {"optimal": "solved", "optimal_inaccurate": "inaccurate",
                            "infeasible": "infeasible"}.get(problem.status, "failed")
        if d.value is None:
            return QpResult(np.zeros(n), np.zeros(m), status, 0)
        y = np.zeros(m)
        y[eq] = np.asarray(cons[0].dual_value).reshape(-1)
        y[hi] += np.asarray(cons[1].dual_value).reshape(-1)
        y[lo] -= np.asarray(cons[2].dual_value).reshape(-1)
        iterations = int(problem.solver_stats.num_iters or 0)
        return QpResult(np.asarray(d.value), y, status, iterations)


def elastic_patterns(m: Model) -> tuple[sp.csc_matrix, sp.csc_matrix]:
    """Patterns of the elastic QP in (d, v): rows [Jh 0; Jg -I; E 0; 0 I], P = [H 0; 0 0].

    Column-major storage puts A's and P's nonzeros first, so the elastic values are
    (A.data, -1, 1, -1, 1, ...) and P.data with no re-indexing."""
    k, rows = m.n_ineq, m.A.shape[0]
    slack = sp.csc_matrix(
        (np.tile([-1.0, 1.0], k),
         np.column_stack([m.n_eq + np.arange(k), rows + np.arange(k)]).reshape(-1),
         2 * np.arange(k + 1)), shape=(rows + k, k))
    A = sp.hstack([sp.vstack([m.A, sp.csc_matrix((k, m.n))]), slack], format="csc")
    P = sp.csc_matrix((m.P.data, m.P.indices, np.concatenate(
        [m.P.indptr, np.full(k, m.P.nnz)])), shape=(m.n + k, m.n + k))
    return P, A


def elastic(m: Model, qp: Qp, nu: float) -> Qp:
    """The elastic QP: g + Jg d <= v, v >= 0, cost + nu sum v (always feasible)."""
    k = m.n_ineq
    lam_g = np.clip(qp.warm[1][m.n_eq:m.n_con], 0.0, nu)
    return Qp(qp.Px, np.concatenate([qp.q, np.full(k, nu)]),
              np.concatenate([qp.Ax, np.tile([-1.0, 1.0], k)]),
              np.concatenate([qp.lower, np.zeros(k)]),
              np.concatenate([qp.upper, np.full(k, np.inf)]),
              (np.concatenate([qp.warm[0], np.zeros(k)]),
               np.concatenate([qp.warm[1], lam_g - nu])),
              qp.eps, qp.polish, qp.time_limit, qp.max_iter, qp.check_termination, qp.retries,
              qp.accept, qp.eps_min, qp.rescues)


# ---- the SQP iteration ------------------------------------------------------------------------
@dataclass
class Point:
    """f, g, h, grad f and the nonzeros of A = [Jh; Jg; E] at w."""

    w: np.ndarray
    f: float
    g: np.ndarray
    h: np.ndarray
    grad: np.ndarray
    Ax: np.ndarray


@dataclass
class Built:
    """What build() makes once per problem: derivatives, QP solvers, inertia correction."""

    model: Model
    qp: OsqpQp | CvxpyQp
    elastic: OsqpQp | CvxpyQp
    inertia: InertiaCorrection


@dataclass
class State:
    """What one SQP iteration hands the next."""

    w: np.ndarray
    lam: np.ndarray
    d: np.ndarray
    nu: float  # l1 merit weight
    nu_e: float  # elastic weight
    mu: float  # proximal term
    eps_cap: float
    bfgs: BlockBfgs | None
    prev: Point | None = None
    qp_iterations: int = 0
    failures: int = 0
    residual: float = np.inf


def evaluate(m: Model, w: np.ndarray, y: np.ndarray) -> Point | None:
    """The first-order model at w, or None if anything is not finite."""
    f, g, h, grad, ax = m.first(w, y)
    finite = all(np.all(np.isfinite(v)) for v in (f, g, h, grad, ax))
    if not finite or np.max(np.abs(w), initial=0.0) > 1e10:
        return None
    return Point(w, float(f[0]), g, h, grad, ax)


def _violation(g: np.ndarray, h: np.ndarray, nu: tuple[float, float] = (1.0, 1.0)) -> float:
    """The weighted l1 infeasibility nu_h |h|_1 + nu_g |max(0, g)|_1."""
    return float(nu[0] * np.abs(h).sum() + nu[1] * np.maximum(g, 0.0).sum())


def _linear_violation(m: Model, pt: Point, d: np.ndarray,
                      nu: tuple[float, float] = (1.0, 1.0)) -> float:
    """The (weighted) l1 infeasibility of the linearisation at w + d."""
    ad = m.jac.mv(pt.Ax, d)
    return _violation(pt.g + ad[m.n_eq:m.n_con], pt.h + ad[:m.n_eq], nu)


def _kkt(m: Model, pt: Point, lam: np.ndarray) -> tuple[float, float]:
    """(primal, dual) residuals: max(|h|, g+) and max(|grad L| / max(1, |grad f|), |lam g|)."""
    primal = max(np.abs(pt.h).max(initial=0.0), np.maximum(pt.g, 0.0).max(initial=0.0))
    grad_l = pt.grad + m.jac.rmv(pt.Ax, lam)
    station = np.abs(grad_l).max(initial=0.0) / max(1.0, np.abs(pt.grad).max(initial=0.0))
    lam_g, lam_b = lam[m.n_eq:m.n_con], lam[m.n_con:]
    wb = pt.w[m.bounded]
    gap = np.where(lam_b > 0, m.hi - wb, wb - m.lo)
    comp_b = np.where(lam_b != 0, np.abs(lam_b) * np.where(np.isfinite(gap), gap, 1.0), 0.0)
    dual = max(station, np.abs(lam_g * pt.g).max(initial=0.0), comp_b.max(initial=0.0),
               np.maximum(-lam_g, 0.0).max(initial=0.0))
    return float(primal), float(dual)


def _clip(m: Model, w: np.ndarray) -> np.ndarray:
    out = w.copy()
    out[m.bounded] = np.clip(out[m.bounded], m.lo, m.hi)
    return out


def _line_search(m: Model, pt: Point, d: np.ndarray, nu: tuple[float, float],
                 y: np.ndarray, s: SqpSettings) -> tuple[float, np.ndarray, bool]:
    """Armijo on phi = f + nu_h |h|_1 + nu_g |g+|_1: phi(w + a d) <= phi(w) + armijo a D,
    D the change of the linear model, grad f'd + viol_lin(d) - viol(w) (weighted)."""
    viol0 = _violation(pt.g, pt.h, nu)
    slope = min(float(pt.grad @ d) + _linear_violation(m, pt, d, nu) - viol0, 0.0)
    phi0 = pt.f + viol0
    alpha = 1.0
    for _ in range(s.max_backtracks):
        trial = _clip(m, pt.w + alpha * d)
        f, g, h = m.values(trial, y)
        phi = float(f[0]) + _violation(g, h, nu)
        if np.isfinite(phi) and phi <= phi0 + s.armijo * alpha * slope:
            return alpha, trial, True
        alpha *= s.backtrack
    return alpha, _clip(m, pt.w + alpha * d), False


class SqpRefiner(Refiner):
    """SQP with an l1-merit line search and OSQP subproblems set up once per problem."""

    name = "sqp"
    description = "SQP (l1-merit line search) with OSQP QPs set up once and updated in place"
    Settings = SqpSettings
    settings: SqpSettings

    def build(self, problem: Problem) -> Built:
        """Compile the derivatives of the chosen transcription and set up the QP solvers."""
        s = self.settings
        nlp = problem.nlp(s.transcription)
        model = _model(nlp, s.hessian)
        if s.qp_backend == "osqp":
            def backend(P: sp.csc_matrix, A: sp.csc_matrix) -> OsqpQp:
                return OsqpQp(P, A, s.qp_rho, s.qp_rho_reset == "qp")
        else:
            backend = CvxpyQp
        return Built(model, backend(model.P, model.A), backend(*elastic_patterns(model)),
                      InertiaCorrection(model.P, decrease=s.inertia_decrease,
                                        delta_min=s.inertia_min))

    def subproblem(self, built: Built, pt: Point, y: np.ndarray, st: State,
                   eps: float, time_limit: float) -> Qp:
        """The QP at pt: H + mu I on the fixed pattern, linearised constraints as bounds."""
        m, s = built.model, self.settings
        if st.bfgs is not None:
            px = st.bfgs.data()
        else:
            px = self.convex_hessian(built, pt, y, st.lam, st.residual)
        px[m.diag] += st.mu
        wb = pt.w[m.bounded]
        lower = np.concatenate([-pt.h, np.full(m.n_ineq, -np.inf), m.lo - wb])
        upper = np.concatenate([-pt.h, -pt.g, m.hi - wb])
        return Qp(px, pt.grad, pt.Ax, lower, upper, (st.d, st.lam), eps, s.qp_polish,
                  time_limit, s.qp_max_iter, s.qp_check_termination, s.qp_polish_retries,
                  float(np.clip(s.qp_eps_factor * st.residual, 1e-10, s.qp_eps_max / 10)),
                  float(np.clip(s.qp_eps_factor * st.residual, s.qp_eps_min,
                                s.qp_eps_max / 10)), s.qp_rescues)

    def convex_hessian(self, built: Built, pt: Point, y: np.ndarray, lam: np.ndarray,
                       residual: float) -> np.ndarray:
        """triu(H + rho A_W'A_W) made positive definite: inertia-corrected or Gershgorin."""
        m, s = built.model, self.settings
        weights = np.zeros(m.A.shape[0])
        inertia = residual < s.exact_below
        if inertia:
            active = np.abs(lam) > 1e-8
            active[:m.n_eq] = True
            weights[active] = s.augment
        exact = m.hess(pt.w, y, lam[:m.n_con], weights)[0]
        if inertia:
            out = built.inertia(exact, s.hessian_floor)
            if out is not None:
                return out
        return convexify(m.P, exact, s.hessian_floor)

    def step(self, built: Built, pt: Point, qp: Qp, st: State) -> tuple[QpResult, bool]:
        """Solve the QP; if its linearisation is inconsistent (or its multipliers exceed
        penalty_max), solve the elastic QP instead. Returns (result, elastic?)."""
        m, s = built.model, self.settings
        if s.elastic == "fallback":
            res = built.qp.solve(qp)
            st.qp_iterations += res.iterations
            big = np.abs(res.y[:m.n_con]).max(initial=0.0) > s.penalty_max
            if res.status != "infeasible" and not (big and res.status != "time_limit"):
                return res, False
        res = built.elastic.solve(elastic(m, qp, st.nu_e))
        st.qp_iterations += res.iterations
        res.d, res.y = res.d[:m.n], res.y[:m.A.shape[0]]
        viol0 = _violation(pt.g, pt.h)
        if viol0 > s.tol_primal and _linear_violation(m, pt, res.d) > 0.99 * viol0:
            st.nu_e = min(10.0 * st.nu_e, s.penalty_max)
        return res, True

    def start(self, problem: Problem, built: Built, y: np.ndarray,
              x0: np.ndarray) -> State:
        """w = lift(clip(x0), y), no multipliers; the QP solvers back to their defaults."""
        s, m = self.settings, built.model
        built.qp.reset()
        built.elastic.reset()
        built.inertia.last = 0.0
        return State(w=_clip(m, m.lift(problem.clip(x0), y)), lam=np.zeros(m.A.shape[0]),
                      d=np.zeros(m.n), nu=1.0, nu_e=s.elastic_penalty, mu=s.prox_init,
                      eps_cap=s.qp_eps_max,
                      bfgs=BlockBfgs(m.P, m.blocks) if s.hessian == "bfgs" else None)

    def solve(self, problem: Problem, built: Built, y: np.ndarray,
              x0: np.ndarray) -> SolverOutcome:
        start = time.perf_counter()
        s, m = self.settings, built.model
        st = self.start(problem, built, y, x0)

        def outcome(status: Status, message: str, it: int) -> SolverOutcome:
            return SolverOutcome(x=m.project(st.w), status=status,
                                 message=f"{message}; {st.qp_iterations} OSQP iterations",
                                 iterations=it, solve_time_s=time.perf_counter() - start)

        for it in range(s.max_iter + 1):
            pt = evaluate(m, st.w, y)
            if pt is None:
                if st.prev is not None:
                    st.w = st.prev.w
                return outcome("diverged", "non-finite values or |w| > 1e10", it)
            if st.bfgs is not None and st.prev is not None:
                st.bfgs.update(pt.w - st.prev.w, m.jac.rmv(pt.Ax - st.prev.Ax, st.lam)
                               + pt.grad - st.prev.grad)
            primal, dual = _kkt(m, pt, st.lam)
            note = f"primal {primal:.1e}, dual {dual:.1e}"
            if it == 0 and primal <= s.tol_primal:  # a feasible start: trust it, small mu
                st.mu = s.prox_min
            if primal <= s.tol_primal and dual <= s.tol_stationarity:
                return outcome("converged", f"KKT point: {note}", it)
            remaining = s.time_limit_s - (time.perf_counter() - start)
            if remaining <= 0:
                return outcome("time_limit", f"wall-time limit: {note}", it)
            if it == s.max_iter:
                return outcome("max_iter", f"iteration limit: {note}", it)
            st.residual = max(primal, dual)
            eps = st.eps_cap if s.qp_eps_schedule == "loose_first" else float(
                np.clip(s.qp_eps_factor * st.residual, s.qp_eps_min, st.eps_cap))
            qp = self.subproblem(built, pt, y, st, eps, remaining + 1e-3)
            res, relaxed = self.step(built, pt, qp, st)
            if res.status == "time_limit":
                continue
            if res.status in ("infeasible", "failed"):
                return outcome("error", f"QP subproblem {res.status}: {note}", it + 1)
            if not relaxed and primal <= s.tol_primal:  # w itself, with the QP's multipliers
                dual_now = _kkt(m, pt, res.y)[1]
                if dual_now <= s.tol_stationarity:
                    return outcome("converged", f"KKT point: primal {primal:.1e}, dual "
                                   f"{dual_now:.1e}", it + 1)
            # Powell's rule: nu >= 1.1 |lam|_inf, may come down slowly
            rows = slice(0, m.n_eq) if relaxed else slice(0, m.n_con)
            lam_max = 1.1 * np.abs(res.y[rows]).max(initial=0.0)
            st.nu = max(lam_max, 0.5 * (st.nu + lam_max))
            nu = (st.nu, max(st.nu, st.nu_e) if relaxed else st.nu)
            alpha, st.w, ok = _line_search(m, pt, res.d, nu, y, s)
            if LOG.isEnabledFor(logging.DEBUG):
                LOG.debug("it %d f %.6g %s nu %.1e,%.1e mu %.0e eps %.0e qp %s/%d%s alpha %.1e",
                          it, pt.f, note, *nu, st.mu, eps, res.status, res.iterations,
                          " elastic" if relaxed else "", alpha)
            st.failures = 0 if ok else st.failures + 1
            if st.failures >= 3:
                status: Status = "infeasible" if primal > s.tol_primal else "error"
                return outcome(status, f"line search failed: {note}", it + 1)
            st.eps_cap = s.qp_eps_max if alpha == 1.0 else max(eps / 10, s.qp_eps_min)
            st.mu = min(st.mu * 10, s.prox_max) if alpha < 0.5 else st.mu
            st.mu = max(st.mu / 10, s.prox_min) if alpha == 1.0 else st.mu
            st.prev, st.lam, st.d = pt, res.y, (1.0 - alpha) * res.d
        raise AssertionError("unreachable")
