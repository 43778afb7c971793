"""The native kernel (generators.native): CasADi's SX algorithm as one C loop over the rows,
built by the system's C compiler. It must give CasADi's numbers for every operation it
writes, on every built-in problem, at batch sizes that are not a multiple of the vector
width; the disk cache must be used and mended; where no compiler is found, ``auto`` falls
back and an explicit ``native`` says why in one line."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from bench import seeds
from bench.errors import BenchError
from bench.registry import create_problem
from generators import native
from generators import violation_gradient as vg

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="no C compiler on this machine")


def _every_operation() -> ca.Function:
    """One output per operation the emitter writes, on inputs a (any sign) and b (> 1)."""
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    outputs = [
        a + b, a - b, a * b, a / b, b ** a, a ** 3, ca.atan2(a, b), ca.fmin(a, b),
        ca.fmax(a, b), ca.fmod(b, a + 3), ca.copysign(b, a), ca.hypot(a, b), a < b, a <= b,
        a == b, a != b, ca.logic_and(a > 0, b > 1.5), ca.logic_or(a > 0, b > 1.5),
        ca.if_else(a > 0, b, 0), -a, a ** 2, 2 * a, 1 / b, ca.logic_not(a > 0), ca.fabs(a),
        ca.sqrt(b), ca.exp(a), ca.log(b), ca.sin(a), ca.cos(a), ca.tan(a), ca.asin(a / 4),
        ca.acos(a / 4), ca.atan(a), ca.sinh(a), ca.cosh(a), ca.tanh(a), ca.asinh(a),
        ca.acosh(b), ca.atanh(a / 4), ca.floor(a), ca.ceil(a), ca.erf(a), ca.log1p(b),
        ca.expm1(a), ca.sign(a),
    ]
    return ca.Function("every_operation", [a, b], [ca.vertcat(*outputs)])


@needs_cc
def test_every_operation_gives_casadis_value():
    function = _every_operation()
    kernel = native.Kernel(function)
    rng = np.random.default_rng(0)
    rows = 11
    a = rng.uniform(-3, 3, size=(rows, 3))
    a[0] = [0.0, -0.0, 1.0]  # sign at zero, ties of the comparisons
    b = rng.uniform(1.01, 3, size=(rows, 3))
    b[0, 2] = 1.0
    (out,) = kernel(a, b)
    expected = np.stack([np.asarray(function(a[r], b[r])).ravel() for r in range(rows)])
    assert out.shape == expected.shape
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-15)


@needs_cc
@pytest.mark.parametrize("name, settings", [("tabletop", {"horizon": 10}),
                                            ("twocar", {"horizon": 8}),
                                            ("cartpole", {"horizon": 8}),
                                            ("quadrotor", {"horizon": 6})])
def test_native_gives_casadis_v_and_gradient(name, settings):
    """Against CasADi's own evaluation of the same graph (on the development machine the two
    were equal bit for bit; other CPUs' vector sin and cos may differ in the last bits). Short
    horizons keep the builds to seconds with a cold cache; every operation of the full
    problems is there (benchmarks/violation_speed.py builds those)."""
    problem = create_problem(name, settings)
    rng = np.random.default_rng(5)
    for rows, margin in ((1, 0.0), (5, 1e-3), (9, 0.05)):
        x = torch.as_tensor(rng.uniform(*problem.bounds(), size=(rows, problem.n)))
        y = torch.as_tensor(seeds.held_out_params(problem, 0, rows))
        v_n, g_n = vg.value_and_gradient(problem, x, y, margin, "native")
        v_c, g_c = vg.value_and_gradient(problem, x, y, margin, "casadi")
        assert v_n.dtype == g_n.dtype == torch.float64 and g_n.shape == (rows, problem.n)
        np.testing.assert_allclose(v_n, v_c, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g_n, g_c, rtol=1e-10, atol=1e-12 * float(g_c.abs().max()))
    # the value is V itself (margin 0), whatever the margin of the gradient
    v_rows = [problem.violation_casadi(x[r].numpy(), y[r].numpy()) for r in range(rows)]
    np.testing.assert_allclose(v_n, v_rows, rtol=1e-12)
    # float32 in, float32 out (what steering passes)
    v32, g32 = vg.value_and_gradient(problem, x.float(), y.float(), 0.05, "native")
    assert v32.dtype == g32.dtype == torch.float32
    assert vg.choose("auto", 4096, problem) == "native"
    assert vg.choose("auto", 10, problem) == "casadi"


def test_merging_common_subexpressions_leaves_v_and_its_gradient_bit_for_bit():
    """The margin function merges repeated subexpressions (ca.cse): the graph without it gives
    the same V and gradient to the last bit, in fewer instructions."""
    from bench.backend import casadi_positive, hinge_terms

    problem = create_problem("twocar", {"horizon": 8})
    merged = vg.margin_function(problem)
    nlp = problem.symbolic()
    margin = ca.SX.sym("margin")
    relax = tuple(ca.DM(r) for r in problem.relaxations())

    def relaxed(m):
        return sum((ca.sum1(t) for t in hinge_terms(nlp.ineq, nlp.eq, relax, m,
                                                     casadi_positive, ca.fabs) if t.numel()),
                   ca.SX(0))

    plain = ca.Function("plain", [nlp.w, nlp.y, margin],
                        [relaxed(0.0), ca.gradient(relaxed(margin), nlp.w)])
    assert merged.n_instructions() < plain.n_instructions()
    rng = np.random.default_rng(2)
    y = seeds.held_out_params(problem, 0, 4)
    for r in range(4):
        x = rng.uniform(*problem.bounds())
        for a, b in zip(merged(x, y[r], 1e-3), plain(x, y[r], 1e-3), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@needs_cc
def test_the_disk_cache_is_used_and_a_damaged_entry_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("TRAJBENCH_KERNEL_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    inputs = np.array([[0.5, 2.0], [1.0, -1.0]])
    expected = np.sin(inputs[:, :1]) * inputs[:, 1:]
    cached = ca.Function("cached", [x], [ca.sin(x[0]) * x[1]])
    np.testing.assert_allclose(native.Kernel(cached)(inputs)[0], expected, rtol=1e-15)
    assert len(list(tmp_path.glob("*.so"))) == 1
    compile_ = native._compile

    def no_compile(*args):
        raise AssertionError("compiled although the cache held the kernel")

    monkeypatch.setattr(native, "_compile", no_compile)
    np.testing.assert_allclose(native.Kernel(cached)(inputs)[0], expected, rtol=1e-15)
    # a damaged entry (a crash of an old version, a full disk) is built again
    monkeypatch.setattr(native, "_compile", compile_)
    damaged = ca.Function("damaged", [x], [ca.sin(x[0]) * x[1]])
    path = native.library_path(native.emit(native.densified(damaged)),
                               native.compiler())
    path.write_bytes(b"not a shared library")
    np.testing.assert_allclose(native.Kernel(damaged)(inputs)[0], expected, rtol=1e-15)
    assert path.read_bytes() != b"not a shared library"


def test_without_a_compiler_auto_falls_back_and_native_says_why(monkeypatch):
    monkeypatch.setenv("TRAJBENCH_CC", "no-such-compiler-here")
    problem = create_problem("tabletop", {"horizon": 7})  # a problem no other test built
    vg._native.cache_clear()
    try:
        assert vg.choose("auto", 4096, problem) == "torch"
        x = torch.zeros((2, problem.n), dtype=torch.float64)
        y = torch.as_tensor(seeds.held_out_params(problem, 0, 2))
        with pytest.raises(BenchError, match="no C compiler"):
            vg.value_and_gradient(problem, x, y, 1e-3, "native")
    finally:
        vg._native.cache_clear()


def test_an_mx_function_is_refused_with_a_reason():
    x = ca.MX.sym("x", 2)
    with pytest.raises(native.NativeUnavailable, match="not an SX function"):
        native.Kernel(ca.Function("mx", [x], [x * 2]))


@needs_cc
def test_inputs_of_the_wrong_shape_are_refused():
    x = ca.SX.sym("x", 2)
    kernel = native.Kernel(ca.Function("double_it", [x], [2 * x]))
    with pytest.raises(ValueError, match=r"expected \(3, 2\)"):
        kernel(np.zeros((3, 5)))
    np.testing.assert_array_equal(kernel(np.array([1.0, 2.0]))[0], [[2.0, 4.0]])


def test_the_cli_says_in_one_line_that_native_needs_a_compiler(tmp_path):
    from tests.conftest import run_bench
    from tests.e2e import PINNED

    done = run_bench("run", "--problem", "tabletop", "--generator", "guided", "--refiner",
                     "none", "--problems", "1", "--per-problem", "2", "--set", "horizon=10",
                     "--generator-set", f"guided.checkpoint={PINNED}",
                     "--generator-set", "guided.base=ddpm",
                     "--generator-set", "guided.violation_backend=native",
                     "--out", str(tmp_path / "runs"),
                     env={"TRAJBENCH_CC": "no-such-compiler-here",
                          "TRAJBENCH_KERNEL_CACHE": str(tmp_path / "kernels")})
    assert done.returncode == 2, done.stderr
    errors = [line for line in done.stderr.splitlines() if "error" in line]
    assert errors == ["bench: error: backend 'native' for problem 'tabletop': no C compiler "
                      "found (set TRAJBENCH_CC, or install cc)"]
    assert "Traceback" not in done.stderr
