"""The two evaluation backends a problem's mathematics is written against.

A problem writes its dynamics and constraints once, as functions of *components*: plain
sequences whose items support ``+ - * / **`` and whose elementary functions come from an
``Ops`` namespace passed in. With :func:`casadi_ops` the items are CasADi ``SX`` scalars
(symbolic, for solvers with exact derivatives); with :func:`torch_ops` they are torch tensors
of shape ``(B,)`` or ``(B, nodes)`` (batched, differentiable, for training and scoring).

Shapes a plugin author sees with torch: in ``OptimalControlProblem.path_inequalities`` each state
component is ``(B, N+1)`` (all nodes at once) and each parameter ``(B, 1)``, so ordinary
broadcasting evaluates every node in one call; everywhere else components are ``(B,)``.
Write ``max``/``min`` as ``ops.fmax``/``ops.fmin`` (CasADi's names); both accept a number on
either side.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import casadi as ca
    import torch

Fn = Callable[..., Any]


@dataclass(frozen=True)
class Ops:
    """Elementary functions of one backend; ``batched`` tells whether items carry a batch axis."""

    name: str
    batched: bool
    sin: Fn
    cos: Fn
    tan: Fn
    exp: Fn
    log: Fn
    sqrt: Fn
    tanh: Fn
    atan2: Fn
    fabs: Fn
    fmax: Fn
    fmin: Fn


@cache
def casadi_ops() -> Ops:
    import casadi as ca

    return Ops(
        name="casadi",
        batched=False,
        sin=ca.sin,
        cos=ca.cos,
        tan=ca.tan,
        exp=ca.exp,
        log=ca.log,
        sqrt=ca.sqrt,
        tanh=ca.tanh,
        atan2=ca.atan2,
        fabs=ca.fabs,
        fmax=ca.fmax,
        fmin=ca.fmin,
    )


_TORCH_OPS: list[Ops] = []  # filled on first use; a plain list, which torch.compile traces
# without the warnings it gives for functools caches


def torch_ops() -> Ops:
    """The torch operations, built once (importing torch only when first asked)."""
    if _TORCH_OPS:
        return _TORCH_OPS[0]
    import torch

    _TORCH_OPS.append(Ops(
        name="torch",
        batched=True,
        sin=torch.sin,
        cos=torch.cos,
        tan=torch.tan,
        exp=torch.exp,
        log=torch.log,
        sqrt=torch.sqrt,
        tanh=torch.tanh,
        atan2=torch.atan2,
        fabs=torch.abs,
        fmax=lambda a, b: torch.maximum(*torch.broadcast_tensors(*_tensors(a, b))),
        fmin=lambda a, b: torch.minimum(*torch.broadcast_tensors(*_tensors(a, b))),
    ))
    return _TORCH_OPS[0]


def _tensors(a: Any, b: Any) -> tuple[Any, Any]:
    """Both operands as tensors (one may be a Python number), for torch's binary maximum."""
    import torch

    like = a if torch.is_tensor(a) else b
    return torch.as_tensor(a, dtype=like.dtype), torch.as_tensor(b, dtype=like.dtype)


def hinge_terms(ineq: Any, eq: Any, relaxations: tuple[Any, Any], margin: Any,
                positive: Fn, absolute: Fn) -> tuple[Any, Any]:
    """V's terms, the one formula of V that every evaluation of it uses (numpy, torch, the
    CasADi graph the native kernel is generated from): max(0, g_i - r_i + margin) for each row
    of g and max(0, |h_j| - r_j + margin) for each row of h, r the relaxations. ``positive`` is
    the backend's max(0, .) (torch.relu, whose gradient at 0 is 0), ``absolute`` its |.|."""
    relax_ineq, relax_eq = relaxations
    return positive(ineq - relax_ineq + margin), positive(absolute(eq) - relax_eq + margin)


def casadi_positive(value: Any) -> Any:
    """max(0, value) in CasADi, for :func:`hinge_terms`."""
    import casadi as ca

    return ca.fmax(value, 0)


def numpy_positive(value: Any) -> Any:
    """max(0, value) in numpy, for :func:`hinge_terms`."""
    import numpy as np

    return np.maximum(value, 0.0)


def flatten_casadi(items: Sequence[Any]) -> ca.SX:
    """Constraint items (scalars or vectors) as one CasADi column, in order."""
    import casadi as ca

    if not items:
        return ca.SX(0, 1)
    return ca.vertcat(*[ca.vec(ca.SX(item)) for item in items])


def flatten_torch(items: Sequence[Any], batch: int, like: torch.Tensor) -> torch.Tensor:
    """Constraint items (numbers, (B,) or (B, r) tensors) as one (B, sum r) tensor."""
    import torch

    if not items:
        return like.new_zeros((batch, 0))
    columns = [
        item.reshape(batch, -1) if torch.is_tensor(item) else like.new_full((batch, 1), item)
        for item in items
    ]
    return torch.cat(columns, dim=1)


def torch_expand(value: Any, batch: int, like: torch.Tensor) -> torch.Tensor:
    """A scalar or (B,) expression as a (B,) tensor of ``like``'s dtype and device."""
    import torch

    if torch.is_tensor(value):
        return value.expand(batch) if value.ndim == 0 else value.reshape(batch)
    return like.new_full((batch,), float(value))
