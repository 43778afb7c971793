"""V and the gradient of V_margin for a batch of candidates, for steering and polishing.

Four backends compute the same numbers:

* ``native``: the problem's symbolic V and its exact gradient (the CasADi graph the
  refiners solve, with the margin as an input) as one C loop over the rows that the compiler
  vectorises (:mod:`generators.native`; built once per problem by the system's C compiler in
  seconds, cached on disk). Float64, CasADi's values, and the fastest of the four at every
  batch size measured (``python benchmarks/violation_speed.py``);
* ``torch``: the problem's batched torch V and autograd. Its cost barely depends on the batch
  (a few dozen small tensor operations per rollout step), so it wins on big batches;
* ``casadi``: the problem's symbolic V (:meth:`bench.problem.Problem.symbolic`, the graph the
  refiners solve) with its exact gradient, mapped over the batch. It costs a fixed amount per
  row, so it wins on the small batches ``bench run`` samples (K candidates of one problem at a
  time): at 10 rows, 0.3 ms (tabletop) and 0.5 ms (two-car) against 30-40 ms for torch; about
  even near 1,000 rows (``python benchmarks/violation_speed.py``);
* ``compiled``: the torch path through ``torch.compile`` (dynamic shapes, compiled once per
  process and problem; the first call takes minutes with a cold inductor cache, seconds with
  a warm one). It fuses the rollout into vectorised kernels: at 1,024 rows 2-3x faster than
  either; opt-in, for big batches. :func:`compiled_violation` is the same compiled V, for
  callers that need the graph (the hybrid loss's ``compile_violation``).

``auto`` takes CasADi up to :data:`CASADI_MAX_ROWS` rows and, above, ``native`` where a C
compiler builds the problem's kernel, else torch (with one warning saying why).

V_margin is V with every relaxed bound tightened by ``margin``:
sum_i max(0, g_i - r_i + margin) + sum_j max(0, |h_j| - r_j + margin), with the problem's own
relaxations r (:meth:`bench.problem.Problem.relaxations`: ``violation_relax`` unless a
constraint group sets its own); at margin = r an equality's term is |h_j|. The value returned
beside the gradient is V itself (margin 0), which callers use to keep each candidate's best
iterate.
"""

from __future__ import annotations

from functools import cache, lru_cache
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from bench.backend import casadi_positive, hinge_terms
from bench.problem import Problem
from generators.native import Kernel, NativeUnavailable, warn

if TYPE_CHECKING:  # torch is imported where V is computed: listing a plugin needs none of it
    import torch

Backend = Literal["auto", "fast", "torch", "casadi", "compiled", "native"]
Chosen = Literal["torch", "casadi", "compiled", "native"]
# Above this many rows, torch's batched V is as fast as CasADi's per-row graph (measured on
# the 2-core development machine: even near 1,000 rows on both problems).
CASADI_MAX_ROWS = 512
# torch.compile's backend for ``compiled`` and :func:`compiled_violation`; tests swap in
# "eager" (graph capture only).
COMPILE_BACKEND = "inductor"


def margin_violation(problem: Problem, x: Any, y: Any, margin: float) -> Any:
    """V_margin(x, y) per row (torch, differentiable)."""
    _, ineq, eq = problem.evaluate(x, y)
    return problem.violation_of(ineq, eq, margin)


def choose(backend: Backend, rows: int, problem: Problem) -> Chosen:
    """The backend that computes V for ``rows`` rows of ``problem``: ``backend`` itself
    unless it is ``auto``: CasADi up to :data:`CASADI_MAX_ROWS` rows, above that the native
    kernel (built on first use, seconds, once per problem and machine) or, where it cannot be
    built, torch. Small batches keep CasADi, so that runs of them (``bench run`` samples 10
    rows at a time) never wait on a compiler unasked: at 10 rows the kernel saves about 1 ms a
    call, so its build (seconds to minutes) pays after some 10,000 calls; ``native`` asks for
    it at every size. ``fast``: the native kernel at every size where it builds (its first
    build is waited for, once per problem and machine), else what ``auto`` chooses."""
    if backend == "fast":
        if native_kernel(problem, strict=False, asked="fast",
                         fallback="auto's choice") is not None:
            return "native"
        asked = "fast"
    elif backend != "auto":
        return backend
    else:
        asked = "auto"
    if rows <= CASADI_MAX_ROWS:
        return "casadi"
    # where fast found no kernel it has warned; this is the same cached build, and the same
    # warning's key, so it says nothing twice
    fallback = "auto's choice" if asked == "fast" else "torch"
    kernel = native_kernel(problem, strict=False, asked=asked, fallback=fallback)
    return "native" if kernel is not None else "torch"


def native_kernel(problem: Problem, strict: bool = True, asked: str = "auto",
                  fallback: str = "torch") -> Kernel | None:
    """The problem's native kernel (x, y, margin) -> (V, d V_margin / d x). Where it cannot be
    built: :class:`~generators.native.NativeUnavailable` with ``strict``, else None (with one
    warning per problem and process saying why: the backend ``asked`` uses ``fallback``)."""
    built = _native(problem)
    if isinstance(built, NativeUnavailable):
        if strict:
            raise NativeUnavailable(f"backend 'native' for problem {problem.name!r}: {built}")
        _warn_fallback(problem, built, asked, fallback)
        return None
    return built


@lru_cache(maxsize=32)
def _warn_fallback(problem: Problem, why: NativeUnavailable, asked: str,
                   fallback: str) -> None:
    warn(f"violation_backend {asked} for problem {problem.name!r} uses {fallback}, not the "
         f"native kernel: {why}")


@lru_cache(maxsize=32)
def _native(problem: Problem) -> Kernel | NativeUnavailable:
    try:
        return Kernel(margin_function(problem))
    except NativeUnavailable as error:
        return error


def value_and_gradient(problem: Problem, x: torch.Tensor, y: torch.Tensor, margin: float,
                       backend: Backend = "auto") -> tuple[torch.Tensor, torch.Tensor]:
    """(V (B,), d V_margin / d x (B, n)) at ``x`` (B, n) for parameters ``y`` (B, k), as
    tensors of x's dtype and device, with no graph attached. Non-finite gradient entries
    are 0."""
    import torch

    chosen = choose(backend, len(x), problem)
    if chosen in ("native", "casadi"):
        v, grad = symbolic_value_and_gradient(problem, x.detach().cpu().double().numpy(),
                                              y.detach().cpu().double().numpy(), margin,
                                              chosen)
        return (torch.as_tensor(v, dtype=x.dtype, device=x.device),
                torch.as_tensor(grad, dtype=x.dtype, device=x.device))
    if chosen == "compiled":
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            value, v = compiled_violation(problem, margin)(xg, y.to(x.dtype))
            (grad,) = torch.autograd.grad(value.sum(), xg)
        return v.detach(), torch.nan_to_num(grad)
    with torch.enable_grad():
        xg = x.detach().requires_grad_(True)
        _, ineq, eq = problem.evaluate(xg, y.to(x.dtype))
        value = problem.violation_of(ineq, eq, margin)
        (grad,) = torch.autograd.grad(value.sum(), xg)
    with torch.no_grad():
        v = problem.violation_of(ineq.detach(), eq.detach())
    return v, torch.nan_to_num(grad)


def symbolic_value_and_gradient(problem: Problem, x: np.ndarray, y: np.ndarray, margin: float,
                                chosen: Literal["native", "casadi"]
                                ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`value_and_gradient` through the symbolic graph (the native kernel or CasADi's
    map), on float64 arrays: (V (B,), d V_margin / d x (B, n), non-finite entries 0)."""
    if chosen == "native":
        v, grad = native_kernel(problem)(x, y, np.array([float(margin)]))
        v = v[:, 0]
    else:
        v, grad = _casadi(problem, x, y, margin)
    # nan_to_num costs more than the check (polish calls this at every step)
    return v, (grad if np.isfinite(grad).all() else np.nan_to_num(grad))


def native_violation(problem: Problem) -> Any:
    """(x, y) -> V per row with a graph: the native kernel's V forward and its exact
    d V / d x backward (y gets no gradient), for callers that backpropagate through V (the
    hybrid loss's ``native_violation``). V is computed in float64 and returned in x's dtype;
    x stays where it is (the kernel runs on the CPU). Raises
    :class:`~generators.native.NativeUnavailable` where the kernel cannot be built."""
    kernel = native_kernel(problem)

    function = _native_function()

    def violation(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return function.apply(x, y, kernel)

    return violation


@cache
def _native_function() -> Any:
    """The autograd function of :func:`native_violation` (defined on first use: it needs
    torch)."""
    import torch

    class NativeViolation(torch.autograd.Function):
        @staticmethod
        def forward(ctx: Any, x: torch.Tensor, y: torch.Tensor, kernel: Kernel) -> torch.Tensor:
            v, grad = kernel(x.detach().cpu().double().numpy(),
                             y.detach().cpu().double().numpy(), np.zeros(1))
            ctx.save_for_backward(torch.as_tensor(grad, dtype=x.dtype, device=x.device))
            return torch.as_tensor(v[:, 0], dtype=x.dtype, device=x.device)

        @staticmethod
        def backward(ctx: Any, grad_v: torch.Tensor) -> tuple[torch.Tensor, None, None]:
            (grad,) = ctx.saved_tensors
            return grad_v.unsqueeze(1) * grad, None, None

    return NativeViolation


def compiled_violation(problem: Problem, margin: float = 0.0) -> Any:
    """(x, y) -> (V_margin with its graph, V detached) per row, through torch.compile with
    dynamic shapes (so a varying number of rows compiles once), built once per problem,
    margin and :data:`COMPILE_BACKEND`. It calls the batched core that
    :meth:`bench.problem.Problem.evaluate` wraps: callers pass finite inputs of the right
    shape, so evaluate's checks are not needed (and would break the graph)."""
    return _compiled(problem, float(margin), COMPILE_BACKEND)


@lru_cache(maxsize=32)
def _compiled(problem: Problem, margin: float, backend: str) -> Any:
    import torch

    return torch.compile(_core(problem, margin), dynamic=True, backend=backend)


def _core(problem: Problem, margin: float) -> Any:
    """What ``compiled`` compiles: (x (B, n), y (B, k)) -> (V_margin, V) per row, in one
    graph: the relaxations are read outside it (read inside, they broke it into five, and
    two-car V + gradient at 1,024 rows took 1.2x as long, timed in one process)."""
    import torch

    relaxations = problem.relaxations_like(torch.empty(0, dtype=torch.float64))

    def core(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, ineq, eq = problem.evaluate_unchecked(x, y)
        relax = tuple(r if isinstance(r, float) else r.to(ineq.device, ineq.dtype)
                      for r in relaxations)
        return (problem.violation_of(ineq, eq, margin, relax),
                problem.violation_of(ineq.detach(), eq.detach(), 0.0, relax))

    return core


def _casadi(problem: Problem, x: np.ndarray, y: np.ndarray,
            margin: float) -> tuple[np.ndarray, np.ndarray]:
    function = _mapped(margin_function(problem), len(x))
    v, grad = function(x.T, y.T, np.full((1, len(x)), float(margin)))
    return np.asarray(v).reshape(-1), np.asarray(grad).T


@lru_cache(maxsize=32)
def margin_function(problem: Problem) -> Any:
    """CasADi function (x, y, margin) -> (V, grad V_margin) of one problem instance (problems
    are cached per settings by the registry, so this cache keys on the object)."""
    import casadi as ca

    nlp = problem.symbolic()
    margin = ca.SX.sym("margin")
    relax = tuple(ca.DM(r) for r in problem.relaxations())

    def relaxed(margin: Any) -> Any:
        value = ca.SX(0)
        for terms in hinge_terms(nlp.ineq, nlp.eq, relax, margin, casadi_positive, ca.fabs):
            if terms.numel():
                value += ca.sum1(terms)
        return value

    value, tightened = relaxed(0.0), relaxed(margin)
    # common subexpressions merged (the rollout's sines and cosines appear in V and again in
    # its gradient): the same operations on the same values, so the same numbers, and
    # CasADi's interpreter evaluates two-car's graph in 0.73x the time
    return ca.Function("V_and_grad", [nlp.w, nlp.y, margin],
                       ca.cse([value, ca.gradient(tightened, nlp.w)]))


@lru_cache(maxsize=64)
def _mapped(function: Any, rows: int) -> Any:
    return function.map(rows, "serial")
