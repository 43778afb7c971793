"""Rejection sampling of circular obstacles, for any problem plugin (built-in or not).

The rule is the authors' (REFERENCE-FACTS.md): every protected point (a start or a goal) is at
least ``clearance + r_i`` from obstacle i's centre, and obstacles are at least ``r_i + r_j``
apart (they may touch but not overlap).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bench.errors import ConfigError

MAX_TRIES = 100_000


def obstacles_admissible(
    centres: np.ndarray, radii: np.ndarray, protected: np.ndarray, clearance: float
) -> bool:
    """Whether obstacles (centres (q, 2), radii (q,)) pass the rejection test."""
    to_points = np.linalg.norm(protected[:, None, :] - centres[None, :, :], axis=-1)
    if np.any(to_points < clearance + radii[None, :]):
        return False
    gaps = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=-1)
    sums = radii[:, None] + radii[None, :]
    upper = np.triu_indices(len(radii), k=1)
    return bool(np.all(gaps[upper] >= sums[upper]))


def draw_until_admissible(
    draw: Callable[[], tuple[np.ndarray, np.ndarray]],
    protected: np.ndarray,
    clearance: float,
    what: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Call ``draw() -> (centres (q, 2), radii (q,))`` until the obstacles are admissible."""
    for _ in range(MAX_TRIES):
        centres, radii = draw()
        if obstacles_admissible(centres, radii, protected, clearance):
            return centres, radii
    raise ConfigError(f"{what}: no admissible obstacle layout in {MAX_TRIES} draws; the "
                      "settings leave the obstacles no room (lower clearance or the radii)")
