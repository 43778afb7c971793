"""The checks every problem must pass: one definition, two backends that agree, a V of the
documented form, transcriptions that are the same NLP, clear errors on bad input."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from bench.conformance.core import Skip, check
from bench.conformance.subject import ProblemSubject, assert_close, candidates, is_ocp
from bench.errors import ShapeError
from bench.problem import Problem

# The checks that evaluate the problem at sampled parameters build on these two: when either
# fails, they are skipped because of it (one mistake, one failure).
EVALUATES = ("dimensions", "sampler")
SAMPLER_SEEDS = (7, 8, 9, 10)  # the sampler check's seeds, subject.sampler_rows over them


@check("problem")
def check_dimensions(subject: ProblemSubject) -> None:
    """x's layout, the bounds, y and the constraint groups agree with the NLP's sizes."""
    problem = subject.problem
    layout = problem.x_layout()
    starts = list(np.cumsum([0] + [b.size for b in layout])[:-1])
    assert [b.start for b in layout] == starts, f"x_layout blocks are not contiguous: " \
        f"starts {[b.start for b in layout]}, expected {starts}"
    for b in layout:
        assert int(np.prod(b.shape)) == b.size, f"block {b.name}: shape {b.shape} has " \
            f"{int(np.prod(b.shape))} entries, size says {b.size}"
    lower, upper = problem.bounds()
    assert lower.shape == upper.shape == (problem.n,), f"bounds have shapes {lower.shape}, " \
        f"{upper.shape}; expected ({problem.n},)"
    assert np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)), \
        "box bounds must be finite (uniform sampling and the generators' scaling need them)"
    assert np.all(lower < upper), f"lower < upper fails at {np.flatnonzero(lower >= upper)}"
    assert problem.k == len(problem.param_space()) >= 0
    nlp = problem.symbolic()
    assert nlp.w.shape == (problem.n, 1), f"symbolic x is {nlp.w.shape}, n = {problem.n}"
    assert nlp.y.shape == (problem.k, 1), f"symbolic y is {nlp.y.shape}, k = {problem.k}"
    assert nlp.ineq.shape[0] == problem.n_ineq, f"expressions() gives {nlp.ineq.shape[0]} " \
        f"inequalities, constraint_groups() count {problem.n_ineq}"
    assert nlp.eq.shape[0] == problem.n_eq, f"expressions() gives {nlp.eq.shape[0]} " \
        f"equalities, constraint_groups() count {problem.n_eq}"
    relax_g, relax_h = problem.relaxations()
    assert relax_g.shape == (problem.n_ineq,) and relax_h.shape == (problem.n_eq,)


@check("problem")
def check_sampler(subject: ProblemSubject) -> None:
    """sample_params is seeded, has shape (m, k), is finite and stays in param_space, over
    1,024 rows of four seeds.

    A sampler that draws a bad row now and then (a NaN from a rejection loop that gave up)
    shows in a thousand rows where a dozen pass; the message names the column and the row."""
    problem = subject.problem
    space = problem.param_space()
    first = None
    rows = max(1, subject.sampler_rows // len(SAMPLER_SEEDS))
    for seed in SAMPLER_SEEDS:
        a = np.asarray(problem.sample_params(np.random.default_rng(seed), rows))
        assert a.shape == (rows, problem.k), \
            f"sample_params(rng, {rows}) has shape {a.shape}; param_space() declares " \
            f"k = {problem.k}, so ({rows}, {problem.k}) was expected"
        bad = ~np.isfinite(a)
        if bad.any():
            row, col = map(int, np.argwhere(bad)[0])
            raise AssertionError(
                f"sample_params drew non-finite values: y[{col}] ({space[col].name}) = "
                f"{a[row, col]} at row {row} of seed {seed}; {int(bad.any(axis=1).sum())} of "
                f"{rows} rows of that seed have one")
        for j, spec in enumerate(space):
            outside = (a[:, j] < spec.low) | (a[:, j] > spec.high)
            if outside.any():
                row = int(np.flatnonzero(outside)[0])
                raise AssertionError(
                    f"y[{j}] ({spec.name}) leaves [{spec.low}, {spec.high}]: {a[row, j]!r} at "
                    f"row {row} of seed {seed} ({int(outside.sum())} of {rows} rows)")
        if first is None:
            first = a
            again = problem.sample_params(np.random.default_rng(seed), rows)
            assert np.array_equal(a, again), "the same seed drew different parameters"
    assert problem.k == 0 or not np.array_equal(first, a), "different seeds drew the same y"


@check("problem", needs=EVALUATES)
def check_casadi_matches_torch(subject: ProblemSubject) -> None:
    """J, g, h and V agree between CasADi and batched torch (float64) to 1e-9."""
    problem = subject.problem
    f = problem.symbolic().functions
    for seed in range(subject.draws):
        rng = np.random.default_rng(100 + seed)
        y = problem.sample_params(rng, 3)
        x = candidates(problem, rng, 3, spread=(0.5, 1.0, 1.5)[seed % 3])
        objective, ineq, eq = problem.evaluate(x, y)
        import torch

        # torch in: the batched torch V (numpy in takes the CasADi path below 512 rows)
        violation = problem.violation(torch.as_tensor(x), torch.as_tensor(y)).detach().numpy()
        for i in range(len(x)):
            where = f"seed {seed}, candidate {i}"
            assert_close(objective[i], float(f["objective"](x[i], y[i])), f"J ({where})")
            assert_close(ineq[i], np.asarray(f["ineq"](x[i], y[i])).ravel(), f"g ({where})")
            assert_close(eq[i], np.asarray(f["eq"](x[i], y[i])).ravel(), f"h ({where})")
            assert_close(violation[i], problem.violation_casadi(x[i], y[i]), f"V ({where})")


@check("problem", needs=EVALUATES)
def check_symmetries(subject: ProblemSubject) -> None:
    """Each declared symmetry g maps the box and y's ranges onto themselves, keeps J, V and
    the constraint values (reordered) of every (x, y) in (g(x), g(y)), and leaves the
    sampler's distribution of y unchanged (each entry's two-sample Kolmogorov-Smirnov
    distance on 1,000 seeded draws below the 1e-6 level's)."""
    from bench.symmetry import group

    problem = subject.problem
    generators = problem.symmetries()
    if not generators:
        raise Skip("the problem declares no symmetries")
    elements = group(problem)
    lower, upper = problem.bounds()
    specs = problem.param_space()
    y_low = np.array([p.low for p in specs], float)
    y_high = np.array([p.high for p in specs], float)
    for g in generators:
        for what, lo, hi, apply in (("the box of x", lower, upper, g.apply_x),
                                    ("the ranges of y", y_low, y_high, g.apply_y)):
            a, b = apply(lo), apply(hi)
            assert_close(np.minimum(a, b), lo, f"{g.name}: the image of {what} (low)")
            assert_close(np.maximum(a, b), hi, f"{g.name}: the image of {what} (high)")
    rng = np.random.default_rng(11)
    y = problem.sample_params(rng, 4)
    x = candidates(problem, rng, 4)
    objective, ineq, eq = problem.evaluate(x, y)
    violation = problem.violation(x, y)
    for g in elements:
        gj, gg, gh = problem.evaluate(g.apply_x(x), g.apply_y(y))
        assert_close(gj, objective, f"{g.name}: J(g(x), g(y)) against J(x, y)")
        assert_close(problem.violation(g.apply_x(x), g.apply_y(y)), violation,
               f"{g.name}: V(g(x), g(y)) against V(x, y)")
        assert_close(np.sort(gg, axis=1), np.sort(ineq, axis=1), f"{g.name}: the inequality values")
        assert_close(np.sort(gh, axis=1), np.sort(eq, axis=1), f"{g.name}: the equality values")
    draws = problem.sample_params(np.random.default_rng(12), 1000)
    critical = 2.7 * math.sqrt(2.0 / len(draws))  # two-sample KS at about 1e-6
    for g in generators:
        mapped = g.apply_y(draws)
        for j in range(problem.k):
            distance = _ks_distance(mapped[:, j], draws[:, j])
            assert distance < critical, f"{g.name}: sample_params draws g(y) unlike y " \
                f"(y[{j}]: Kolmogorov-Smirnov distance {distance:.3f} >= {critical:.3f} on " \
                f"{len(draws)} draws)"


def _ks_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The largest gap between the empirical distribution functions of a and b."""
    a, b = np.sort(a), np.sort(b)
    points = np.concatenate([a, b])
    gap = (np.searchsorted(a, points, side="right") / len(a)
           - np.searchsorted(b, points, side="right") / len(b))
    return float(np.abs(gap).max())


@check("problem", needs=EVALUATES)
def check_violation_formula(subject: ProblemSubject) -> None:
    """V = sum max(0, g - r) + sum max(0, |h| - r), V >= 0, and its families add up to V."""
    problem = subject.problem
    rng = np.random.default_rng(3)
    y = problem.sample_params(rng, 6)
    x = candidates(problem, rng, 6, spread=1.5)
    _, ineq, eq = problem.evaluate(x, y)
    relax_g, relax_h = problem.relaxations()
    expected = (np.maximum(ineq - relax_g, 0).sum(1)
                + np.maximum(np.abs(eq) - relax_h, 0).sum(1))
    violation = problem.violation(x, y)
    assert_close(violation, expected, "V against its formula", tol=1e-12)
    assert np.all(violation >= 0), "V is negative"
    by_family = problem.violation_by_family(x, y)
    assert list(by_family) == problem.constraint_families()
    assert_close(sum(by_family.values()), violation, "the families' V against V")
    x[0, -1] = np.nan
    by_family = problem.violation_by_family(x, y)
    assert all(np.isinf(v[0]) for v in by_family.values()), \
        "a non-finite candidate must be +inf in every family"


@check("problem", needs=EVALUATES)
def check_gradient(subject: ProblemSubject) -> None:
    """torch's gradient of V matches finite differences (away from the kinks of max)."""
    import torch

    problem = subject.problem
    rng = np.random.default_rng(1)
    y = torch.tensor(problem.sample_params(rng, 2))
    x = torch.tensor(candidates(problem, rng, 2, spread=0.8))
    relax_g, relax_h = (torch.tensor(r) for r in problem.relaxations())
    gaps = [(problem.inequalities(x, y) - relax_g).abs().flatten(),
            (problem.equalities(x, y).abs() - relax_h).abs().flatten(),
            problem.equalities(x, y).abs().flatten()]
    gap = torch.cat(gaps).min() if sum(g.numel() for g in gaps) else torch.tensor(1.0)
    if gap <= 1e-4:
        raise Skip("the random test points lie on a kink of max(0, .)")
    x.requires_grad_(True)
    ok = torch.autograd.gradcheck(lambda z: problem.violation(z, y), (x,), eps=1e-6,
                                  atol=1e-5, rtol=1e-4, fast_mode=True, raise_exception=False)
    assert ok, "torch's gradient of V disagrees with finite differences"


@check("problem", needs=EVALUATES)
def check_float32(subject: ProblemSubject) -> None:
    """V in float32 stays float32 and matches float64 to 1e-3 (relative)."""
    import torch

    problem = subject.problem
    rng = np.random.default_rng(2)
    y = problem.sample_params(rng, 8)
    x = candidates(problem, rng, 8)
    v64 = problem.violation(torch.tensor(x), torch.tensor(y))
    v32 = problem.violation(torch.tensor(x, dtype=torch.float32),
                            torch.tensor(y, dtype=torch.float32))
    assert v32.dtype == torch.float32, f"float32 in gave {v32.dtype} out"
    assert_close(v32.numpy(), v64.numpy(), "V in float32 against float64", tol=1e-3)


@check("problem", needs=EVALUATES)
def check_non_finite(subject: ProblemSubject) -> None:
    """A candidate with NaN or inf has V = +inf and is infeasible, in torch and CasADi."""
    problem = subject.problem
    rng = np.random.default_rng(3)
    y = problem.sample_params(rng, 3)
    x = candidates(problem, rng, 3)
    x[0, problem.n // 2] = np.nan
    x[1, 0] = np.inf
    v = problem.violation(x, y)
    assert v[0] == math.inf and v[1] == math.inf, f"V of NaN / inf candidates: {v[:2]}"
    assert np.isfinite(v[2]), f"V of a finite candidate is {v[2]}"
    assert not problem.is_feasible(x, y)[:2].any()
    assert problem.violation_casadi(x[0], y[0]) == math.inf


@check("problem", needs=EVALUATES)
def check_shapes(subject: ProblemSubject) -> None:
    """Wrong shapes raise ShapeError naming the expected shape; one y broadcasts."""
    problem = subject.problem
    rng = np.random.default_rng(4)
    y = problem.sample_params(rng, 2)
    x = candidates(problem, rng, 2)
    for bad_x, bad_y, what in ((x[:, :-1], y, "x one entry short"),
                               (x, y[:, :-1] if problem.k else np.ones((2, 1)), "y wrong k"),
                               (x, np.vstack([y, y]), "y of another batch")):
        try:
            problem.violation(bad_x, bad_y)
        except ShapeError:
            continue
        raise AssertionError(f"violation() accepted {what}")
    try:
        problem.violation_casadi(x[0, :-1], y[0])
    except ShapeError:
        pass
    else:
        raise AssertionError("violation_casadi() accepted x one entry short")
    assert_close(problem.violation(x, y[0]), problem.violation(x, np.vstack([y[0], y[0]])),
           "V with one y against the same y repeated")


@check("problem", needs=EVALUATES)
def check_transcriptions(subject: ProblemSubject) -> None:
    """Each transcription maps x to w and back; a lifted one has the same J (the problem's own
    objective), the same g, every equality h and zero defects at the lifted start."""
    problem = subject.problem
    rng = np.random.default_rng(5)
    y = problem.sample_params(rng, 2)
    x = candidates(problem, rng, 2)
    objective, ineq, eq = problem.evaluate(x, y)
    for transcription in ("single_shooting", "multiple_shooting"):
        nlp = problem.nlp(transcription)
        f = nlp.functions
        for i in range(len(x)):
            w = nlp.lift(x[i], y[i])
            where = f"{transcription}, candidate {i}"
            assert w.shape == (nlp.w.shape[0],), f"{where}: lift gave {w.shape}"
            assert nlp.lower.shape == nlp.upper.shape == w.shape, f"{where}: bounds' shapes"
            assert nlp.lifted == (w.size > problem.n), f"{where}: lifted says {nlp.lifted}"
            assert_close(nlp.project(w), x[i], f"{where}: project(lift(x))", tol=0)
            assert_close(float(f["objective"](w, y[i])), objective[i],
                   f"{where}: the NLP's J against the problem's objective")
            assert_close(np.asarray(f["ineq"](w, y[i])).ravel(), ineq[i], f"{where}: g")
            h = np.asarray(f["eq"](w, y[i])).ravel()
            own = getattr(nlp, "n_problem_eq", h.size)
            assert own == problem.n_eq, f"{where}: the NLP keeps {own} of the problem's " \
                f"{problem.n_eq} equalities"
            assert_close(h[:own], eq[i], f"{where}: the problem's equalities h")
            defects = np.abs(h[own:]).max(initial=0.0)
            assert defects < 1e-9 * max(1.0, np.abs(w).max()), \
                f"{where}: the lifted start has dynamics defects up to {defects:.3g}"


@check("problem", needs=EVALUATES)
def check_rollout(subject: ProblemSubject) -> None:
    """An optimal-control problem's rollout: shape (B, N+1, nx), the start s0(y), and the
    batched torch path equal to the component-wise one and to CasADi, for both integrators."""
    import torch

    from bench.ocp import OptimalControlProblem

    if not is_ocp(subject.problem):
        raise Skip("not an optimal-control problem")
    for integrator in ("rk4", "euler"):
        problem = subject.make({"integrator": integrator})
        assert isinstance(problem, OptimalControlProblem)
        rng = np.random.default_rng(11)
        y = problem.sample_params(rng, 3)
        x = candidates(problem, rng, 3)
        states = problem.rollout(x, y)
        assert states.shape == (3, problem.horizon + 1, problem.nx), \
            f"rollout has shape {states.shape}"
        xt, yt = torch.tensor(x), torch.tensor(y)
        fast = problem.evaluate_unchecked(xt, yt)
        slow = Problem.evaluate_unchecked(problem, xt, yt)
        for a, b, what in zip(fast, slow, ("J", "g", "h"), strict=True):
            assert_close(a.numpy(), b.numpy(), f"{integrator}: batched {what} against "
                   "component-wise", tol=1e-11)
        lifted = problem.nlp("multiple_shooting")
        for i in range(len(x)):
            assert_close(lifted.lift(x[i], y[i])[problem.n:], states[i, 1:].reshape(-1),
                   f"{integrator}: CasADi's rollout against torch's", tol=1e-10)


@check("problem")
def check_describe(subject: ProblemSubject) -> None:
    """describe() has the documented keys, agrees with n and k and is plain JSON."""
    problem = subject.problem
    info = problem.describe()
    missing = {"name", "description", "n", "k", "x_layout", "params", "constraints",
               "integrator", "horizon", "bounds", "formulas", "settings"} - set(info)
    assert not missing, f"describe() lacks {sorted(missing)}"
    assert info["n"] == problem.n and info["k"] == problem.k
    assert sum(b["size"] for b in info["x_layout"]) == problem.n
    json.dumps(info)
    if is_ocp(problem):
        for names, units in (("states", "state_units"), ("controls", "control_units")):
            assert len(info[units]) == len(info[names]), \
                f"{len(info[units])} {units} for {len(info[names])} {names}"


@check("problem")
def check_registered(subject: ProblemSubject) -> None:
    """It is registered under its own name and has a one-line description."""
    if not subject.registered:
        raise Skip("checked from its class, not through an entry point")
    problem = subject.problem
    assert problem.name == subject.name, f"registered as '{subject.name}', name says " \
        f"'{problem.name}'"
    assert problem.description, "no description for bench list"


@check("problem", needs=EVALUATES)
def check_plot(subject: ProblemSubject) -> None:
    """plot_trajectories draws a candidate of the problem (states and controls against time
    for an optimal-control problem) into a PNG."""
    from bench.reporting.plot import plot_trajectories

    problem = subject.problem
    rng = np.random.default_rng(12)
    y = problem.sample_params(rng, 1)[0]
    x = candidates(problem, rng, 1)[0]
    with tempfile.TemporaryDirectory() as folder:
        path = plot_trajectories(problem, y, [("sample", x)], Path(folder) / "check.png")
        data = path.read_bytes()
    assert data[:4] == b"\x89PNG", "plot_trajectories did not write a PNG"
