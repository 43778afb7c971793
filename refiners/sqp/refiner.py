"""The SQP loop: the QP at each iterate, the elastic fallback, Powell's penalty rule, the
proximal term and the termination tests."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from bench.problem import Problem
from bench.refiner import Refiner, SolverOutcome, Status
from refiners.sqp.hessian import BlockBfgs, InertiaCorrection, convexify
from refiners.sqp.iteration import (
    Point,
    _clip,
    _kkt,
    _line_search,
    _linear_violation,
    _violation,
    evaluate,
)
from refiners.sqp.model import Model, _model
from refiners.sqp.qp import CvxpyQp, OsqpQp, Qp, QpResult, elastic, elastic_patterns
from refiners.sqp.settings import SqpSettings

LOG = logging.getLogger("refiners.sqp")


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
            big = np.abs(res.lam[:m.n_con]).max(initial=0.0) > s.penalty_max
            if res.status != "infeasible" and not (big and res.status != "time_limit"):
                return res, False
        res = built.elastic.solve(elastic(m, qp, st.nu_e))
        st.qp_iterations += res.iterations
        res.d, res.lam = res.d[:m.n], res.lam[:m.A.shape[0]]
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
                dual_now = _kkt(m, pt, res.lam)[1]
                if dual_now <= s.tol_stationarity:
                    return outcome("converged", f"KKT point: primal {primal:.1e}, dual "
                                   f"{dual_now:.1e}", it + 1)
            # Powell's rule: nu >= 1.1 |lam|_inf, may come down slowly
            rows = slice(0, m.n_eq) if relaxed else slice(0, m.n_con)
            lam_max = 1.1 * np.abs(res.lam[rows]).max(initial=0.0)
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
            st.prev, st.lam, st.d = pt, res.lam, (1.0 - alpha) * res.d
        raise AssertionError("unreachable")
