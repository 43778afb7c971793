"""Settings of the SQP refiner."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from bench.nlp import Transcription
from bench.refiner import RefinerSettings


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
    augment: float = Field(100.0, ge=0.0, description="Smallest rho of rho A_W'A_W, A_W the "
                           "equality and predicted-active rows: leaves the QP's solution "
                           "unchanged but makes H convex where only the reduced Hessian is.")
    shift_tolerance: float = Field(1e-2, ge=0.0, description="The largest shift delta taken "
                                   "at rho = augment; a larger one would damp the steps, so "
                                   "the equality rows' rho climbs instead (see augment_max).")
    augment_growth: float = Field(10.0, gt=1.0, description="rho's factor per rung of the "
                                  "climb.")
    augment_max: float = Field(1e4, gt=0.0, description="Top of rho's climb, where the "
                               "smallest shift is taken if one is still needed (a larger rho "
                               "makes the QP ill-conditioned for OSQP; augment_max <= augment: "
                               "no climb).")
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
        "cost nu_e; the equalities too where that is still infeasible) only when the QP is "
        "infeasible, or at every iteration.")
    elastic_equalities: Literal["when_needed", "after_failure", "always"] = Field(
        "after_failure", description="Which elastic QP an inconsistent QP gets: "
        "when_needed: inequalities relaxed, and equalities too only where that is still "
        "infeasible; always: every constraint relaxed at once (more robust from uniform "
        "starts, but many more OSQP iterations on the quadrotor); after_failure: when_needed "
        "until the line search fails three times in a row far from feasible, then always for "
        "the rest of the solve (a solve that when_needed converges is not changed); measured "
        "in docs/measurements/refiners.md#robustness.")
    elastic_penalty: float = Field(10.0, gt=0.0, description="Initial weight nu_e of the "
                                   "elastic QP; x10 while it makes no linearised progress.")
    penalty_max: float = Field(1e6, gt=0.0, description="Largest nu_e; multipliers above it "
                               "mark a nearly inconsistent QP, solved elastically instead.")
    second_order_correction: bool = Field(
        True, description="When a full step fails the merit test, try the second-order "
        "correction (the QP again with the constraints shifted by their values at w + d) "
        "before backtracking: full steps near a solution despite curved equalities.")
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
