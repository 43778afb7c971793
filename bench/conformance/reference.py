"""The suite's own problem: a small optimal-control problem that uses every feature of
:class:`bench.ocp.OptimalControlProblem` and whose optimum is known in closed form.

A point mass m moves in the plane from rest at the origin, along the line p_y = k p_x, to rest
at p_x = d, in a fixed time T, with minimum effort:

    state s = (p_x, p_y, v_x, v_y),   control u = (F_x, F_y) (forces, held over each step)
    dynamics  dp/dt = v,  dv/dt = F / m            (y in the dynamics: m is a parameter)
    min       J = integral_0^T |F|^2 dt             (a running cost, no terminal cost)
    path      p_y - k p_x = 0 at nodes 1..N         (a path equality)
              |v_x| <= v_max at nodes 0..N          (path inequalities, inactive at the optimum)
    terminal  p_x - d = 0,  v_x = 0                 (terminal equalities)
    y = (d, k, m)

RK4 integrates this (quadratic in time over a step) exactly, so the NLP's optimum is the
minimum-norm solution of two linear equations in F_x (with F_y = k F_x), computed with numpy
alone in :meth:`ReferenceTransfer.optimum`: an answer a refiner's result is compared with
that depends on nothing the refiner or the problem's own code computes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import Field

from bench.backend import Ops
from bench.ocp import ConstraintInfo, OCPSettings, OptimalControlProblem
from bench.problem import ParamSpec


class ReferenceSettings(OCPSettings):
    """Settings of :class:`ReferenceTransfer` (small, so that every check is quick)."""

    horizon: int = Field(8, ge=1, le=10_000, description="Number of control steps N.")
    final_time: float | None = Field(1.0, gt=0.0, description="Fixed final time T.")
    force_max: float = Field(50.0, gt=0.0, description="Box bound |F_x|, |F_y| <= force_max.")
    v_max: float = Field(20.0, gt=0.0, description="Path bound |v_x| <= v_max (inactive).")


class ReferenceTransfer(OptimalControlProblem):
    """Minimum-effort rest-to-rest transfer along a line (the conformance suite's problem)."""

    name = "conformance_reference"
    description = ("Conformance reference: minimum-effort transfer along a line, fixed T, "
                   "path and terminal equalities, optimum in closed form")
    Settings = ReferenceSettings
    settings: ReferenceSettings
    state_names = ("p_x", "p_y", "v_x", "v_y")
    state_units = ("m", "m", "m/s", "m/s")
    control_names = ("F_x", "F_y")
    control_units = ("N", "N")
    time_unit = "s"

    def param_space(self) -> list[ParamSpec]:
        return [ParamSpec(name="d", low=0.5, high=1.5, description="target p_x [m]"),
                ParamSpec(name="k", low=-1.0, high=1.0, description="slope of the line"),
                ParamSpec(name="m", low=0.5, high=2.0, description="mass [kg]")]

    def sample_params(self, rng: np.random.Generator, m: int) -> np.ndarray:
        spec = self.param_space()
        return rng.uniform([p.low for p in spec], [p.high for p in spec], size=(m, len(spec)))

    def initial_state(self, y: Sequence[Any], ops: Ops) -> list[Any]:
        return [0.0, 0.0, 0.0, 0.0]

    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                 ops: Ops) -> list[Any]:
        mass = y[2]
        return [s[2], s[3], u[0] / mass, u[1] / mass]

    def control_bounds(self) -> tuple[list[float], list[float]]:
        f = self.settings.force_max
        return [-f, -f], [f, f]

    def terminal_cost(self, t: Any, s_final: Sequence[Any], y: Sequence[Any], ops: Ops) -> Any:
        return 0.0

    def running_cost(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                     ops: Ops) -> Any:
        return u[0] ** 2 + u[1] ** 2

    def cost_formula(self) -> str:
        return "J = integral_0^T (F_x^2 + F_y^2) dt (minimum effort)"

    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        v = self.settings.v_max
        return [s[2] - v, -s[2] - v]

    def path_constraint_info(self) -> list[tuple[str, ...]]:
        v = self.settings.v_max
        return [ConstraintInfo("speed max", f"v_x - {v:g} <= 0", "speed"),
                ConstraintInfo("speed min", f"-v_x - {v:g} <= 0", "speed")]

    def path_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[1] - y[1] * s[0]]

    def path_equality_info(self) -> list[tuple[str, ...]]:
        return [ConstraintInfo("on the line", "p_y - k p_x = 0", "line")]

    def terminal_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[0] - y[0], s[2]]

    def terminal_equality_info(self) -> list[tuple[str, ...]]:
        return [ConstraintInfo("final position", "p_x,N - d = 0", "terminal state"),
                ConstraintInfo("final speed", "v_x,N = 0", "terminal state")]

    def optimum(self, y: np.ndarray) -> tuple[np.ndarray, float]:
        """(x*, J*) in closed form: F_y = k F_x; F_x the minimum-norm solution of
        p_x,N = d, v_x,N = 0 (both linear in F_x); J = (1 + k^2) dt |F_x|^2."""
        d, k, mass = (float(v) for v in np.asarray(y, float).reshape(-1))
        n, dt = self.horizon, float(self.settings.final_time) / self.horizon
        remaining = n - 1 - np.arange(n)            # whole steps after step i
        rows = np.vstack([dt**2 / mass * (0.5 + remaining),   # p_x,N
                          np.full(n, dt / mass)])               # v_x,N
        force = rows.T @ np.linalg.solve(rows @ rows.T, np.array([d, 0.0]))
        x = np.column_stack([force, k * force]).reshape(-1)
        return x, float((1 + k**2) * dt * force @ force)
