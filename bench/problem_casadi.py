"""The CasADi side of a :class:`~bench.problem.Problem`: its NLP with x and y as symbols, built
once from the same :meth:`~bench.problem.Problem.expressions` as the torch side, and the
evaluations through that graph (J and V of a pool of candidates, V of one).

A mixin of :class:`~bench.problem.Problem`, which documents and uses every method here."""

from __future__ import annotations

import math
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.backend import casadi_ops, flatten_casadi
from bench.errors import ShapeError
from bench.nlp import SymbolicNLP, Transcription

if TYPE_CHECKING:
    import casadi as ca

# batches up to this many rows are scored through the CasADi graph (objective_and_violation)
SMALL_BATCH = 512


class CasadiSide:
    """J, g, h as a CasADi graph, and what is evaluated through it."""

    def symbolic(self) -> SymbolicNLP:
        """P_y with x and y symbolic (CasADi SX), built once per problem instance."""
        return self._symbolic

    def nlp(self, transcription: Transcription = "single_shooting") -> SymbolicNLP:
        """The NLP a refiner solves for ``transcription``.

        The problem knows which transcriptions it has; here every one is the problem's own x
        (single shooting), and :class:`bench.ocp.OptimalControlProblem` lifts its states for
        ``multiple_shooting``. A refiner moves between x and the NLP's w only through the
        returned object's ``lift`` and ``project``.
        """
        return self.symbolic()

    @cached_property
    def _symbolic(self) -> SymbolicNLP:
        import casadi as ca

        x = ca.SX.sym("x", self.n)
        y = ca.SX.sym("y", self.k)
        ops = casadi_ops()
        objective, ineq, eq = self.expressions(
            [x[i] for i in range(self.n)], [y[j] for j in range(self.k)], ops
        )
        lower, upper = self.bounds()
        return SymbolicNLP(
            w=x,
            y=y,
            objective=ca.SX(objective),
            ineq=flatten_casadi(ineq),
            eq=flatten_casadi(eq),
            lower=lower,
            upper=upper,
        )

    @cached_property
    def _casadi_jgh(self) -> ca.Function:
        """(w, y) -> (J, g, h) through the CasADi graph."""
        import casadi as ca

        nlp = self.symbolic()
        return ca.Function("JGH", [nlp.w, nlp.y], [nlp.objective, nlp.ineq, nlp.eq])

    def _casadi_mapped(self, rows: int) -> ca.Function:
        mapped = self.__dict__.setdefault("_casadi_maps", {})
        if rows not in mapped:
            mapped[rows] = self._casadi_jgh.map(rows)
        return mapped[rows]

    def violation_casadi(self, x: np.ndarray, y: np.ndarray) -> float:
        """V(x, y) of one candidate through the CasADi graph (NaN input gives +inf)."""
        x, y = self._check_single(x, y)
        return float(self.objective_and_violation(x[None], y[None])[1][0])

    def objective_and_violation(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray]:
        """(J (B,), V (B,)) of a batch from one evaluation: the values of :meth:`objective`
        and :meth:`violation` (a non-finite row, or a NaN constraint value: V = +inf; a
        non-finite row: J NaN). Up to ``SMALL_BATCH`` rows, J, g and h through the CasADi
        graph mapped over the rows (a pool of candidates scored before a solve: ~10x faster
        than the torch rollout there) and V from them by :meth:`violation_of`; more rows
        through torch."""
        x, y = self._check_batch_numpy(x, y)
        finite = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
        if len(x) > SMALL_BATCH:
            import torch

            xt, yt = torch.as_tensor(x), torch.as_tensor(y)
            objective = np.asarray(self.objective(xt, yt).detach().numpy(), float)
            value = np.asarray(self.violation(xt, yt).detach().numpy(), float)
        elif len(x) == 0:
            return np.zeros(0), np.zeros(0)
        else:
            objective, ineq, eq = self._evaluate_casadi(x, y, finite)
            value = self.violation_of(ineq, eq)  # NaN where a g or h is NaN
        value = np.where(finite & ~np.isnan(value), value, math.inf)
        return np.where(finite, objective, math.nan), value

    def _evaluate_casadi(self, x: np.ndarray, y: np.ndarray,
                         finite: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J (B,), g (B, l), h (B, m)) of float64 rows through the CasADi graph mapped over
        them; a row not ``finite`` is evaluated at zero (its values are the caller's to mask)."""
        j, g, h = self._casadi_mapped(len(x))(np.where(finite[:, None], x, 0.0).T,
                                              np.where(finite[:, None], y, 0.0).T)
        return (np.asarray(j, float).ravel(), np.asarray(g, float).reshape(self.n_ineq, len(x)).T,
                np.asarray(h, float).reshape(self.n_eq, len(x)).T)

    # ---- numpy input checks (the torch side's are Problem._check_batch) -----------------
    def _check_batch_numpy(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_check_batch` for numpy: float64 (B, n) and (B, k) arrays, y broadcast."""
        if not isinstance(x, np.ndarray) or not isinstance(y, np.ndarray):
            x, y = (value.detach().cpu().numpy() for value in self._check_batch(x, y))
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ShapeError(f"{self.name}: x must have shape (B, {self.n}), got {x.shape}")
        if y.ndim == 1:
            y = y[None]
        if y.ndim != 2 or y.shape[1] != self.k or y.shape[0] not in (1, x.shape[0]):
            raise ShapeError(f"{self.name}: y must have shape ({x.shape[0]}, {self.k}) or "
                             f"({self.k},), got {y.shape}")
        return x, np.broadcast_to(y, (x.shape[0], self.k))

    def _check_single(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float).reshape(-1) if np.ndim(x) <= 1 else np.asarray(x)
        y = np.asarray(y, dtype=float).reshape(-1) if np.ndim(y) <= 1 else np.asarray(y)
        if x.shape != (self.n,):
            raise ShapeError(f"{self.name}: x must have shape ({self.n},), got {x.shape}")
        if y.shape != (self.k,):
            raise ShapeError(f"{self.name}: y must have shape ({self.k},), got {y.shape}")
        return x, y
