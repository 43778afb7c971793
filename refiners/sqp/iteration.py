"""One SQP iteration's mathematics: the first-order model at w, the l1 merit function, the
KKT residuals and the Armijo line search."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from refiners.sqp.model import Model
from refiners.sqp.settings import SqpSettings


@dataclass
class Point:
    """f, g, h, grad f and the nonzeros of A = [Jh; Jg; E] at w."""

    w: np.ndarray
    f: float
    g: np.ndarray
    h: np.ndarray
    grad: np.ndarray
    Ax: np.ndarray


def evaluate(m: Model, w: np.ndarray, y: np.ndarray) -> Point | None:
    """The first-order model at w, or None if anything is not finite."""
    f, g, h, grad, ax = m.first(w, y)
    finite = all(np.all(np.isfinite(v)) for v in (f, g, h, grad, ax))
    if not finite or np.max(np.abs(w), initial=0.0) > 1e10:
        return None
    return Point(w, float(f[0]), g, h, grad, ax)


def l1_infeasibility(g: np.ndarray, h: np.ndarray, nu: tuple[float, float] = (1.0, 1.0)) -> float:
    """The weighted l1 infeasibility nu_h |h|_1 + nu_g |max(0, g)|_1."""
    return float(nu[0] * np.abs(h).sum() + nu[1] * np.maximum(g, 0.0).sum())


def linear_violation(m: Model, pt: Point, d: np.ndarray,
                      nu: tuple[float, float] = (1.0, 1.0)) -> float:
    """The (weighted) l1 infeasibility of the linearisation at w + d."""
    ad = m.jac.mv(pt.Ax, d)
    return l1_infeasibility(pt.g + ad[m.n_eq:m.n_con], pt.h + ad[:m.n_eq], nu)


def kkt(m: Model, pt: Point, lam: np.ndarray) -> tuple[float, float]:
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


def clip_to_box(m: Model, w: np.ndarray) -> np.ndarray:
    out = w.copy()
    out[m.bounded] = np.clip(out[m.bounded], m.lo, m.hi)
    return out


def line_search(m: Model, pt: Point, d: np.ndarray, nu: tuple[float, float],
                 y: np.ndarray, s: SqpSettings,
                 correct: Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None = None,
                 ) -> tuple[float, np.ndarray, bool]:
    """Armijo on phi = f + nu_h |h|_1 + nu_g |g+|_1: phi(w + a d) <= phi(w) + armijo a D,
    D the change of the linear model, grad f'd + viol_lin(d) - viol(w) (weighted).

    When the full step fails and ``correct`` is given, a second-order correction is tried
    first: ``correct(g(w + d), h(w + d))`` is the step of the same QP with its constraints
    shifted by what the linearisation missed at w + d (Nocedal and Wright, Sec. 18.3), and
    w + that step is taken if it passes the same test. Without it the l1 merit function
    rejects full steps near a solution of a problem with curved equalities (the Maratos
    effect: on the cart-pole, SQP zig-zagged between alpha = 1 and 1/8 for hundreds of
    iterations).
    """
    viol0 = l1_infeasibility(pt.g, pt.h, nu)
    slope = min(float(pt.grad @ d) + linear_violation(m, pt, d, nu) - viol0, 0.0)
    phi0 = pt.f + viol0
    alpha = 1.0
    for attempt in range(s.max_backtracks):
        trial = clip_to_box(m, pt.w + alpha * d)
        f, g, h = m.values(trial, y)
        phi = float(f[0]) + l1_infeasibility(g, h, nu)
        if np.isfinite(phi) and phi <= phi0 + s.armijo * alpha * slope:
            return alpha, trial, True
        if attempt == 0 and correct is not None and np.all(np.isfinite(g)) \
                and np.all(np.isfinite(h)):
            corrected = correct(g, h)
            if corrected is not None:
                second = clip_to_box(m, pt.w + corrected)
                f2, g2, h2 = m.values(second, y)
                phi2 = float(f2[0]) + l1_infeasibility(g2, h2, nu)
                if np.isfinite(phi2) and phi2 <= phi0 + s.armijo * slope:
                    return 1.0, second, True
        alpha *= s.backtrack
    return alpha, clip_to_box(m, pt.w + alpha * d), False
