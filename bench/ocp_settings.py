"""The declarations of an optimal-control problem (:mod:`bench.ocp`): its settings (horizon,
final time, integrator) and how it names each path or terminal constraint. Imported from
``bench.ocp``, where plugins find them."""

from __future__ import annotations

from typing import Literal, NamedTuple

from pydantic import Field, model_validator

from bench.declaration import ProblemSettings


class OCPSettings(ProblemSettings):
    """Settings of an optimal-control problem: horizon, final time, integrator.

    ``final_time`` set: the final time is fixed at that value and x = (u^1, ..., u^N);
    ``t_min`` and ``t_max`` are then not used. ``final_time`` None (the default): the final
    time is the first entry of x, boxed by ``t_min < t_max``.
    """

    horizon: int = Field(..., ge=1, le=10_000, description="Number of control steps N.")
    final_time: float | None = Field(
        None, gt=0.0, description="Fixed final time T (x = (u^1, ..., u^N)); None: free final "
        "time t, the first entry of x, in [t_min, t_max].")
    t_min: float | None = Field(None, gt=0.0, description="Lower bound of a free final time t.")
    t_max: float | None = Field(None, gt=0.0, description="Upper bound of a free final time t.")
    integrator: Literal["rk4", "euler"] = Field(
        "rk4",
        description="Step F: classical RK4 on the state with zero-order-hold controls, or "
        "explicit Euler; dt = t / N. The running cost is integrated by the same rule.",
    )

    @model_validator(mode="after")
    def _time_bounds_ordered(self) -> OCPSettings:
        # Checked here as well as in Field(...) so a subclass that re-declares a field with a
        # new default keeps the rule.
        if self.horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {self.horizon}")
        if self.final_time is not None:
            if self.final_time <= 0:
                raise ValueError(f"final_time must be positive, got {self.final_time}")
            return self
        if self.t_min is None or self.t_max is None:
            raise ValueError("a free final time needs t_min and t_max (or set final_time for "
                             "a fixed one)")
        if self.t_min <= 0:
            raise ValueError(f"t_min must be positive, got {self.t_min}")
        if self.t_min >= self.t_max:
            raise ValueError(f"t_min ({self.t_min}) must be below t_max ({self.t_max})")
        return self


class ConstraintInfo(NamedTuple):
    """How ``bench describe`` and the tables name one path or terminal constraint.

    A plain tuple ``(name, formula)`` or ``(name, formula, family)`` means the same.
    ``family`` (default: the name) groups constraints in the tables; ``relax`` (default: the
    problem's ``violation_relax``) is the relaxation V applies to this constraint.
    """

    name: str
    formula: str
    family: str = ""
    relax: float | None = None
