"""Tabletop: the sampler's rejection rules and V on hand-built trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.registry import create_problem
from problems.tabletop import CORNERS

GOAL = (9.0, 9.0)
# Obstacles well clear of the diagonal from the start (5, 5) to the goal (9, 9).
CLEAR_OBSTACLES = [(8.5, 5.5), (5.5, 7.5), (7.5, 5.5), (5.5, 8.5)]


@pytest.fixture
def tabletop():
    return create_problem("tabletop")


def _y(centres, radii=(0.5, 0.5, 0.5, 0.5), goal=GOAL) -> np.ndarray:
    return np.array([*np.ravel(centres), *radii, *goal], float)


def _straight(problem, t: float, u=(1.0, 1.0)) -> np.ndarray:
    return np.concatenate([[t], np.tile(u, problem.horizon)])


def test_sampler_follows_the_authors_rules(tabletop):
    y = tabletop.sample_params(np.random.default_rng(11), 200)
    start = np.array(tabletop.settings.start)
    for row in y:
        centres, radii, goal = row[:8].reshape(4, 2), row[8:12], row[12:]
        assert any(np.array_equal(goal, c) for c in CORNERS)
        assert np.all((radii >= 0.5) & (radii <= 1.0))
        low, high = np.minimum(start, goal), np.maximum(start, goal)
        assert np.all((centres[:3] >= low) & (centres[:3] <= high))
        # the fourth obstacle lies on the start->goal segment, at a fraction in [0.3, 1]
        direction = goal - start
        fraction = np.dot(centres[3] - start, direction) / np.dot(direction, direction)
        assert 0.3 <= fraction <= 1.0
        np.testing.assert_allclose(start + fraction * direction, centres[3], atol=1e-12)
        for point in (start, goal):
            assert np.all(np.linalg.norm(centres - point, axis=1) >= 0.8 + radii)
        for i in range(4):
            for j in range(i + 1, 4):
                assert np.linalg.norm(centres[i] - centres[j]) >= radii[i] + radii[j]
    # every corner occurs
    assert len({tuple(r[12:]) for r in y}) == 4


def test_straight_feasible_path_has_zero_violation(tabletop):
    y = _y(CLEAR_OBSTACLES)
    x = _straight(tabletop, t=4.0)  # u = (1, 1) for 4 s ends exactly at the goal
    states = tabletop.rollout(x[None], y)
    np.testing.assert_allclose(states[0, -1], GOAL, atol=1e-12)
    assert tabletop.violation(x[None], y)[0] == 0.0
    assert tabletop.is_feasible(x[None], y)[0]


def test_missing_the_goal_costs_the_squared_distance(tabletop):
    y = _y(CLEAR_OBSTACLES)
    x = _straight(tabletop, t=3.0)  # ends at (8, 8): |p - g|^2 = 2
    expected = 2.0 - 0.2**2 - 1e-3
    assert tabletop.violation(x[None], y)[0] == pytest.approx(expected, rel=1e-12)


def test_collision_is_a_violation(tabletop):
    centres = [(7.0, 7.0), *CLEAR_OBSTACLES[1:]]  # obstacle 1 sits on the path
    y = _y(centres)
    x = _straight(tabletop, t=4.0)
    v = tabletop.violation(x[None], y)[0]
    assert v > 0.1
    # the node at (7, 7) alone contributes (0.2 + 0.5)^2 - 0 - relax
    assert v >= 0.7**2 - 1e-3


def test_goal_tolerance_is_a_disc(tabletop):
    y = _y(CLEAR_OBSTACLES)
    # end 0.15 short along the diagonal: inside the 0.2 disc, so V = 0
    x = _straight(tabletop, t=4.0 - 0.15 / math.sqrt(2))
    assert tabletop.violation(x[None], y)[0] == 0.0
