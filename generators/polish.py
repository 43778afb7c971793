"""Projection at the end of sampling: a few first-order steps on the constraint violation with x
kept in its box, batched, for any generator's candidates.

Each candidate x (with its problem parameters y) takes ``steps`` steps of projected Adam on

    V_margin(x, y) = sum_i max(0, g_i(x; y) - r_i + margin)
                     + sum_j max(0, |h_j(x; y)| - r_j + margin),
    lower <= x <= upper (clipped after every step),

with the problem's relaxations r (:meth:`bench.problem.Problem.relaxations`), in box-span units
(x = lower + z (upper - lower), Adam on z with learning rate ``lr``). The margin aims a little
inside each relaxed bound: V itself is flat once a constraint holds, so descending V alone
stalls on the boundary, where the smallest error makes the candidate infeasible again. Every
candidate keeps the iterate with the lowest V of all it visited, its start included, so
polishing never raises V; one that reaches V = 0 stops there (no later iterate could replace
it), and the batch stops when every candidate has. It is a cheap projection, not a solver:
it ignores the objective, and its time counts as the generator's sampling time.

With the native kernel at every size (backend ``native``, or ``fast`` where it builds) the
whole loop runs in C (:mod:`generators.native_polish`), to the same iterates bit for bit: a
screened pool of 20 one-step candidates per problem, drawn as ``bench run`` draws it, took 17
ms instead of 33 on tabletop and 21 instead of 30 on two-car (``python
benchmarks/pool_speed.py``, docs/measurements/optimal-starts.md#c-loop).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bench.problem import Problem
from generators.native import NativeUnavailable
from generators.native_polish import BETA1, BETA2, EPS, PolishKernel, polish_kernel
from generators.threads import threads_for
from generators.violation_gradient import (
    Backend,
    choose,
    margin_violation,
    native_kernel,
    symbolic_value_and_gradient,
    value_and_gradient,
)

__all__ = ["PolishSettings", "margin_violation", "polish", "polish_and_violation"]


class PolishSettings(BaseModel):
    """How candidates are projected towards feasibility after sampling."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    steps: int = Field(0, ge=0, le=100_000, description="Projected Adam steps on V; 0: none.")
    lr: float = Field(0.02, gt=0.0, le=1.0, allow_inf_nan=False,
                      description="Adam's step, as a fraction of each entry's box span.")
    margin: float = Field(1e-3, ge=0.0, le=1.0, allow_inf_nan=False,
                          description="Aim each constraint this far inside its relaxed bound "
                          "(in the units of g and h, at most 1), so polished candidates hold "
                          "strictly.")
    backend: Backend = Field(
        "auto", description="Who computes grad V: native (the symbolic graph as one "
        "vectorised C loop over the rows, fastest at every size, the whole polish loop in C; "
        "needs a C compiler), torch "
        "(batched autograd), casadi (the symbolic graph per row), compiled (torch through "
        "torch.compile), auto (casadi up to 512 rows; above, native where it "
        "builds, else torch), or fast (native at every size where it builds, else auto's "
        "choice).")


def polish(problem: Problem, x: np.ndarray, y: np.ndarray, settings: PolishSettings,
           batch_size: int = 4096) -> np.ndarray:
    """Candidates x (B, n) for parameters y (B, k) after ``settings.steps`` projected steps."""
    return polish_and_violation(problem, x, y, settings, batch_size, violation=False)[0]


def polish_and_violation(problem: Problem, x: np.ndarray, y: np.ndarray,
                         settings: PolishSettings, batch_size: int = 4096,
                         violation: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`polish`, and V (B,) of the polished candidates (None without ``violation``;
    polish computes it anyway, so asking costs nothing more unless ``steps`` is 0)."""
    x = np.asarray(x, dtype=float)
    if settings.steps == 0 or len(x) == 0:
        return x, (problem.violation(x, y) if violation else None)
    kernel = _loop_kernel(problem, np.shape(y)[1], settings, len(x))
    if kernel is not None:
        return _polish_native(problem, kernel, x, np.asarray(y, float), settings, batch_size)
    out = x.copy()
    for start in range(0, len(x), batch_size):
        rows = slice(start, start + batch_size)
        with threads_for(len(x[rows])):  # a few rows: one thread (generators.threads)
            out[rows] = _polish_batch(problem, x[rows], np.asarray(y, float)[rows], settings)
    # The iterations chose each best iterate (in float32 with the torch backends); keep the
    # start wherever V in float64 (what the tables score) says it was better.
    before, after = problem.violation(x, y), problem.violation(out, y)
    worse = ~(after <= before)
    out[worse] = x[worse]
    return out, np.where(worse, before, after)


def _loop_kernel(problem: Problem, k: int, settings: PolishSettings,
                 rows: int) -> PolishKernel | None:
    """The problem's whole polish loop in C (:mod:`generators.native_polish`) where the
    backend is the native kernel at every size (``native``, or ``fast`` where it builds), else
    None: the loop below, which steps the chosen backend from Python."""
    if settings.backend not in ("native", "fast") or choose(settings.backend, rows,
                                                            problem) != "native":
        return None
    built = polish_kernel(problem, k)
    return None if isinstance(built, NativeUnavailable) else built


def _polish_native(problem: Problem, kernel: PolishKernel, x: np.ndarray, y: np.ndarray,
                   settings: PolishSettings,
                   batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`polish_and_violation` by the C loop: V of the start and of each best iterate
    from the native kernel (the symbolic graph in float64, CasADi's values up to the last bits
    of sin and cos), so no CasADi call is needed around it."""
    out, v = x.copy(), np.empty(len(x))
    lower, upper = (np.asarray(b, dtype=np.float64) for b in problem.bounds())
    finite = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
    if not finite.all():
        v[~finite] = problem.violation(x[~finite], y[~finite])
    rows = np.flatnonzero(finite)
    for start in range(0, len(rows), batch_size):
        chunk = rows[start:start + batch_size]
        best, best_v, _ = kernel(x[chunk], y[chunk], lower, upper - lower, settings.margin,
                                 settings.lr, settings.steps)
        v_start = native_kernel(problem)(x[chunk], y[chunk], np.zeros(1))[0][:, 0]
        worse = ~(best_v <= v_start)  # the start itself, where it was better (or V is NaN)
        out[chunk] = np.where(worse[:, None], x[chunk], best)
        v[chunk] = np.where(worse, v_start, best_v)
    return out, v


def _polish_batch(problem: Problem, x: np.ndarray, y: np.ndarray,
                  settings: PolishSettings) -> np.ndarray:
    # The iterate and Adam's state are float64, as CasADi's V and gradient are, so with CasADi
    # or the native kernel each candidate's best iterate is chosen in the precision the tables
    # score; the torch backends evaluate V in float32. The loop runs on numpy arrays (a few
    # microseconds an operation where torch's small-tensor calls took ten times as long).
    finite = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
    lower, upper = (np.asarray(b, dtype=np.float64) for b in problem.bounds())
    span = upper - lower
    y = np.where(finite[:, None], y, 0.0)
    start = np.where(finite[:, None], x, 0.0)
    z = np.clip((start - lower) / span, 0.0, 1.0)
    adam = _Adam(z, settings.lr)
    best = start.copy()
    best_v = np.full(len(x), np.inf)
    active = np.arange(len(x))
    for step in range(settings.steps + 1):
        # A candidate at V = 0 keeps that iterate (a later one is never strictly better) and
        # Adam is elementwise, so it leaves the batch: the rest move as they would with it.
        current = lower + z[active] * span
        chosen = choose(settings.backend, len(active), problem)
        if chosen in ("casadi", "native"):
            v, grad = symbolic_value_and_gradient(problem, current, y[active], settings.margin,
                                                  chosen)
        else:
            import torch

            v32, grad32 = value_and_gradient(
                problem, torch.from_numpy(current).float(),
                torch.from_numpy(y[active]).float(), settings.margin, settings.backend)
            v, grad = v32.double().numpy(), grad32.double().numpy()
        better = v < best_v[active]  # keep each candidate's best iterate
        best[active[better]] = current[better]
        best_v[active] = np.where(better, v, best_v[active])
        still = best_v[active] > 0.0
        if step == settings.steps or not still.any():
            break
        full = np.zeros_like(z)
        full[active[still]] = grad[still] * span  # d V_margin / d z
        active = active[still]
        adam.step(full)
        np.clip(z, 0.0, 1.0, out=z)
    best[~finite] = x[~finite]
    return best


class _Adam:
    """Adam with torch's defaults (betas 0.9 and 0.999, eps 1e-8) on a float64 array, in place:
    the operations of torch.optim.Adam's single-tensor step in its order, each one IEEE-rounded
    (numpy fuses no multiply with an add, where torch's vectorised kernels may), so the iterates
    are the same on every machine and the same as the C loop's
    (:mod:`generators.native_polish`, tests/test_native_polish.py)."""

    beta1, beta2, eps = BETA1, BETA2, EPS

    def __init__(self, param: np.ndarray, lr: float) -> None:
        self.param, self.lr, self.steps = param, lr, 0
        self.exp_avg = np.zeros_like(param)
        self.exp_avg_sq = np.zeros_like(param)

    def step(self, grad: np.ndarray) -> None:
        self.steps += 1
        bias1 = 1.0 - self.beta1 ** self.steps
        bias2 = math.sqrt(1.0 - self.beta2 ** self.steps)
        self.exp_avg += (1 - self.beta1) * (grad - self.exp_avg)
        self.exp_avg_sq *= self.beta2
        self.exp_avg_sq += (1 - self.beta2) * grad * grad
        denom = np.sqrt(self.exp_avg_sq) / bias2 + self.eps
        self.param -= (self.lr / bias1) * (self.exp_avg / denom)
