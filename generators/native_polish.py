"""The whole polish loop (:mod:`generators.polish`) as one C function: projected Adam on
V_margin for every candidate, V and its gradient from the problem's symbolic graph, with no
Python between the steps.

``bench run`` polishes one problem's pool at a time (20 rows): there the loop in Python paid
about 0.4 ms a step in numpy and torch calls around a 0.1-ms kernel, so 100 steps cost 30-40 ms
on the development machine, more than the solve the pool saves. Here each step is the
kernel's loop over the rows (vectorised, as :mod:`generators.native` writes it) and Adam's
update of the rows still moving, in the same library.

The loop is the Python one's (Adam with torch's defaults, betas 0.9 and 0.999, eps 1e-8, its
operations in the order of torch.optim.Adam's single-tensor step; each candidate keeps its
lowest-V iterate and leaves at V = 0), in IEEE double without fused multiply-adds
(``-ffp-contract=off``), so the same on every machine up to the math library's sin and cos.
torch's vectorised Adam may fuse a multiply and an add where this does not, so the two loops'
iterates can differ in the last bits; tests/test_native_polish.py bounds the difference and
checks this loop against the same loop in numpy.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from typing import Any

import numpy as np

from generators.native import NativeUnavailable, densified, instructions, load_library

__all__ = ["PolishKernel", "emit_polish"]

BETA1, BETA2, EPS = 0.9, 0.999, 1e-8


def emit_polish(function: Any, n: int) -> str:
    """C source of the polish loop around the SX ``function`` (x (n), y, margin) -> (V,
    d V_margin / d x), for candidates of n entries held as (n, rows)."""
    dense = densified(function)
    load_x = "(lower[{j}] + z[{j} * rows + r] * span[{j}])"
    body = instructions(
        dense,
        lambda i, j: (load_x.format(j=j) if i == 0 else
                      f"y[{j} * rows + r]" if i == 1 else "margin"),
        lambda i, j: "v[r]" if i == 0 else f"g[{j} * rows + r]")
    work = ", ".join(f"w{i}" for i in range(dense.sz_w()))
    lines = "\n      ".join(body)
    return f"""/* polish loop around {function.name()}, written by trajbench's
   generators.native_polish */
#include <math.h>
#include <float.h>

static double nan_to_num(double g) {{  /* numpy's nan_to_num */
  return isnan(g) ? 0.0 : (isinf(g) ? (g > 0.0 ? DBL_MAX : -DBL_MAX) : g);
}}

long kernel(const double* restrict x0, const double* restrict y,
            const double* restrict lower, const double* restrict span, double margin,
            double lr, long steps, double* restrict z, double* restrict m1,
            double* restrict m2, double* restrict g, double* restrict v,
            double* restrict best, double* restrict best_v, long rows) {{
  const long n = {n};
  for (long i = 0; i < n; ++i)
    for (long r = 0; r < rows; ++r) {{
      double t = (x0[i * rows + r] - lower[i]) / span[i];
      z[i * rows + r] = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
      m1[i * rows + r] = 0.0;
      m2[i * rows + r] = 0.0;
    }}
  for (long r = 0; r < rows; ++r) best_v[r] = INFINITY;
  long step = 0;
  for (;; ++step) {{
    #pragma omp simd
    for (long r = 0; r < rows; ++r) {{
      double {work};
      {lines}
    }}
    long left = 0;
    for (long r = 0; r < rows; ++r) {{
      if (v[r] < best_v[r]) {{  /* V >= 0: a row at V = 0 is never updated again */
        best_v[r] = v[r];
        for (long i = 0; i < n; ++i)
          best[i * rows + r] = lower[i] + z[i * rows + r] * span[i];
      }}
      left += best_v[r] > 0.0;
    }}
    if (step == steps || left == 0) break;
    const double bias1 = 1.0 - pow({BETA1!r}, (double) (step + 1));
    const double bias2 = sqrt(1.0 - pow({BETA2!r}, (double) (step + 1)));
    const double rate = lr / bias1;
    for (long i = 0; i < n; ++i)
      for (long r = 0; r < rows; ++r) {{
        if (!(best_v[r] > 0.0)) continue;
        const long k = i * rows + r;
        const double gz = nan_to_num(g[k]) * span[i];
        m1[k] = m1[k] + {1 - BETA1!r} * (gz - m1[k]);
        m2[k] = m2[k] * {BETA2!r} + {1 - BETA2!r} * gz * gz;
        const double t = z[k] - rate * (m1[k] / (sqrt(m2[k]) / bias2 + {EPS!r}));
        z[k] = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
      }}
  }}
  return step;
}}
"""


class PolishKernel:
    """The compiled polish loop of one problem: ``kernel(x, y, lower, span, margin, lr,
    steps)`` -> (each row's lowest-V iterate (rows, n), its V (rows,), steps taken)."""

    def __init__(self, function: Any, n: int, k: int) -> None:
        self.n, self.k = n, k
        self._function = load_library(emit_polish(function, n))
        self._function.restype = ctypes.c_long
        pointer, real, long = ctypes.c_void_p, ctypes.c_double, ctypes.c_long
        self._function.argtypes = [pointer] * 4 + [real, real, long] + [pointer] * 7 + [long]

    def __call__(self, x: np.ndarray, y: np.ndarray, lower: np.ndarray, span: np.ndarray,
                 margin: float, lr: float, steps: int) -> tuple[np.ndarray, np.ndarray, int]:
        rows = len(x)
        if x.shape != (rows, self.n) or y.shape != (rows, self.k):
            raise ValueError(f"polish kernel: x {x.shape} and y {y.shape} for n = {self.n}, "
                             f"k = {self.k}")
        columns = [np.ascontiguousarray(np.asarray(a, dtype=np.float64).T) for a in (x, y)]
        bounds = [np.ascontiguousarray(b, dtype=np.float64) for b in (lower, span)]
        scratch = [np.empty((self.n, rows)) for _ in range(4)]  # z, m1, m2, g
        v, best, best_v = np.empty(rows), np.empty((self.n, rows)), np.empty(rows)
        arrays = [*columns, *bounds]
        pointers = [a.ctypes.data_as(ctypes.c_void_p) for a in arrays]
        outputs = [a.ctypes.data_as(ctypes.c_void_p) for a in (*scratch, v, best, best_v)]
        taken = self._function(*pointers, float(margin), float(lr), int(steps), *outputs, rows)
        return best.T.copy(), best_v, int(taken)


@lru_cache(maxsize=32)
def polish_kernel(problem: Any, k: int) -> PolishKernel | NativeUnavailable:
    """The polish loop of one problem (parameters of k entries), built once per process (the
    library is cached on disk by its source), or why it cannot be built."""
    from generators.violation_gradient import margin_function

    try:
        return PolishKernel(margin_function(problem), problem.n, k)
    except NativeUnavailable as error:
        return error
