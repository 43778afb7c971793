"""Symmetries of a problem family: maps g under which P_y and P_{g(y)} are the same NLP.

A :class:`Symmetry` acts on x and on y as a signed permutation plus an offset,

    g(x)_j = sign_j * x[index_j] + offset_j        (and likewise for y),

and promises three things, which :func:`bench.conformance.problems.check_symmetries` tests for
every problem that declares one:

* g(x) satisfies P_{g(y)}'s constraints exactly when x satisfies P_y's, with the same V and the
  same cost J (the constraint vector is only reordered);
* g maps the box bounds of x and the ranges of y onto themselves;
* ``sample_params`` draws g(y) as often as y, so a model trained on g-mapped solutions sees
  problems from the distribution it is tested on.

Under these, the solutions a solver finds from uniform starts in a symmetric box are
distributed equivariantly, p(g(x) | g(y)) = p(x | y), and a training set can be multiplied by
the problem's group for free (the diffusion generators' training option). A problem declares
generators (:meth:`bench.problem.Problem.symmetries`); :func:`group` closes them.

Example: a square table with the start at its centre keeps its 8 rotations and reflections
(with the controls turned alike); with three interchangeable obstacles, times their 6 orders,
that is a group of 48.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.errors import BenchError

MAX_GROUP = 100_000


@dataclass(frozen=True, eq=False)
class Symmetry:
    """One map g on (x, y); see the module docstring for what it promises."""

    name: str
    x_index: np.ndarray
    x_sign: np.ndarray
    x_offset: np.ndarray
    y_index: np.ndarray
    y_sign: np.ndarray
    y_offset: np.ndarray

    @classmethod
    def identity(cls, n: int, k: int) -> Symmetry:
        return cls("identity", np.arange(n), np.ones(n), np.zeros(n),
                   np.arange(k), np.ones(k), np.zeros(k))

    @classmethod
    def build(cls, name: str, n: int, k: int,
              x: Mapping[int, tuple[int, float, float]] | None = None,
              y: Mapping[int, tuple[int, float, float]] | None = None) -> Symmetry:
        """g from the entries it changes: ``{j: (source, sign, offset)}`` sets
        g(.)_j = sign * (.)[source] + offset; every other entry is kept."""
        g = cls.identity(n, k)
        for mapping, (index, sign, offset) in (
                (x or {}, (g.x_index, g.x_sign, g.x_offset)),
                (y or {}, (g.y_index, g.y_sign, g.y_offset))):
            for j, (source, s, o) in mapping.items():
                index[j], sign[j], offset[j] = source, s, o
        return cls(name, g.x_index, g.x_sign, g.x_offset, g.y_index, g.y_sign, g.y_offset)

    def __post_init__(self) -> None:
        for part, size in (("x", len(self.x_index)), ("y", len(self.y_index))):
            index = np.asarray(getattr(self, f"{part}_index"))
            if sorted(index.tolist()) != list(range(size)):
                raise BenchError(f"symmetry {self.name!r}: its {part} index is not a "
                                 f"permutation of 0..{size - 1}")
            sign = np.asarray(getattr(self, f"{part}_sign"), float)
            if not np.all(np.abs(sign) == 1.0):
                raise BenchError(f"symmetry {self.name!r}: its {part} signs must be +1 or -1")
            object.__setattr__(self, f"{part}_index", index.astype(np.int64))
            object.__setattr__(self, f"{part}_sign", sign)
            object.__setattr__(self, f"{part}_offset",
                               np.asarray(getattr(self, f"{part}_offset"), float))

    def apply_x(self, x: Any) -> Any:
        """g(x) for rows x (..., n), numpy or torch."""
        return _apply(x, self.x_index, self.x_sign, self.x_offset)

    def apply_y(self, y: Any) -> Any:
        """g(y) for rows y (..., k), numpy or torch."""
        return _apply(y, self.y_index, self.y_sign, self.y_offset)

    def then(self, other: Symmetry) -> Symmetry:
        """``other`` after ``self``: x -> other(self(x))."""
        parts = []
        for p in ("x", "y"):
            ia, sa, oa = (getattr(self, f"{p}_{w}") for w in ("index", "sign", "offset"))
            ib, sb, ob = (getattr(other, f"{p}_{w}") for w in ("index", "sign", "offset"))
            parts += [ia[ib], sa[ib] * sb, oa[ib] * sb + ob]
        return Symmetry(f"{self.name} then {other.name}", *parts)

    def key(self) -> bytes:
        return b"".join(np.round(a, 9).tobytes() for a in (
            self.x_index, self.x_sign, self.x_offset, self.y_index, self.y_sign, self.y_offset))


def _apply(values: Any, index: np.ndarray, sign: np.ndarray, offset: np.ndarray) -> Any:
    if isinstance(values, np.ndarray):
        return values[..., index] * sign + offset
    import torch

    tensor: torch.Tensor = values
    as_t = dict(dtype=tensor.dtype, device=tensor.device)
    return (tensor[..., torch.as_tensor(index, device=tensor.device)]
            * torch.as_tensor(sign, **as_t) + torch.as_tensor(offset, **as_t))


def close(generators: Iterable[Symmetry], n: int, k: int,
          limit: int = MAX_GROUP) -> list[Symmetry]:
    """The group the generators generate, identity first (one element per distinct map)."""
    generators = list(generators)
    identity = Symmetry.identity(n, k)
    for g in generators:
        if len(g.x_index) != n or len(g.y_index) != k:
            raise BenchError(f"symmetry {g.name!r} acts on x of size {len(g.x_index)} and y "
                             f"of size {len(g.y_index)}; the problem has n = {n}, k = {k}")
    elements, seen = [identity], {identity.key()}
    frontier = [identity]
    while frontier:
        nxt = []
        for a in frontier:
            for g in generators:
                b = a.then(g)
                key = b.key()
                if key in seen:
                    continue
                if len(elements) >= limit:
                    raise BenchError(f"the symmetries generate more than {limit} elements")
                seen.add(key)
                elements.append(b)
                nxt.append(b)
        frontier = nxt
    return elements


def group(problem: Any) -> list[Symmetry]:
    """Every element of the problem's symmetry group, the identity first."""
    return close(problem.symmetries(), problem.n, problem.k)
