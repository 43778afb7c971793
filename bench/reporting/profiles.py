"""Comparisons that survive outliers and failures: performance profiles (Dolan and More 2002)
and data profiles (More and Wild 2009).

A *solver* here is a (generator, refiner) pair and an *attempt* is one refinement of one
sample on one held-out instance, so a pair with K samples on M instances has M x K attempts
per model seed.

* Performance profile (Dolan and More, Math. Program. 91, 2002, eq. 1): with t_a the time of
  attempt a (infinite when it failed) and t*_i the best time of any successful attempt of any
  pair (and any model seed: they all see the same instances) on the same instance i, the
  performance ratio is r_a = t_a / t*_i and
  rho_s(tau) = |{a of s : r_a <= tau}| / |attempts of s|. rho_s(1) is the share of s's attempts
  that are their instance's fastest, rho_s(inf) is s's success ratio (Table 2's success %).
  The reference is the instance, not (instance, sample): sample j of one generator and sample
  j of another are unrelated starts.
* Data profile (More and Wild, SIAM J. Optim. 20, 2009, eq. 2.7, with iterations as the unit
  of budget instead of simplex gradients): d_s(k) = |{a of s : a succeeded within k
  iterations}| / |attempts of s|. Iterations of different refiners cost different amounts, so
  read it within a refiner.

The shifted geometric mean of time, the tables' summary of the same attempts, is in
:mod:`bench.reporting.timing`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bench.reporting.tables import Rows

_TIMER_FLOOR_S = 1e-6  # a best time below the timer's resolution is read as this

Pair = tuple[str, str]  # (generator, refiner)


def attempt_times(rows: Rows, with_sampling: bool = False) -> np.ndarray:
    """Time of each refinement attempt: solve time, or sampling + solve time."""
    times = np.asarray(rows.solve_time_s, float)
    if with_sampling:
        times = times + np.asarray(rows.sample_time_s, float)
    return times


@dataclass(frozen=True)
class Profile:
    """One pair's profile as a step function: ``at(x)`` is the share of its ``attempts``
    whose measure (performance ratio, or iterations) is at most x; ``solved`` holds the
    sorted measures of the attempts that count (failures never count)."""

    generator: str
    refiner: str
    solved: np.ndarray
    attempts: int

    @property
    def label(self) -> str:
        return f"{self.generator} + {self.refiner}"

    def at(self, x: float) -> float:
        if self.attempts == 0:
            return math.nan
        return float(np.searchsorted(self.solved, x, side="right")) / self.attempts


def _refined(rows: Rows) -> Rows:
    return rows.where(~np.asarray(rows.raw, bool))


def performance_profiles(rows: Rows, pairs: Sequence[Pair],
                         with_sampling: bool = False) -> list[Profile]:
    """Dolan-More profiles of ``pairs`` over their attempts, the reference time being the
    best successful attempt of any of ``pairs`` on the same instance (module docstring)."""
    r = _refined(rows)
    chosen = np.zeros(len(r), bool)
    for generator, refiner in pairs:
        chosen |= (r.generator == generator) & (r.refiner == refiner)
    r = r.where(chosen)
    times = attempt_times(r, with_sampling)
    ok = np.asarray(r.success, bool) & np.isfinite(times)
    # every model seed of a run sees the same held-out instances: one reference per instance
    keys = np.asarray(r.instance, np.int64)
    best = np.full(keys.max() + 1 if keys.size else 0, np.inf)
    np.minimum.at(best, keys[ok], times[ok])
    ratio = np.where(ok, times / np.maximum(best[keys], _TIMER_FLOOR_S), np.inf)
    out = []
    for generator, refiner in pairs:
        mine = (r.generator == generator) & (r.refiner == refiner)
        out.append(Profile(generator, refiner, np.sort(ratio[mine & ok]), int(mine.sum())))
    return out


def data_profiles(rows: Rows, pairs: Sequence[Pair]) -> list[Profile]:
    """Share of each pair's attempts that succeeded within k iterations (module docstring)."""
    r = _refined(rows)
    out = []
    for generator, refiner in pairs:
        mine = (r.generator == generator) & (r.refiner == refiner)
        ok = mine & np.asarray(r.success, bool)
        out.append(Profile(generator, refiner, np.sort(np.asarray(r.iterations[ok], float)),
                           int(mine.sum())))
    return out


def has_sampling_times(rows: Rows) -> bool:
    """Whether the refined rows carry what their candidates cost to draw."""
    r = _refined(rows)
    return bool(len(r)) and bool(np.all(np.isfinite(np.asarray(r.sample_time_s, float))))
