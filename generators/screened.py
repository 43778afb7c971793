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

A pool with no feasible candidate is a first solve that fails: on 100 validation problems the
cheaper pools' first candidates were infeasible on 9 tabletop problems and IPOPT solved none
of them, and on the test problems the default pool held none on 8 of 300 (model seed,
problem), all eight failures. There the vanilla model has no sample near the feasible set,
and ``fallback`` (default: ``guided`` with the constraint-aware model, whose samples are
feasible) draws a second pool, screened with the first: it costs time only where the first
pool had nothing to offer, and is left out for a problem it cannot sample (no model).

The screen costs one evaluation of the problem per candidate drawn (CasADi, mapped over the
pool); the draw is the base's sampling time, all of it counted as sampling. Since even the
first returned candidate needs the whole pool, the generator declares ``ranks_candidates``
and Table 3b charges the whole draw to any K.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from bench.errors import ConfigError
from bench.generator import Generator, combined_offline_cost
from bench.problem import Problem
from bench.shards import warn_on_stderr
from generators.composite import WrappedGenerator, WrappedSettings

# The default base (when neither base nor base_settings is given): guided on the vanilla
# model, by DPM-Solver++ with 5 steps, 100 polish steps and 2 redraw rounds, V's gradient from
# the native kernel where it builds. On 100 validation problems x 10 (seed-0 models) its first
# refined sample matched the earlier DPM-20 / 100-step pool's objective gap at half its time
# (docs/measurements/optimal-starts.md#fast-pool).
RECIPE: dict[str, Any] = {"base": "ddpm", "sampler": "dpm", "steps": 5, "polish_steps": 100,
                          "redraw": 2, "violation_backend": "fast"}
# The same pool from a one-step student of the vanilla model (``distilled``: one network
# evaluation per candidate, the same polish and redraws); it needs the student's checkpoint
# (none is shipped). On 100 validation problems it kept the recipe's success and median gap at
# two thirds of its time to a first solution (docs/measurements/optimal-starts.md#one-step).
ONE_STEP: dict[str, Any] = {**RECIPE, "base": "distilled", "sampler": "ddim", "steps": 1}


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
    fallback: str = Field("guided", description="The generator that draws a second pool for a "
                          "problem whose first pool holds no feasible candidate (both are "
                          "screened together); '' for none. Left out, with a warning, for a "
                          "problem it cannot sample (no model).")
    fallback_settings: dict[str, Any] = Field(default_factory=dict,
                                              description="Settings of the fallback generator.")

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

    def __init__(self, settings: ScreenedSettings | dict[str, Any] | None = None) -> None:
        super().__init__(settings)
        from bench.registry import plugin_class

        name = self.settings.fallback
        if name == self.name:
            raise ConfigError(f"{self.name}: fallback must be another generator")
        self.fallback: Generator | None = plugin_class("generator", name)(
            self.settings.fallback_settings or None) if name else None
        self._fallback_for: dict[str, bool] = {}  # problem name -> the fallback can sample it

    def ready(self, problem: Problem) -> str | None:
        reason = super().ready(problem)
        if reason is None and self.fallback is not None and problem.name not in self._fallback_for:
            why = self.fallback.ready(problem)
            self._fallback_for[problem.name] = why is None
            if why:
                warn_on_stderr(f"screened: no fallback '{self.settings.fallback}' on "
                               f"'{problem.name}' ({why}); a pool without a feasible "
                               "candidate is ranked by V alone")
        return reason

    def for_model_seed(self, seed: int) -> Generator:
        wrapped = super().for_model_seed(seed)
        if self.fallback is not None:
            wrapped.fallback = self.fallback.for_model_seed(seed)  # type: ignore[attr-defined]
        return wrapped

    def offline_cost(self, problem: Problem) -> dict[str, Any] | None:
        """The base's and the fallback's together (a dataset they share counted once)."""
        if self.fallback is None or not self._fallback_for.get(problem.name, True):
            return self.base.offline_cost(problem)
        return combined_offline_cost(self.base.offline_cost(problem),
                                     self.fallback.offline_cost(problem))

    @property
    def per_model_seed(self) -> bool:  # type: ignore[override]
        return self.base.per_model_seed or bool(self.fallback and self.fallback.per_model_seed)

    @property
    def libraries(self) -> tuple[str, ...]:  # type: ignore[override]
        extra = self.fallback.libraries if self.fallback is not None else ()
        return tuple(dict.fromkeys((*self.base.libraries, *extra)))

    def effective_settings(self, problem: Problem) -> dict[str, Any]:
        out = super().effective_settings(problem)
        if self.fallback is not None:
            out["fallback_settings"] = self.fallback.effective_settings(problem)
        return out

    def sampling_note(self) -> str:
        s = self.settings
        pool = f"pool {s.pool}" if s.pool else "pool K"
        fallback = f", fallback {s.fallback}" if s.fallback else ""
        return f"{self.base_note()}, {pool}, ranked by {s.score}{fallback}"

    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> np.ndarray:
        drawn = max(self.settings.pool, per_problem)
        x = self.base.sample(problem, y, drawn, int(rng.integers(0, 2**63 - 1)))
        j, v = self.score_pool(problem, x, y)
        empty = np.flatnonzero(~np.any(v < problem.settings.feasibility_tol, axis=1))
        out = np.empty((len(y), per_problem, problem.n))
        full = np.setdiff1d(np.arange(len(y)), empty)
        if empty.size and self._can_fall_back(problem):
            seed = int(rng.integers(0, 2**63 - 1))
            extra = self.fallback.sample(problem, y[empty], drawn, seed)  # type: ignore[union-attr]
            xe = np.concatenate([x[empty], extra], axis=1)
            je, ve = self.score_pool(problem, extra, y[empty])
            order = self.order(problem, np.concatenate([j[empty], je], axis=1),
                               np.concatenate([v[empty], ve], axis=1))
            out[empty] = np.take_along_axis(xe, order[:, :per_problem, None], axis=1)
        else:
            full = np.arange(len(y))
        order = self.order(problem, j[full], v[full])
        out[full] = np.take_along_axis(x[full], order[:, :per_problem, None], axis=1)
        return out

    def _can_fall_back(self, problem: Problem) -> bool:
        if self.fallback is None:
            return False
        if problem.name not in self._fallback_for:
            self.ready(problem)
        return self._fallback_for.get(problem.name, False)

    @staticmethod
    def score_pool(problem: Problem, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J and V of each problem's candidates x (m, P, n) at the candidates: two (m, P)."""
        m, count, n = x.shape
        j, v = problem.objective_and_violation(x.reshape(-1, n), np.repeat(y, count, axis=0))
        return np.asarray(j).reshape(m, count), np.asarray(v).reshape(m, count)

    def rank(self, problem: Problem, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Each problem's candidates in x (m, P, n), best first: indices of shape (m, P)."""
        return self.order(problem, *self.score_pool(problem, x, y))

    def order(self, problem: Problem, j: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Indices (m, P) that put each row's candidates best first, from their J and V."""
        if self.settings.score == "violation":
            return np.argsort(v, axis=1, kind="stable")
        feasible = v < problem.settings.feasibility_tol
        # feasible ones by J, then the others by V: lexsort's last key is the primary one
        secondary = np.where(feasible, np.nan_to_num(j, nan=np.inf), v)
        return np.lexsort((secondary, ~feasible), axis=1)
