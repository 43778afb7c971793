"""A car-like robot parks among two obstacles: fixed final time, least effort.

The optimal-control problem, in the transcription :class:`bench.ocp.OptimalControlProblem`
derives (x = (u^1, ..., u^N) for a fixed final time T, controls held for T/N, RK4):

    state    s = (p_x, p_y, heading, speed),   control u = (accel, steer)
    dynamics dp_x/dt = v cos(theta), dp_y/dt = v sin(theta),
             dtheta/dt = v tan(steer) / L,  dv/dt = accel          (kinematic bicycle)
    start    s_0 = (start_x, start_y, start_heading, 0)            (from y, at rest)
    min      J = integral_0^T (accel^2 + steer^2) dt               (a running cost)
    path     v_i - v_max <= 0,  -v_i - v_reverse <= 0              (speed bounds, every node)
             (rho + r_j)^2 - |p_i - c_j|^2 <= 0                   (obstacles j = 1, 2)
    terminal p_N = goal (two equalities),  v_N = 0                 (parked, at rest)
             sin(theta_N - goal_heading) = 0,                      (the heading, wrapped:
             -cos(theta_N - goal_heading) <= 0                      any turn of 2 pi is parked)

Three habits this example shows, each a mistake an author made before it existed:

* **State bounds are path inequalities.** Box bounds exist only for x (here the controls);
  a bound on a state (the speed) is a path inequality at every node.
* **An angle is compared through its sine and cosine.** ``theta_N - goal_heading = 0`` would
  refuse a car that turned a full circle, and ``1 - cos(...) = 0`` has a zero gradient at its
  solution (IPOPT's constraint qualification fails there). ``sin(...) = 0`` with ``cos(...)
  >= 0`` is the heading modulo 2 pi and keeps a gradient.
* **The final time is fixed by** ``final_time`` (a default of the settings), so x holds the
  controls only; ``horizon`` needs a default too. ``param_space()`` is required: the
  parameters' names and ranges (``bench describe``, the sampler check).

Units are metres, radians and seconds. This module imports only from ``bench`` (the public
API), as a plugin published outside the repository must.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import Field

from bench.backend import Ops
from bench.ocp import ConstraintInfo, OCPSettings, OptimalControlProblem, Scene
from bench.problem import ParamSpec
from bench.sampling import draw_until_admissible

N_OBSTACLES = 2


class ParkingSettings(OCPSettings):
    """Settings of :class:`Parking`."""

    horizon: int = Field(40, ge=1, le=10_000, description="Number of control steps N.")
    final_time: float | None = Field(8.0, gt=0.0, description="Fixed final time T [s].")
    wheelbase: float = Field(1.0, gt=0.0, description="L [m]: dtheta/dt = v tan(steer) / L.")
    accel_max: float = Field(2.0, gt=0.0, description="Box bound |accel| <= accel_max [m/s^2].")
    steer_max: float = Field(0.6, gt=0.0, lt=math.pi / 2,
                             description="Box bound |steer| <= steer_max [rad].")
    v_max: float = Field(2.0, gt=0.0, description="Forward speed bound [m/s] (path).")
    v_reverse: float = Field(1.0, ge=0.0, description="Reverse speed bound [m/s] (path).")
    body_radius: float = Field(0.3, ge=0.0, description="Radius rho of the car [m].")
    clearance: float = Field(0.6, ge=0.0, description="Start and goal are at least "
                             "clearance + r_j from obstacle j's centre [m].")


class Parking(OptimalControlProblem):
    """Car-like robot: start and parking spot from y, two obstacles, least effort, fixed T."""

    name = "parking"
    description = ("Example plugin: car-like robot parks among 2 obstacles; fixed T, running "
                   "cost, start and goal from y")
    Settings = ParkingSettings
    settings: ParkingSettings
    state_names = ("p_x", "p_y", "heading", "speed")
    state_units = ("m", "m", "rad", "m/s")
    control_names = ("accel", "steer")
    control_units = ("m/s^2", "rad")
    time_unit = "s"

    # y = (start_x, start_y, start_heading, goal_x, goal_y, goal_heading, c1x, c1y, r1, c2x,
    #      c2y, r2)
    def param_space(self) -> list[ParamSpec]:
        spec = [("start_x", 0.0, 1.0, "start position x [m]"),
                ("start_y", 0.0, 4.0, "start position y [m]"),
                ("start_heading", -math.pi / 4, math.pi / 4, "start heading [rad]"),
                ("goal_x", 7.0, 8.0, "parking spot x [m]"),
                ("goal_y", 0.0, 4.0, "parking spot y [m]"),
                ("goal_heading", -math.pi / 3, math.pi / 3, "parking heading [rad]")]
        for j in range(1, N_OBSTACLES + 1):
            spec += [(f"c{j}x", 2.5, 5.5, f"obstacle {j} centre x [m]"),
                     (f"c{j}y", 0.0, 4.0, f"obstacle {j} centre y [m]"),
                     (f"r{j}", 0.4, 0.8, f"obstacle {j} radius [m]")]
        return [ParamSpec(name=n, low=lo, high=hi, description=d) for n, lo, hi, d in spec]

    def sample_params(self, rng: np.random.Generator, m: int) -> np.ndarray:
        """Start and goal uniform in their ranges; then the obstacles, redrawn until they
        keep clear of both and of each other (:func:`bench.sampling.draw_until_admissible`)."""
        space = self.param_space()
        out = np.empty((m, self.k))
        for row in range(m):
            ends = np.array([rng.uniform(p.low, p.high) for p in space[:6]])
            protected = np.array([ends[:2], ends[3:5]])
            low = np.array([[p.low for p in space[6 + 3 * j: 9 + 3 * j]]
                            for j in range(N_OBSTACLES)])
            high = np.array([[p.high for p in space[6 + 3 * j: 9 + 3 * j]]
                             for j in range(N_OBSTACLES)])

            def draw(low: np.ndarray = low, high: np.ndarray = high
                     ) -> tuple[np.ndarray, np.ndarray]:
                drawn = rng.uniform(low, high)
                return drawn[:, :2], drawn[:, 2]

            centres, radii = draw_until_admissible(draw, protected, self.settings.clearance,
                                                   self.name)
            out[row] = np.concatenate([ends, np.column_stack([centres, radii]).reshape(-1)])
        return out

    def initial_state(self, y: Sequence[Any], ops: Ops) -> list[Any]:
        """At rest at the start pose y[0:3]."""
        return [y[0], y[1], y[2], 0.0]

    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                 ops: Ops) -> list[Any]:
        """The kinematic bicycle: the heading turns with the speed (no turning on the spot)."""
        speed, heading = s[3], s[2]
        return [speed * ops.cos(heading), speed * ops.sin(heading),
                speed * ops.tan(u[1]) / self.settings.wheelbase, u[0]]

    def control_bounds(self) -> tuple[list[float], list[float]]:
        s = self.settings
        return [-s.accel_max, -s.steer_max], [s.accel_max, s.steer_max]

    def terminal_cost(self, t: Any, s_final: Sequence[Any], y: Sequence[Any], ops: Ops) -> Any:
        return 0.0  # J is the running cost alone

    def running_cost(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                     ops: Ops) -> Any:
        return u[0] ** 2 + u[1] ** 2

    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """The speed bounds (a state bound is a path inequality), then the obstacles."""
        st = self.settings
        out = [s[3] - st.v_max, -s[3] - st.v_reverse]
        for j in range(N_OBSTACLES):
            cx, cy, r = y[6 + 3 * j], y[7 + 3 * j], y[8 + 3 * j]
            out.append((st.body_radius + r) ** 2 - ((s[0] - cx) ** 2 + (s[1] - cy) ** 2))
        return out

    def path_constraint_info(self) -> list[tuple[str, ...]]:
        st = self.settings
        return [ConstraintInfo("speed max", f"v_i - {st.v_max:g} <= 0", "speed"),
                ConstraintInfo("speed min", f"-v_i - {st.v_reverse:g} <= 0", "speed"),
                *[ConstraintInfo(f"obstacle {j}", f"({st.body_radius:g} + r{j})^2 - "
                                 f"|p_i - c{j}|^2 <= 0", "obstacles")
                  for j in range(1, N_OBSTACLES + 1)]]

    def terminal_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """Facing the parking heading, not away from it (with the sine equality: the heading
        modulo 2 pi)."""
        return [-ops.cos(s[2] - y[5])]

    def terminal_constraint_info(self) -> list[tuple[str, ...]]:
        return [ConstraintInfo("heading faces", "-cos(theta_N - goal_heading) <= 0", "parked")]

    def terminal_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[0] - y[3], s[1] - y[4], ops.sin(s[2] - y[5]), s[3]]

    def terminal_equality_info(self) -> list[tuple[str, ...]]:
        return [ConstraintInfo("spot x", "p_x,N - goal_x = 0", "parked"),
                ConstraintInfo("spot y", "p_y,N - goal_y = 0", "parked"),
                ConstraintInfo("heading", "sin(theta_N - goal_heading) = 0", "parked"),
                ConstraintInfo("at rest", "v_N = 0", "parked")]

    def scene(self, y: np.ndarray) -> Scene:
        """The lot from above: the obstacles, the parking spot and the car's path."""
        obstacles = [(y[6 + 3 * j], y[7 + 3 * j], y[8 + 3 * j]) for j in range(N_OBSTACLES)]
        return Scene(bodies=[(0, 1)], body_radius=self.settings.body_radius,
                     obstacles=obstacles, goals=[(y[3], y[4], 0.1)], limits=(-1, 9, -1.5, 5.5))
