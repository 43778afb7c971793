"""Minimum-time planar double integrator around three circular obstacles.

The optimal-control problem, in the transcription :class:`bench.ocp.OptimalControlProblem`
derives (x = (t, u^1, ..., u^N), controls held for t/N, RK4 on the state):

    state    s = (p_x, p_y, v_x, v_y),   control u = (a_x, a_y),   |a_x|, |a_y| <= a_max
    dynamics dp/dt = v,  dv/dt = a                        (double integrator)
    start    s_0 = (start_x, start_y, 0, 0)               (at rest)
    min      J = t                                        (minimum final time)
    path     (rho + r_j)^2 - |p_i - c_j|^2 <= 0           j = 1..3, every node i = 0..N
    terminal |p_N - goal|^2 - goal_radius^2 <= 0          (reach the goal disc)
             |v_N|^2 - final_speed^2 <= 0                 (arrive almost at rest), or with
             v_N = 0 (two equalities)                     ``stop=exact``: at rest

with rho the body radius. The obstacle inequalities have the squared-distance form of the
built-in tabletop problem (Li et al., Sec. 4.1). The parameters are the obstacles,
y = (c1x, c1y, c2x, c2y, c3x, c3y, r1, r2, r3), drawn by the rejection rule of
:func:`bench.sampling.obstacles_admissible`.

Units are metres and seconds (``state_units``, ``control_units``, ``time_unit``), which the
plots put on their axes; :meth:`DoubleIntegrator.scene` gives the planar picture.

This module imports only from ``bench`` (the public API), never from trajbench's built-in
``problems`` package, as a plugin published outside the repository must.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from bench.backend import Ops
from bench.ocp import ConstraintInfo, OCPSettings, OptimalControlProblem, Scene
from bench.problem import ParamSpec
from bench.sampling import draw_until_admissible

N_OBSTACLES = 3


class DoubleIntegratorSettings(OCPSettings):
    """Settings of :class:`DoubleIntegrator`; every length is in the same (arbitrary) unit."""

    horizon: int = Field(30, ge=1, le=10_000, description="Number of control steps N.")
    t_min: float = Field(0.5, gt=0.0, description="Lower bound of the final time t.")
    t_max: float = Field(12.0, gt=0.0, description="Upper bound of the final time t.")
    start: tuple[float, float] = Field((0.0, 0.0), description="Fixed start position (at rest).")
    goal: tuple[float, float] = Field((4.0, 4.0), description="Centre of the goal disc.")
    goal_radius: float = Field(0.2, gt=0.0, description="The goal is a disc of this radius.")
    a_max: float = Field(1.0, gt=0.0, description="Box bound |a_x|, |a_y| <= a_max.")
    body_radius: float = Field(0.2, ge=0.0, description="Radius rho of the moving body.")
    final_speed: float = Field(
        0.1, gt=0.0, description="Terminal bound |v_N|^2 - final_speed^2 <= 0."
    )
    stop: Literal["near", "exact"] = Field(
        "near", description="'near': |v_N| <= final_speed (an inequality); 'exact': v_N = 0 "
        "(two terminal equalities)."
    )
    obstacle_centre: tuple[float, float] = Field(
        (0.5, 3.5), description="Obstacle centres are U[low, high]^2."
    )
    obstacle_radius: tuple[float, float] = Field(
        (0.3, 0.6), description="Obstacle radii are U[low, high]."
    )
    clearance: float = Field(
        0.5,
        ge=0.0,
        description="Start and goal are at least clearance + r_j from centre j; at least "
        "body_radius + goal_radius, so that neither is blocked by construction.",
    )

    @model_validator(mode="after")
    def _clearance_keeps_start_and_goal_free(self) -> DoubleIntegratorSettings:
        needed = self.body_radius + self.goal_radius
        if self.clearance < needed:
            raise ValueError(
                f"clearance ({self.clearance}) must be at least body_radius + goal_radius "
                f"({needed}), or an obstacle may cover the start or the whole goal disc"
            )
        return self


class DoubleIntegrator(OptimalControlProblem):
    """Planar double integrator: rest start, goal disc, 3 obstacles, minimum time."""

    name = "double_integrator"
    description = "Example plugin: planar double integrator, 3 obstacles, goal disc, min time"
    Settings = DoubleIntegratorSettings
    settings: DoubleIntegratorSettings
    state_names = ("p_x", "p_y", "v_x", "v_y")
    state_units = ("m", "m", "m/s", "m/s")
    control_names = ("a_x", "a_y")
    control_units = ("m/s^2", "m/s^2")
    time_unit = "s"

    # y = (c1x, c1y, c2x, c2y, c3x, c3y, r1, r2, r3)
    @staticmethod
    def _centre(y: Sequence[Any], j: int) -> tuple[Any, Any]:
        return y[2 * j], y[2 * j + 1]

    @staticmethod
    def _radius(y: Sequence[Any], j: int) -> Any:
        return y[2 * N_OBSTACLES + j]

    def param_space(self) -> list[ParamSpec]:
        c_lo, c_hi = self.settings.obstacle_centre
        r_lo, r_hi = self.settings.obstacle_radius
        centres = [
            ParamSpec(name=f"c{j + 1}{axis}", low=c_lo, high=c_hi, description="obstacle centre")
            for j in range(N_OBSTACLES)
            for axis in ("x", "y")
        ]
        radii = [
            ParamSpec(name=f"r{j + 1}", low=r_lo, high=r_hi, description="obstacle radius")
            for j in range(N_OBSTACLES)
        ]
        return centres + radii

    def sample_params(self, rng: np.random.Generator, m: int) -> np.ndarray:
        """Centres U[low, high]^2 and radii U[low, high], redrawn until admissible."""
        s = self.settings
        protected = np.array([s.start, s.goal], dtype=float)

        def draw() -> tuple[np.ndarray, np.ndarray]:
            centres = rng.uniform(*s.obstacle_centre, size=(N_OBSTACLES, 2))
            return centres, rng.uniform(*s.obstacle_radius, size=N_OBSTACLES)

        out = np.empty((m, self.k))
        for row in range(m):
            centres, radii = draw_until_admissible(draw, protected, s.clearance, self.name)
            out[row] = np.concatenate([centres.reshape(-1), radii])
        return out

    def scene(self, y: np.ndarray) -> Scene:
        """The plane: obstacles, the goal disc and the body's path."""
        s = self.settings
        obstacles = [(*self._centre(y, j), self._radius(y, j)) for j in range(N_OBSTACLES)]
        return Scene(bodies=[(0, 1)], body_radius=s.body_radius, obstacles=obstacles,
                     goals=[(*s.goal, s.goal_radius)], limits=(-0.5, 4.5, -0.5, 4.5))

    def initial_state(self, y: Sequence[Any], ops: Ops) -> list[Any]:
        """s_0 = (start_x, start_y, 0, 0): at rest at the fixed start."""
        sx, sy = self.settings.start
        return [sx, sy, 0.0, 0.0]

    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                 ops: Ops) -> list[Any]:
        """Double integrator: dp_x/dt = v_x, dp_y/dt = v_y, dv_x/dt = a_x, dv_y/dt = a_y."""
        return [s[2], s[3], u[0], u[1]]

    def control_bounds(self) -> tuple[list[float], list[float]]:
        a = self.settings.a_max
        return [-a, -a], [a, a]

    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """(rho + r_j)^2 - |p - c_j|^2 <= 0 for each obstacle j."""
        rho = self.settings.body_radius
        out = []
        for j in range(N_OBSTACLES):
            cx, cy = self._centre(y, j)
            out.append((rho + self._radius(y, j)) ** 2 - ((s[0] - cx) ** 2 + (s[1] - cy) ** 2))
        return out

    def terminal_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """|p_N - goal|^2 - goal_radius^2 <= 0, and |v_N|^2 - final_speed^2 <= 0 unless the
        stop is exact."""
        st = self.settings
        gx, gy = st.goal
        out = [(s[0] - gx) ** 2 + (s[1] - gy) ** 2 - st.goal_radius**2]
        if st.stop == "near":
            out.append(s[2] ** 2 + s[3] ** 2 - st.final_speed**2)
        return out

    def terminal_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """v_N = 0 with ``stop=exact``."""
        return [s[2], s[3]] if self.settings.stop == "exact" else []

    def path_constraint_info(self) -> list[tuple[str, ...]]:
        rho = self.settings.body_radius
        return [
            ConstraintInfo(f"obstacle {j + 1}",
                           f"({rho:g} + r{j + 1})^2 - |p_i - c{j + 1}|^2 <= 0", "obstacles")
            for j in range(N_OBSTACLES)
        ]

    def terminal_constraint_info(self) -> list[tuple[str, ...]]:
        st = self.settings
        gx, gy = st.goal
        out = [ConstraintInfo("goal", f"|p_N - ({gx:g}, {gy:g})|^2 - {st.goal_radius:g}^2 <= 0")]
        if st.stop == "near":
            out.append(ConstraintInfo("final speed", f"|v_N|^2 - {st.final_speed:g}^2 <= 0",
                                      "final state"))
        return out

    def terminal_equality_info(self) -> list[tuple[str, ...]]:
        if self.settings.stop != "exact":
            return []
        return [ConstraintInfo("stop x", "v_x,N = 0", "final state"),
                ConstraintInfo("stop y", "v_y,N = 0", "final state")]
