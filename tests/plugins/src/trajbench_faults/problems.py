"""Problem plugins with one author's mistake each (issue 41), on a small correct base.

``Rover`` is sound: a unicycle (p_x, p_y, heading, speed) with (acceleration, turn rate)
controls, a fixed final time, a running cost, the goal taken from y and reached by terminal
equalities. Every subclass makes one mistake a plugin author made, and the tests expect one
line that names the problem, the function and the mismatch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import Field

from bench.backend import Ops
from bench.ocp import ConstraintInfo, OCPSettings, OptimalControlProblem
from bench.problem import ParamSpec


class RoverSettings(OCPSettings):
    horizon: int = Field(10, ge=1, le=10_000, description="Number of control steps N.")
    final_time: float | None = Field(4.0, gt=0.0, description="Fixed final time T.")


class Rover(OptimalControlProblem):
    """A sound unicycle: the base the faulty problems change one thing of."""

    name = "fault_rover"
    description = "Tests only: a sound unicycle, fixed time, goal from y"
    Settings = RoverSettings
    settings: RoverSettings
    state_names = ("p_x", "p_y", "heading", "speed")
    control_names = ("accel", "turn")

    def param_space(self) -> list[ParamSpec]:
        return [ParamSpec(name="goal_x", low=1.0, high=2.0, description="goal x"),
                ParamSpec(name="goal_y", low=-0.5, high=0.5, description="goal y")]

    def sample_params(self, rng: np.random.Generator, m: int) -> np.ndarray:
        return np.column_stack([rng.uniform(1.0, 2.0, m), rng.uniform(-0.5, 0.5, m)])

    def initial_state(self, y: Sequence[Any], ops: Ops) -> list[Any]:
        return [0.0, 0.0, 0.0, 0.0]

    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                 ops: Ops) -> list[Any]:
        return [s[3] * ops.cos(s[2]), s[3] * ops.sin(s[2]), u[1], u[0]]

    def control_bounds(self) -> tuple[list[float], list[float]]:
        return [-1.0, -1.0], [1.0, 1.0]

    def running_cost(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                     ops: Ops) -> Any:
        return u[0] ** 2 + u[1] ** 2

    def terminal_cost(self, t: Any, s_final: Sequence[Any], y: Sequence[Any], ops: Ops) -> Any:
        return 0.0

    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[3] - 1.0]

    def path_constraint_info(self) -> list[tuple[str, ...]]:
        return [ConstraintInfo("speed", "v_i - 1 <= 0")]

    def terminal_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[0] - y[0], s[1] - y[1]]

    def terminal_equality_info(self) -> list[tuple[str, ...]]:
        return [ConstraintInfo("goal x", "p_x,N = goal_x", "goal"),
                ConstraintInfo("goal y", "p_y,N = goal_y", "goal")]


class ShortDynamics(Rover):
    """dynamics returns 3 components for 4 states."""

    name = "fault_short_dynamics"

    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                 ops: Ops) -> list[Any]:
        return [s[3] * ops.cos(s[2]), s[3] * ops.sin(s[2]), u[1]]


class ShortStart(Rover):
    """initial_state returns 3 components for 4 states."""

    name = "fault_short_start"

    def initial_state(self, y: Sequence[Any], ops: Ops) -> list[Any]:
        return [0.0, 0.0, 0.0]


class RaisingDynamics(Rover):
    """dynamics raises (an index past the controls)."""

    name = "fault_raising_dynamics"

    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                 ops: Ops) -> list[Any]:
        return [s[3] * ops.cos(s[2]), s[3] * ops.sin(s[2]), u[1], u[2]]


class ExtraPathInequality(Rover):
    """path_inequalities returns 2 items where path_constraint_info declares 1."""

    name = "fault_extra_path"

    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[3] - 1.0, -s[3] - 1.0]


class MissingTerminalEquality(Rover):
    """terminal_equalities returns 1 item where terminal_equality_info declares 2."""

    name = "fault_short_terminal"

    def terminal_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        return [s[0] - y[0]]


class VectorCost(Rover):
    """running_cost returns a list (one item per control) instead of one number."""

    name = "fault_vector_cost"

    def running_cost(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                     ops: Ops) -> Any:
        return [u[0] ** 2, u[1] ** 2]


class NanSampler(Rover):
    """sample_params returns NaN in about 5% of the rows (a bad rejection loop)."""

    name = "fault_nan_sampler"

    def sample_params(self, rng: np.random.Generator, m: int) -> np.ndarray:
        y = super().sample_params(rng, m)
        y[rng.random(m) < 0.05, 1] = np.nan
        return y


class WideSampler(Rover):
    """sample_params returns rows of 3 entries where param_space declares 2."""

    name = "fault_wide_sampler"

    def sample_params(self, rng: np.random.Generator, m: int) -> np.ndarray:
        return np.hstack([super().sample_params(rng, m), np.zeros((m, 1))])
