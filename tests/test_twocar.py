"""Two-car: the sampler's rejection rules and V on hand-built trajectories.

The hand-built plan turns each car in place towards its goal, then drives it straight with a
symmetric accelerate/decelerate profile. With the heading constant while moving, velocity is
linear and position quadratic within a step, so RK4 integrates it exactly and the plan ends
exactly on the goals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.registry import create_problem

CLEAR_OBSTACLES = np.array([2.0, 5.0, 8.0, 5.0, 0.5, 0.5])  # off both diagonals
T = 20.0


@pytest.fixture
def twocar():
    return create_problem("twocar")


def _plan(problem, turn_steps=(2, 5), move_steps=(18, 17), reach=(1.0, 1.0)) -> np.ndarray:
    """x for the plan: car c turns for turn_steps[c] steps, then moves for 2 * move_steps[c]."""
    n_steps, dt = problem.horizon, T / problem.horizon
    controls = np.zeros((n_steps, 4))
    headings = (-math.pi / 4, -3 * math.pi / 4)  # towards (10, 0) and (0, 0)
    distance = math.hypot(10.0, 10.0)
    for car in range(2):
        turn, move = turn_steps[car], move_steps[car]
        controls[:turn, 2 * car + 1] = headings[car] / (turn * dt)
        accel = reach[car] * distance / (move * dt) ** 2
        controls[turn: turn + move, 2 * car] = accel
        controls[turn + move: turn + 2 * move, 2 * car] = -accel
    assert np.abs(controls).max() <= 1.0
    return np.concatenate([[T], controls.reshape(-1)])


def test_sampler_follows_the_authors_rules(twocar):
    y = twocar.sample_params(np.random.default_rng(12), 300)
    protected = np.array([(0, 10), (10, 10), (10, 0), (0, 0)], float)
    for row in y:
        centres, radii = row[:4].reshape(2, 2), row[4:]
        assert np.all((centres >= 2) & (centres <= 8))
        assert np.all((radii >= 0.5) & (radii <= 1.5))
        for point in protected:
            assert np.all(np.linalg.norm(centres - point, axis=1) >= 0.8 + radii)
        assert np.linalg.norm(centres[0] - centres[1]) >= radii.sum()


def test_hand_built_plan_is_feasible(twocar):
    x = _plan(twocar)
    states = twocar.rollout(x[None], CLEAR_OBSTACLES)[0]
    np.testing.assert_allclose(states[-1, [0, 1]], (10.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(states[-1, [4, 5]], (0.0, 0.0), atol=1e-9)
    assert np.abs(states[:, [2, 6]]).max() <= 2.0
    gap = np.linalg.norm(states[:, :2] - states[:, 4:6], axis=1).min()
    assert gap > 0.4
    assert twocar.violation(x[None], CLEAR_OBSTACLES)[0] == 0.0


def test_obstacle_on_the_path_is_a_violation(twocar):
    y = CLEAR_OBSTACLES.copy()
    y[:2] = (3.0, 7.0)  # on car 1's diagonal
    assert twocar.violation(_plan(twocar)[None], y)[0] > 0.1


def test_cars_touching_is_a_violation(twocar):
    # Both cars start moving at the same step with the same profile: they meet at (5, 5).
    x = _plan(twocar, turn_steps=(5, 5), move_steps=(17, 17))
    states = twocar.rollout(x[None], CLEAR_OBSTACLES)[0]
    gap = np.linalg.norm(states[:, :2] - states[:, 4:6], axis=1)
    assert gap.min() < 0.4
    _, ineq, _ = twocar.evaluate(x[None], CLEAR_OBSTACLES)
    nodes = twocar.horizon + 1
    car_car = ineq[0, 4 * nodes: 5 * nodes]  # group order: 4 car/obstacle, then car-car
    np.testing.assert_allclose(car_car, 0.4**2 - gap**2, atol=1e-12)
    expected = np.maximum(car_car - 1e-3, 0).sum()
    assert expected > 0
    assert twocar.violation(x[None], CLEAR_OBSTACLES)[0] == pytest.approx(expected, rel=1e-9)


def test_falling_short_of_the_goal_is_a_violation(twocar):
    x = _plan(twocar, reach=(0.9, 1.0))  # car 1 stops 10% short
    shortfall = 0.1 * math.hypot(10.0, 10.0)
    expected = shortfall**2 - 0.2**2 - 1e-3
    assert twocar.violation(x[None], CLEAR_OBSTACLES)[0] == pytest.approx(expected, rel=1e-9)


def test_speed_bound_is_a_violation(twocar):
    x = _plan(twocar)
    x[1:] = 0.0
    x[1::4] = 1.0  # car 1 accelerates for the whole 20 s: v reaches 20
    states = twocar.rollout(x[None], CLEAR_OBSTACLES)[0]
    over = np.maximum(states[:, 2] - 2.0 - 1e-3, 0).sum()
    assert over > 0
    v = twocar.violation(x[None], CLEAR_OBSTACLES)[0]
    assert v >= over


def test_horizon_is_a_setting():
    short = create_problem("twocar", {"horizon": 20})
    assert short.n == 1 + 20 * 4 and short.n_ineq == 9 * 21 + 2


def test_the_scene_axes_name_both_cars_coordinates():
    """Both cars are drawn in one plane; the axes said p_x1 / p_y1 (car 1's) alone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bench.registry import create_problem
    from bench.reporting.plot import frame

    problem = create_problem("twocar", {"horizon": 10})
    scene = problem.scene(problem.sample_params(np.random.default_rng(0), 1)[0])
    figure, ax = plt.subplots()
    frame(ax, scene, problem)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("p_x1, p_x2", "p_y1, p_y2")
    plt.close(figure)
