"""What a problem declares besides its formulas: its settings' base, the blocks of x, the
parameters y and the constraint groups (families); what a plot of a planar instance draws is
the scene kit's (:mod:`bench.scene`). Plugins import these from :mod:`bench.problem`, which
uses them."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator


def _ordered(pair: tuple[float, float]) -> tuple[float, float]:
    if pair[0] > pair[1]:
        raise ValueError(f"a range [low, high] needs low <= high, got [{pair[0]}, {pair[1]}]")
    return pair


def _positive(pair: tuple[float, float]) -> tuple[float, float]:
    if pair[0] <= 0:
        raise ValueError(f"a range of sizes needs both ends above 0, got [{pair[0]}, {pair[1]}]")
    return pair


# A problem setting [low, high] that parameters are drawn from: refused, naming the setting,
# when low > high (and, for sizes such as radii or masses, when low <= 0), before any work.
Interval = Annotated[tuple[float, float], AfterValidator(_ordered)]


PositiveInterval = Annotated[tuple[float, float], AfterValidator(_ordered),
                             AfterValidator(_positive)]


class ProblemSettings(BaseModel):
    """Settings every problem has; a problem subclasses this with its own. No setting takes
    NaN or an infinity (a subclass inherits that)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    violation_relax: float = Field(
        1e-3,
        ge=0.0,
        description="V sums max(0, g_i - violation_relax) and max(0, |h_j| - violation_relax): "
        "the authors' relaxation of each inequality (Sec. 3.3 as run in their code), applied "
        "to equalities alike; a constraint group may set its own (ConstraintGroup.relax).",
    )
    feasibility_tol: float = Field(
        1e-3, gt=0.0, description="A candidate is feasible when V(x, y) < feasibility_tol."
    )


class ParamSpec(BaseModel):
    """One entry of the parameter vector y, with the range the sampler draws it from."""

    name: str
    low: float
    high: float
    description: str = ""


class XBlock(BaseModel):
    """A contiguous block of the decision vector x.

    ``shape`` is the block's shape before flattening in C order: ``(1,)`` for a scalar,
    ``(N, nu)`` for step-major controls whose last axis runs over ``components``.
    ``lower`` and ``upper`` hold one bound per component, repeated over the block.
    """

    name: str
    start: int
    size: int
    shape: tuple[int, ...]
    components: list[str]
    lower: list[float]
    upper: list[float]
    description: str = ""


class ConstraintGroup(BaseModel):
    """A named group of constraints, as ``bench describe`` prints it.

    ``family`` gathers groups for the tables (e.g. one group per obstacle, all in the family
    ``obstacles``); it defaults to the group's own name. ``relax`` is the
    relaxation V applies to this group's rows (see :meth:`Problem.violation`); None means
    the problem's ``violation_relax`` setting.
    """

    name: str
    kind: Literal["ineq", "eq"]
    count: int
    where: str
    formula: str
    family: str = ""
    relax: float | None = Field(None, ge=0.0)

    @model_validator(mode="after")
    def _family_defaults_to_name(self) -> ConstraintGroup:
        if not self.family:
            self.family = self.name
        return self
