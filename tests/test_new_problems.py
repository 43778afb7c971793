"""The cart-pole and the quadrotor: their solutions re-simulated independently (numpy, the
models written here again from REFERENCE-FACTS.md, not the project's rollout), their samplers'
rules, and the numbers the formulations must reproduce."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import registry

G = 9.81


def rk4(f, s0: np.ndarray, controls: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
    """States at the step boundaries of ds/dt = f(s, u), u held over each step."""
    out = [np.asarray(s0, float)]
    h = dt / substeps
    for u in controls:
        s = out[-1]
        for _ in range(substeps):
            k1 = f(s, u)
            k2 = f(s + h / 2 * k1, u)
            k3 = f(s + h / 2 * k2, u)
            k4 = f(s + h * k3, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(s)
    return np.array(out)


def cartpole_field(m2: float, m1: float = 1.0, length: float = 0.5):
    """Kelly (2017), eq. (E.1)-(E.2)."""
    def f(s: np.ndarray, u: np.ndarray) -> np.ndarray:
        _, q2, dq1, dq2 = s
        force = u[0]
        share = m1 + m2 * (1 - math.cos(q2) ** 2)
        ddq1 = (length * m2 * math.sin(q2) * dq2**2 + force
                + m2 * G * math.cos(q2) * math.sin(q2)) / share
        ddq2 = -(length * m2 * math.cos(q2) * math.sin(q2) * dq2**2 + force * math.cos(q2)
                 + (m1 + m2) * G * math.sin(q2)) / (length * share)
        return np.array([dq1, dq2, ddq1, ddq2])
    return f


def quadrotor_field(s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """DiffuSolve's near-hover model, d0 = 10, d1 = 8, n0 = 10, kT = 0.91."""
    _, vx, thx, omx, _, vy, thy, omy, _, vz = s
    return np.array([vx, G * math.tan(thx), -8 * thx + omx, -10 * thx + 10 * u[0],
                     vy, G * math.tan(thy), -8 * thy + omy, -10 * thy + 10 * u[1],
                     vz, 0.91 * u[2] - G])


def _solved(name: str, seed: int):
    problem = registry.create_problem(name)
    ipopt = registry.create("refiner", "ipopt")
    rng = np.random.default_rng(seed)
    y = problem.sample_params(rng, 1)[0]
    result = ipopt.refine(problem, y, rng.uniform(*problem.bounds()))
    assert result.success, (result.status, result.message)
    return problem, y, result


@pytest.fixture(scope="module")
def cartpole_solution():
    return _solved("cartpole", 3)


@pytest.fixture(scope="module")
def quadrotor_solution():
    return _solved("quadrotor", 2)


def test_cartpole_solution_resimulated_in_numpy(cartpole_solution):
    """The refined controls, integrated here, swing the pole up: at rest, upright, at d."""
    problem, y, result = cartpole_solution
    d, m2 = y
    controls = result.x.reshape(problem.horizon, 1)
    dt = 2.0 / problem.horizon
    assert np.all(np.abs(controls) <= 20.0 + 1e-8)
    states = rk4(cartpole_field(m2), np.zeros(4), controls, dt)
    np.testing.assert_allclose(states, problem.rollout(result.x[None], y)[0], atol=1e-9)
    np.testing.assert_allclose(states[-1], [d, math.pi, 0.0, 0.0], atol=1e-6)
    assert np.abs(states[:, 0]).max() <= 2.0 + 1e-6
    assert result.objective == pytest.approx(float((controls**2).sum() * dt), rel=1e-9)
    # the same controls in (nearly) continuous time, RK4 with 50 substeps: still swung up
    # (measured here: 5e-3 rad off upright, 0.025 rad/s; dt = 0.05 s is the transcription's)
    fine = rk4(cartpole_field(m2), np.zeros(4), controls, dt, substeps=50)
    np.testing.assert_allclose(fine[-1], [d, math.pi, 0.0, 0.0], atol=0.05)


def test_quadrotor_solution_resimulated_in_numpy(quadrotor_solution):
    """The refined controls reach the goal ball clear of every sphere, in the follow-up's
    range of final times (their kept solutions: 4.20 to 4.57 s)."""
    problem, y, result = quadrotor_solution
    t = result.x[0]
    controls = result.x[1:].reshape(problem.horizon, 3)
    assert np.all(np.abs(controls[:, :2]) <= math.pi / 9 + 1e-8)
    assert np.all((controls[:, 2] >= -1e-8) & (controls[:, 2] <= 1.5 * G + 1e-8))
    s0 = np.zeros(10)
    s0[0] = -12.0
    states = rk4(quadrotor_field, s0, controls, t / problem.horizon)
    np.testing.assert_allclose(states, problem.rollout(result.x[None], y)[0], atol=1e-8)
    position = states[:, [0, 4, 8]]
    d = y[16]
    assert np.linalg.norm(position[-1] - [12 + d, d, d]) <= 0.5 + 1e-6
    centres = np.column_stack([y[0:4], y[4:8], y[8:12]])
    gaps = np.linalg.norm(position[:, None] - centres[None], axis=-1) - (0.5 + y[12:16])
    assert gaps.min() >= -1e-6
    assert 4.0 < t < 4.8
    fine = rk4(quadrotor_field, s0, controls, t / problem.horizon, substeps=20)
    assert np.linalg.norm(fine[-1, [0, 4, 8]] - [12 + d, d, d]) <= 0.5 + 1e-3


def test_quadrotor_sampler_follows_the_authors_rules():
    problem = registry.create_problem("quadrotor")
    y = problem.sample_params(np.random.default_rng(0), 20)
    d = y[:, 16]
    assert np.all(np.abs(d) <= 2.0)
    centres = np.stack([y[:, 0:4], y[:, 4:8], y[:, 8:12]], axis=-1)      # (m, 4, 3)
    radii = y[:, 12:16]
    assert np.all((radii >= 1.5) & (radii <= 3.5))
    assert np.all(np.abs(centres[:, :3, 0]) <= 6) and np.all(np.abs(centres[:, :3, 1:]) <= 3)
    start = np.array([-12.0, 0.0, 0.0])
    goal = np.column_stack([12 + d, d, d])
    for i in range(len(y)):
        line = start + (centres[i, 3, 0] + 12) / (24 + d[i]) * (goal[i] - start)
        np.testing.assert_allclose(centres[i, 3], line, atol=1e-12)
        assert abs(centres[i, 3, 0]) <= 2.4
        for point in (start, goal[i]):
            assert np.all(np.linalg.norm(centres[i] - point, axis=1) >= 2.0 + radii[i])
        for a in range(4):
            for b in range(a + 1, 4):
                gap = np.linalg.norm(centres[i, a] - centres[i, b])
                assert gap >= radii[i, a] + radii[i, b] + 1.5


def test_settings_that_leave_no_obstacle_layout_are_a_config_error(monkeypatch):
    import problems.quadrotor as quadrotor
    from bench import sampling
    from bench.errors import ConfigError

    monkeypatch.setattr(quadrotor, "LAYOUT_BATCHES", 2)  # the real budget takes ~35 s
    problem = registry.create_problem("quadrotor", {"clearance": 100.0})
    with pytest.raises(ConfigError, match="no admissible obstacle layout.*lower clearance"):
        problem.sample_params(np.random.default_rng(0), 1)
    monkeypatch.setattr(sampling, "MAX_TRIES", 10)  # tabletop and two-car draw through here
    problem = registry.create_problem("twocar", {"clearance": 100.0})
    with pytest.raises(ConfigError, match="no admissible obstacle layout.*lower clearance"):
        problem.sample_params(np.random.default_rng(0), 1)


def test_quadrotor_violation_uses_the_authors_relaxations():
    """Goal term relaxed by 0.02, obstacle terms by 0.01 (their violation code)."""
    problem = registry.create_problem("quadrotor")
    y = problem.sample_params(np.random.default_rng(1), 1)[0]
    x = np.zeros(problem.n)
    x[0] = 4.4
    _, ineq, _ = problem.evaluate(x[None], y)
    families = problem.violation_by_family(x[None], y)
    goal = ineq[0, -1]
    assert families["goal"][0] == pytest.approx(max(0.0, goal - 0.02))
    obstacles = ineq[0, :-1]
    assert families["obstacles"][0] == pytest.approx(np.maximum(obstacles - 0.01, 0).sum())


def test_a_report_states_the_relaxations_the_problem_uses():
    """The provenance line gives V's r per family where groups set their own, else one r."""
    from bench.reporting.report import relaxation

    assert relaxation(registry.create_problem("quadrotor")) == "obstacles 0.01, goal 0.02"
    assert relaxation(registry.create_problem("cartpole")) == "0.001"
    assert relaxation(registry.create_problem("twocar", {"violation_relax": 0.01})) == "0.01"


def test_cartpole_describes_fixed_time_minimum_effort():
    problem = registry.create_problem("cartpole")
    info = problem.describe()
    assert info["n"] == 40 and info["k"] == 2 and "fixed, t = 2" in info["final_time"]
    assert info["constraints"]["n_eq"] == 4
    assert [g["family"] for g in info["constraints"]["groups"]] == ["track"] * 2 + \
        ["terminal state"] * 4
    assert info["state_units"] == ["m", "rad", "m/s", "rad/s"]
    assert "u^2" in info["formulas"]["objective"]


@pytest.mark.parametrize(("name", "scene"), [("cartpole", False), ("quadrotor", True),
                                             ("tabletop", True)])
def test_trajectory_figure_draws_states_and_controls_with_units(name, scene):
    """States and controls against time, labelled from the problem; a planar scene only
    where the problem gives one (the cart-pole has none: no q1-against-q2 picture)."""
    from bench.reporting.plot import trajectory_figure

    problem = registry.create_problem(name)
    rng = np.random.default_rng(0)
    y = problem.sample_params(rng, 1)[0]
    figure = trajectory_figure(problem, y, [("start", rng.uniform(*problem.bounds()))])
    labels = [ax.get_ylabel() for ax in figure.axes]
    panels = problem.state_labels() + problem.control_labels()
    assert labels[:len(panels)] == panels
    assert len(figure.axes) == len(panels) + int(scene)
    assert {ax.get_xlabel() for ax in figure.axes[:len(panels)]} == {problem.time_label()}
    if name == "cartpole":
        assert labels[:5] == ["q1 [m]", "q2 [rad]", "dq1 [m/s]", "dq2 [rad/s]", "u [N]"]
        assert problem.time_label() == "t [s]"
    if name == "quadrotor":
        assert figure.axes[-1].get_xlabel() == "x [m]" and figure.axes[-1].get_ylabel() == "y [m]"
