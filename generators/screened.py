"""``screened``: another generator's candidates, drawn in a larger pool and ranked by what they
promise before any solve, best first (beyond the paper; issue 37's screening).

A start that a local solver refines lands in the basin it starts in, so the first candidate a
user refines decides the local optimum one solve reaches. ``screened`` draws ``pool``
candidates per problem from its base (at least the K asked for), scores each at the candidate
itself, and returns the K best in order:

* ``objective`` (the default): the feasible candidates (V < the problem's feasibility
  tolerance) first, by their objective J(x; y) at the candidate (for the paper's problems the
  final time they ask for), then the rest by V;
* ``violation``: every candidate by V alone (ties kept in draw order).

The default base is :data:`RECIPE`: ``guided`` on the vanilla model, which keeps the vanilla
model's several basins and makes its samples feasible, drawn cheaply (DPM-Solver++ with 5
steps, 100 polish steps with the native kernel, 2 redraw rounds); chosen on the validation
problems, one factor at a time (docs/measurements/optimal-starts.md#fast-pool).

The screen costs one evaluation of the problem per candidate drawn (CasADi, mapped over the
pool); the draw is the base's sampling time, all of it counted as sampling. Since even the
first returned candidate needs the whole pool, the generator declares ``ranks_candidates``
and Table 3b charges the whole draw to any K.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from bench.problem import Problem
from generators.composite import WrappedGenerator, WrappedSettings

# The default base (when neither base nor base_settings is given): guided on the vanilla
# model, by DPM-Solver++ with 5 steps, 100 polish steps and 2 redraw rounds, V's gradient from
# the native kernel where it builds. On 100 validation problems x 10 (seed-0 models) its first
# refined sample matched the earlier DPM-20 / 100-step pool's objective gap at half its time
# (docs/measurements/optimal-starts.md#fast-pool).
RECIPE: dict[str, Any] = {"base": "ddpm", "sampler": "dpm", "steps": 5, "polish_steps": 100,
                          "redraw": 2, "violation_backend": "fast"}


class ScreenedSettings(WrappedSettings):
    base: str = Field("guided", description="The generator whose candidates are screened. "
                      "When neither base nor base_settings is given: guided with the "
                      "base_settings of RECIPE (the vanilla model by DPM-Solver++ with 5 "
                      "steps, 100 polish steps, 2 redraw rounds, violation_backend fast), the "
                      "pair that reached the best optimum in one solve on the validation "
                      "problems at the least time (docs/measurements/optimal-starts.md"
                      "#fast-pool). base_settings given replace RECIPE whole.")
    pool: int = Field(20, ge=0, le=100_000, description="Candidates drawn from the base per "
                      "problem, of which the K asked for are returned; 0 or fewer than K: K "
                      "(the screen then only orders them).")
    score: Literal["objective", "violation"] = Field(
        "objective", description="objective: the feasible candidates first by J at the "
        "candidate, then the rest by V; violation: every candidate by V alone.")


    @model_validator(mode="before")
    @classmethod
    def _default_base(cls, data: Any) -> Any:
        # the default is a pair: a base named alone takes its own defaults
        if isinstance(data, dict) and "base" not in data and "base_settings" not in data:
            return {**data, "base_settings": dict(RECIPE)}
        return data


class ScreenedGenerator(WrappedGenerator):
    """The K best of a pool of another generator's candidates, scored before any solve."""

    name = "screened"
    description = ("Another generator's candidates, drawn in a pool and ranked before the "
                   "solve (feasible first, by the objective at the candidate)")
    Settings = ScreenedSettings
    settings: ScreenedSettings
    ranks_candidates = True

    def sampling_note(self) -> str:
        s = self.settings
        pool = f"pool {s.pool}" if s.pool else "pool K"
        return f"{self.base_note()}, {pool}, ranked by {s.score}"

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> np.ndarray:
        drawn = max(self.settings.pool, per_problem)
        x = self.base.sample(problem, y, drawn, int(rng.integers(0, 2**63 - 1)))
        order = self.rank(problem, x, y)
        return np.take_along_axis(x, order[:, :per_problem, None], axis=1)

    def rank(self, problem: Problem, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Each problem's candidates in x (m, P, n), best first: indices of shape (m, P)."""
        m, count, n = x.shape
        j, v = problem.objective_and_violation(x.reshape(-1, n), np.repeat(y, count, axis=0))
        v = v.reshape(m, count)
        if self.settings.score == "violation":
            return np.argsort(v, axis=1, kind="stable")
        j = j.reshape(m, count)
        feasible = v < problem.settings.feasibility_tol
        # feasible ones by J, then the others by V: lexsort's last key is the primary one
        secondary = np.where(feasible, np.nan_to_num(j, nan=np.inf), v)
        return np.lexsort((secondary, ~feasible), axis=1)
