"""The NLP a refiner solves, as CasADi expressions, and its transcriptions.

A problem gives its NLP through :meth:`bench.problem.Problem.nlp`: for the paper's
formulation (single shooting) a :class:`SymbolicNLP` over x itself; for multiple shooting
(:class:`bench.ocp.OptimalControlProblem`) a :class:`LiftedNLP` whose decision vector holds
the states too. Either way a refiner moves between the problem's x and the NLP's w only
through ``lift`` and ``project``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:
    import casadi as ca

Transcription = Literal["multiple_shooting", "single_shooting"]


@dataclass(frozen=True)
class SymbolicNLP:
    """An NLP as CasADi SX expressions of the decision vector ``w`` and the parameters ``y``.

    For the paper's formulation ``w`` is x itself and :meth:`lift` and :meth:`project` are the
    identity; a lifted transcription (:class:`LiftedNLP`) has more entries, and its ``lift``
    and ``project`` map between its w and the problem's x. Refiners get one from
    :meth:`bench.problem.Problem.nlp` and use only these two to move between x and w.
    """

    w: ca.SX
    y: ca.SX
    objective: ca.SX
    ineq: ca.SX
    eq: ca.SX
    lower: np.ndarray
    upper: np.ndarray

    @property
    def lifted(self) -> bool:
        """Whether w holds more than the problem's x (states lifted into the decision vector)."""
        return False

    def lift(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The w that starts a solve from the problem's x (a copy of x here)."""
        return np.array(x, dtype=float).reshape(-1)

    def project(self, w: np.ndarray) -> np.ndarray:
        """The problem's x of a w (a copy of w here)."""
        return np.array(w, dtype=float).reshape(-1)

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        """CasADi functions ``f(w, y)`` for the objective, g, h and their derivatives."""
        import casadi as ca

        w, y = self.w, self.y
        return {
            "objective": ca.Function("J", [w, y], [self.objective]),
            "ineq": ca.Function("g", [w, y], [self.ineq]),
            "eq": ca.Function("h", [w, y], [self.eq]),
            "grad_objective": ca.Function("dJ", [w, y], [ca.gradient(self.objective, w)]),
            "jac_ineq": ca.Function("dg", [w, y], [ca.jacobian(self.ineq, w)]),
            "jac_eq": ca.Function("dh", [w, y], [ca.jacobian(self.eq, w)]),
        }


@dataclass(frozen=True)
class LiftedNLP(SymbolicNLP):
    """The multiple-shooting NLP: w = (x, s_1, ..., s_N), dynamics as equalities h = 0.

    ``eq`` holds the problem's own equalities first (``n_problem_eq`` rows, the same as the
    single-shooting NLP's, in the same order), then the dynamics defects. ``lift`` rolls a
    candidate's controls out to a consistent w (zero defects); ``project`` returns the
    problem's own x from a w.
    """

    n_x: int = 0
    rollout_fn: Any = None
    n_problem_eq: int = 0

    @property
    def n_defects(self) -> int:
        """Rows of ``eq`` that are dynamics defects (after the problem's own equalities)."""
        return int(self.eq.shape[0]) - self.n_problem_eq

    @property
    def lifted(self) -> bool:
        return True

    def lift(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """w whose states are the rollout of x's controls (so h(w) = 0)."""
        states = np.asarray(self.rollout_fn(x, y)).reshape(-1)
        return np.concatenate([np.asarray(x, float).reshape(-1), states])

    def project(self, w: np.ndarray) -> np.ndarray:
        """The problem's x: the first n entries of w."""
        return np.asarray(w, float).reshape(-1)[: self.n_x]
