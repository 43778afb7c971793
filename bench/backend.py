"""The two evaluation backends a problem's mathematics is written against.

A problem writes its dynamics and constraints once, as functions of *components*: plain
sequences whose items support ``+ - * / **`` and whose elementary functions come from an
``Ops`` namespace passed in. With :func:`casadi_ops` the items are CasADi ``SX`` scalars
(symbolic, for solvers with exact derivatives); with :func:`torch_ops` they are torch tensors
of shape ``(B,)`` or ``(B, nodes)`` (batched, differentiable, for training and scoring).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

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
    )


@cache
def torch_ops() -> Ops:
    import torch

    return Ops(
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
    )
