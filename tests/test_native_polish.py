"""The polish loop in C (generators.native_polish): the Python loop's iterates to the last
bit, on problems whose candidates leave the batch at different steps, with non-finite and
out-of-box rows; and where it cannot be built, polish falls back to the Python loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bench import seeds
from bench.registry import create_problem
from generators import native, native_polish, polish
from generators import violation_gradient as vg
from generators.polish import PolishSettings, polish_and_violation

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="no C compiler on this machine")


def _candidates(problem, rows: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Held-out parameters and uniform candidates, one of them NaN and one outside the box."""
    rng = np.random.default_rng(seed)
    lower, upper = problem.bounds()
    y = seeds.held_out_params(problem, seed, rows)
    x = rng.uniform(lower, upper, size=(rows, problem.n))
    x[1] = np.nan
    x[2] = upper + 0.3 * (upper - lower)
    return x, y


def _python_loop(monkeypatch) -> None:
    monkeypatch.setattr(polish, "_loop_kernel", lambda *args: None)


@needs_cc
@pytest.mark.parametrize("name, settings, lr", [("tabletop", {"horizon": 10}, 0.05),
                                                ("twocar", {"horizon": 8}, 0.05)])
def test_the_c_loop_gives_the_python_loops_iterates_to_the_last_bit(name, settings, lr,
                                                                      monkeypatch):
    problem = create_problem(name, settings)
    x, y = _candidates(problem, 12, 3)
    chosen = PolishSettings(steps=80, lr=lr, backend="native")
    assert polish._loop_kernel(problem, y.shape[1], chosen, len(x)) is not None
    fast, v_fast = polish_and_violation(problem, x, y, chosen)
    _python_loop(monkeypatch)
    slow, v_slow = polish_and_violation(problem, x, y, chosen)
    np.testing.assert_array_equal(fast, slow)
    assert np.isnan(fast[1]).all()  # a non-finite candidate is left alone
    lower, upper = problem.bounds()
    finite = np.isfinite(fast).all(axis=1)
    assert np.all((fast[finite] >= lower) & (fast[finite] <= upper))
    # V from the native kernel there, from CasADi here: the same graph in float64
    np.testing.assert_allclose(v_fast, v_slow, rtol=1e-11, atol=1e-12)
    assert np.all(v_fast[finite] <= problem.violation(x[finite], y[finite]) + 1e-12)


@needs_cc
def test_rows_leave_at_different_steps_and_the_loop_counts_its_steps():
    """Rows at V = 0 stop while the rest go on: the loop's result for each row is the same
    whatever else is in the batch, and it stops early once every row is feasible."""
    problem = create_problem("tabletop", {"horizon": 10})
    x, y = _candidates(problem, 8, 5)
    finite = np.isfinite(x).all(axis=1)
    x, y = x[finite], y[finite]
    kernel = native_polish.polish_kernel(problem, y.shape[1])
    lower, upper = problem.bounds()
    args = (lower, upper - lower, 1e-3, 0.05, 60)
    batch, v, taken = kernel(x, y, *args)
    alone = np.vstack([kernel(x[i:i + 1], y[i:i + 1], *args)[0] for i in range(len(x))])
    np.testing.assert_array_equal(batch, alone)
    assert (v == 0).any() and (v > 0).any() and taken == 60
    feasible = batch[v == 0]
    _, _, again = kernel(feasible, y[v == 0], *args)
    assert again == 0  # every row starts at V = 0: no step taken
    with pytest.raises(ValueError, match="polish kernel"):
        kernel(x[:, :-1], y, *args)


def test_polish_adam_is_torch_adam_up_to_rounding():
    """Polish's Adam is torch.optim.Adam's step (same defaults, same order of operations) in
    numpy; torch's vectorised kernels may fuse a multiply and an add, so after 40 steps the
    two agree to rounding, not always to the last bit."""
    rng = np.random.default_rng(3)
    start = rng.uniform(size=(7, 11))
    grads = [rng.normal(size=start.shape) * (rng.uniform(size=start.shape) > 0.3)
             for _ in range(40)]
    reference = torch.tensor(start, requires_grad=True)
    optimiser = torch.optim.Adam([reference], lr=0.05)
    mine = start.copy()
    adam = polish._Adam(mine, 0.05)
    for grad in grads:
        optimiser.zero_grad(set_to_none=True)
        reference.grad = torch.tensor(grad)
        optimiser.step()
        adam.step(grad)
        np.testing.assert_allclose(mine, reference.detach().numpy(), rtol=1e-13, atol=1e-14)


def test_without_a_compiler_fast_polishes_by_the_python_loop(monkeypatch):
    monkeypatch.setenv("TRAJBENCH_CC", "no-such-compiler-here")
    problem = create_problem("tabletop", {"horizon": 9})  # a problem no other test built
    vg._native.cache_clear()
    native_polish.polish_kernel.cache_clear()
    try:
        x, y = _candidates(problem, 6, 7)
        settings = PolishSettings(steps=20, backend="fast")
        assert polish._loop_kernel(problem, y.shape[1], settings, len(x)) is None
        out, v = polish_and_violation(problem, x, y, settings)
        same, v_same = polish_and_violation(problem, x, y, settings.model_copy(
            update={"backend": "casadi"}))
        np.testing.assert_array_equal(out, same)
        np.testing.assert_array_equal(v, v_same)
    finally:
        vg._native.cache_clear()
        native_polish.polish_kernel.cache_clear()
