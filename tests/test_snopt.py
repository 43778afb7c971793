"""The SNOPT refiner (refiners/snopt/): real solves through pydrake, the INFO-code mapping,
the limits, and how it presents itself when pydrake is missing.

The solving tests are skipped with the refiner's own reason when pydrake is not installed; the
tests that hide pydrake run either way (that is the case they are about).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from bench import registry
from bench.conformance.kkt import kkt_report
from refiners.snopt import NOT_INSTALLED, SnoptRefiner, message_of, status_of
from tests.conftest import REPO, seeded_instance

SKIP_REASON = SnoptRefiner.skip()
needs_pydrake = pytest.mark.skipif(SKIP_REASON is not None, reason=f"snopt: {SKIP_REASON}")

# Seeded uniform starts that SNOPT (default settings) solves in a few seconds here. From other
# seeds it often needs tens of seconds on two-car (as in the paper, Table 3: median 43.5 s
# from uniform starts) or ends infeasible on tabletop; the benchmark measures that, this test
# checks correctness, so the time limit is generous.
CONVERGING_SEEDS = {"tabletop": 0, "twocar": 1}


@pytest.fixture(scope="module")
def problems():
    return {name: registry.create_problem(name) for name in ("tabletop", "twocar")}


@pytest.fixture(scope="module")
def refiner():
    return SnoptRefiner({"time_limit_s": 120.0})


# ---- real solves -----------------------------------------------------------------------------
@needs_pydrake
@pytest.mark.parametrize("which", ["tabletop", "twocar"])
def test_converges_from_a_seeded_uniform_start(problems, refiner, which):
    problem = problems[which]
    y, x0 = seeded_instance(problem, CONVERGING_SEEDS[which])
    result = refiner.refine(problem, y, x0)
    assert result.status == "converged", (result.status, result.message)
    assert result.success and "INFO 1" in result.message
    assert result.x.shape == (problem.n,)
    assert result.violation < problem.settings.feasibility_tol
    assert result.objective == pytest.approx(problem.objective(result.x[None], y)[0])
    assert result.iterations > 0 and result.solve_time_s > 0 and result.setup_time_s > 0
    report = kkt_report(problem, result.x, y)
    assert report.ok(), report


@needs_pydrake
def test_single_shooting_gives_the_same_kind_of_answer(problems):
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, CONVERGING_SEEDS["tabletop"])
    result = SnoptRefiner({"transcription": "single_shooting",
                           "time_limit_s": 120.0}).refine(problem, y, x0)
    assert result.success, (result.status, result.message)
    assert result.x.shape == (problem.n,)
    assert kkt_report(problem, result.x, y).ok()


@needs_pydrake
def test_one_build_serves_every_y(problems, refiner):
    """y lives in a holder the evaluators read: solving P_a then P_b on one build gives what a
    fresh build gives for P_b (SNOPT is deterministic)."""
    problem = problems["tabletop"]
    y_a, x_a = seeded_instance(problem, CONVERGING_SEEDS["tabletop"])
    y_b, x_b = seeded_instance(problem, 5)
    refiner.refine(problem, y_a, x_a)
    setup = refiner.prepare(problem)
    shared = refiner.refine(problem, y_b, x_b)
    assert refiner.prepare(problem) == setup  # not rebuilt
    fresh = SnoptRefiner({"time_limit_s": 120.0}).refine(problem, y_b, x_b)
    assert shared.status == fresh.status and shared.iterations == fresh.iterations
    np.testing.assert_allclose(shared.x, fresh.x, rtol=0, atol=1e-9)


@needs_pydrake
def test_started_at_its_own_solution_it_stays(problems, refiner):
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, CONVERGING_SEEDS["tabletop"])
    first = refiner.refine(problem, y, x0)
    again = refiner.refine(problem, y, first.x)
    assert again.success and again.objective == pytest.approx(first.objective, rel=1e-6)
    assert again.iterations < first.iterations


@needs_pydrake
def test_evaluators_give_casadi_values_and_chain_rule_derivatives(problems):
    """The blocks together are (g; h) with its Jacobian, also for a seed that is not the
    identity SNOPT uses; the cost block (J's gradient) likewise."""
    import casadi as ca
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    from refiners.snopt.evaluators import (
        EvaluatorState,
        block_evaluator,
        constraint_blocks,
        make_block,
    )

    problem = problems["twocar"]
    nlp = problem.multiple_shooting()
    y, x0 = seeded_instance(problem, 3)
    w = nlp.lift(x0, y) + 0.01 * np.random.default_rng(0).standard_normal(nlp.w.shape[0])
    c = ca.vertcat(nlp.ineq, nlp.eq)
    value = np.asarray(ca.Function("c", [nlp.w, nlp.y], [c])(w, y)).ravel()
    jacobian = np.asarray(ca.Function("J", [nlp.w, nlp.y], [ca.jacobian(c, nlp.w)])(w, y))
    state = EvaluatorState(y=y, w=np.zeros_like(w))
    blocks = constraint_blocks(c, nlp.w, nlp.y, 64)
    assert sorted(np.concatenate([b.rows for b in blocks]).tolist()) == list(range(c.shape[0]))
    assert max(b.support.size for b in blocks) < nlp.w.shape[0] // 4  # local supports
    rng = np.random.default_rng(1)
    for block in blocks:
        seed = rng.standard_normal((block.support.size, 3))
        out = block_evaluator(block, state)(InitializeAutoDiff(w[block.support], seed))
        np.testing.assert_allclose(ExtractValue(out).ravel(), value[block.rows], atol=1e-12)
        np.testing.assert_allclose(ExtractGradient(out),
                                   jacobian[np.ix_(block.rows, block.support)] @ seed,
                                   atol=1e-10)
        plain = block_evaluator(block, state)(w[block.support])
        np.testing.assert_allclose(plain, value[block.rows], atol=1e-12)
    np.testing.assert_array_equal(state.w, w)  # every entry of w is in some block
    objective = nlp.objective + ca.sumsqr(nlp.w[1:5]) * nlp.y[0]  # a nonlinear cost
    support = np.arange(5)
    cost = make_block("cost", objective, nlp.w, nlp.y, np.zeros(1, dtype=int), support, scalar=True)
    out = block_evaluator(cost, state)(InitializeAutoDiff(w[support]))
    gradient = np.asarray(ca.Function("g", [nlp.w, nlp.y], [ca.gradient(objective, nlp.w)])(
        w, y)).ravel()
    assert out.value() == pytest.approx(w[0] + y[0] * np.sum(w[1:5] ** 2))
    np.testing.assert_allclose(out.derivatives(), gradient[support], atol=1e-12)


# ---- statuses --------------------------------------------------------------------------------
@pytest.mark.parametrize(("info", "status"), [
    (1, "converged"), (3, "converged"), (2, "error"), (5, "infeasible"),
    (11, "infeasible"), (13, "infeasible"), (16, "infeasible"), (21, "diverged"),
    (22, "diverged"), (31, "max_iter"), (32, "max_iter"), (33, "error"), (34, "time_limit"),
    (41, "error"), (42, "error"), (52, "error"), (61, "error"), (63, "error"), (71, "error"),
    (84, "error"), (91, "error"), (142, "error"), (999, "error"),
])
def test_info_codes_map_to_the_taxonomy(info, status):
    assert status_of(info) == status
    assert message_of(info).startswith(f"SNOPT INFO {info}: ")


@needs_pydrake
def test_an_infeasible_end_is_solved_again_in_the_other_transcription():
    """on_infeasible: a solve SNOPT ends infeasible starts again from the same start in the
    other transcription (built on first need), and says so; 'stop' does not. An instance with
    no feasible point (the first obstacle over the start) ends infeasible in both."""
    problem = registry.create_problem("tabletop", {"horizon": 20})
    y, x0 = seeded_instance(problem, 0)
    y[[0, 1, 8]] = [5.0, 5.0, 1.0]  # obstacle 1 at the start (5, 5), radius 1
    stop = SnoptRefiner({"on_infeasible": "stop"}).refine(problem, y, x0)
    refiner = SnoptRefiner()
    again = refiner.refine(problem, y, x0)
    assert stop.status == again.status == "infeasible", (stop.message, again.message)
    assert "other transcription" not in stop.message
    assert "solved again in the other transcription after multiple shooting ended with " \
        "SNOPT INFO 1" in again.message, again.message
    assert again.iterations > stop.iterations and again.solve_time_s > stop.solve_time_s
    built = refiner._prepared[id(problem)][1]
    assert built.fallback.nlp.lifted is False and built.nlp.lifted is True
    # started where the first transcription fails to reach a feasible point, the second may
    # converge (it does on the development machine); either way its result is the solve's
    y, x0 = seeded_instance(problem, 37)
    first = SnoptRefiner({"on_infeasible": "stop"}).refine(problem, y, x0)
    both = refiner.refine(problem, y, x0)
    if first.status == "infeasible":
        assert "other transcription" in both.message
    else:  # another CPU's path: no second solve
        assert both.message == first.message and both.status == first.status


@needs_pydrake
def test_major_iteration_limit_gives_max_iter(problems):
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, CONVERGING_SEEDS["tabletop"])
    result = SnoptRefiner({"max_iter": 1}).refine(problem, y, x0)
    assert result.status == "max_iter" and not result.success
    assert "INFO 32" in result.message  # major iteration limit reached
    assert result.iterations == 1


@needs_pydrake
def test_wall_time_limit_gives_time_limit(problems):
    problem = problems["twocar"]
    limit = 0.05
    y, x0 = seeded_instance(problem, 0)
    full = SnoptRefiner({"max_iter": 100_000}).refine(problem, y, x0)
    refiner = SnoptRefiner({"time_limit_s": limit, "max_iter": 100_000})
    refiner.prepare(problem)
    result = refiner.refine(problem, y, x0)
    assert result.status == "time_limit" and not result.success, result.message
    assert result.solve_time_s >= limit  # no upper bound: a loaded machine stretches it
    assert result.iterations < full.iterations
    assert result.x.shape == (problem.n,) and np.all(np.isfinite(result.x))


@needs_pydrake
def test_snopt_own_time_limit_maps_to_time_limit(problems):
    """SNOPT's own (CPU-time) limit, INFO 34, set below the wall-time limit."""
    problem = problems["twocar"]
    refiner = SnoptRefiner({"time_limit_s": 60.0, "max_iter": 100_000,
                            "options": {"Time limit": 0.05}})
    y, x0 = seeded_instance(problem, 0)
    result = refiner.refine(problem, y, x0)
    assert result.status == "time_limit", result.message
    assert "INFO 34" in result.message


@needs_pydrake
def test_the_minor_iteration_budget(problems):
    """SNOPT's total of minor iterations: a set limit is max_iter; the default budget stands in
    for the wall clock inside SNOPT, so reaching it is time_limit."""
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, CONVERGING_SEEDS["tabletop"])
    capped = SnoptRefiner({"total_minor_iter": 50, "time_limit_s": 60.0}).refine(problem, y, x0)
    assert capped.status == "max_iter" and "INFO 31" in capped.message, capped.message
    refiner = SnoptRefiner({"time_limit_s": 30.0})
    refiner.prepare(problem)
    built = refiner._prepared[id(problem)][1]
    built.minor_rate = 1.0  # as if minor iterations were slow: the floor of 1000 applies
    budgeted = refiner.refine(problem, y, x0)
    assert budgeted.status == "time_limit", budgeted.message
    assert "INFO 31" in budgeted.message and "budget of 1000 minor" in budgeted.message
    assert built.minor_rate > 1.0  # it learnt the real rate


@needs_pydrake
def test_a_quick_solve_does_not_shrink_the_minor_iteration_budget(problems):
    """A solve from a near-solution spends its time in the callbacks, not in SNOPT's minor
    iterations; the budget is not learnt from it (it was, and then cut a two-car solve from a
    uniform start at 2.4 s of its 10 s)."""
    problem = problems["twocar"]
    y, x0 = seeded_instance(problem, CONVERGING_SEEDS["twocar"])
    solution = registry.plugin_class("refiner", "ipopt")().refine(problem, y, x0)
    refiner = SnoptRefiner({"time_limit_s": 10.0})
    again = refiner.refine(problem, y, solution.x)
    assert again.success and again.solve_time_s > 0.05  # long enough to have been learnt from
    built = refiner._prepared[id(problem)][1]
    assert built.minor_rate is None
    assert refiner._minor_budget(built, 10.0) == 2 * 5_000 * 10


@needs_pydrake
def test_ctrl_c_in_a_callback_is_not_swallowed(problems, monkeypatch):
    """Ctrl-C (a real SIGINT to this process, sent from inside the evaluators at their 1st,
    10th and 200th call of a solve of seconds: where a Ctrl-C lands while SNOPT runs)
    reaches Python's handler inside an evaluator; pydrake may re-raise it as a RuntimeError
    or return as if nothing happened, and the refiner raises KeyboardInterrupt either way.
    The moment is counted, not timed, so the test is the same on any machine (a timer at
    0.2-0.5 s, as before, once did not raise on a loaded machine)."""
    import os
    import signal

    from refiners.snopt import evaluators

    problem = problems["twocar"]
    refiner = SnoptRefiner({"time_limit_s": 60.0})
    refiner.prepare(problem)
    y, x0 = seeded_instance(problem, 0)  # a solve of seconds
    clock = evaluators.time.perf_counter

    class Clock:  # the evaluators read the clock once per call (their deadline)
        calls, at = 0, 0

        @classmethod
        def perf_counter(cls) -> float:
            cls.calls += 1
            if cls.calls == cls.at:
                os.kill(os.getpid(), signal.SIGINT)
            return clock()

    monkeypatch.setattr(evaluators, "time", Clock)
    # Python's own SIGINT handler, as a terminal's bench has: a process started in the
    # background by a non-interactive shell (a CI job, `cmd &`) inherits SIGINT ignored, and
    # the SIGINT never arrives (what made the timed version fail now and then)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        for at in (1, 10, 200):
            Clock.calls, Clock.at = 0, at
            with pytest.raises(KeyboardInterrupt):
                refiner.refine(problem, y, x0)
            assert Clock.calls >= at
    finally:
        signal.signal(signal.SIGINT, previous)
    Clock.at = -1
    assert refiner.refine(problem, *seeded_instance(problem, 1)).success  # still usable


@needs_pydrake
def test_a_bad_snopt_option_is_an_error_not_a_crash(problems):
    problem = problems["tabletop"]
    y, x0 = seeded_instance(problem, 0)
    result = SnoptRefiner({"options": {"Not an option": 3}}).refine(problem, y, x0)
    assert result.status == "error" and not result.success
    assert "Not an option" in result.message


def test_settings_are_validated():
    from bench.errors import ConfigError

    with pytest.raises(ConfigError, match="transcription"):
        SnoptRefiner({"transcription": "collocation"})
    with pytest.raises(ConfigError, match="major_optimality_tol"):
        SnoptRefiner({"major_optimality_tol": -1.0})
    described = SnoptRefiner().describe()
    assert described["name"] == "snopt" and described["skip"] == SKIP_REASON
    assert all(field["description"] for field in described["settings"].values())


def test_settings_map_to_snopt_options():
    options = SnoptRefiner({"max_iter": 77, "time_limit_s": 3.0, "major_optimality_tol": 1e-7,
                            "options": {"Scale option": 1}}).snopt_options()
    assert options["Major iterations limit"] == 77 and options["Time limit"] == 3.0
    assert options["Major optimality tolerance"] == 1e-7 and options["Scale option"] == 1
    assert options["Timing level"] > 0  # SNOPT checks its time limit only with timers on
    assert options["Elastic weight"] == 100.0
    # 'auto' Hessian: full memory for the problem's own (dense) x, SNOPT's choice when lifted
    assert "Hessian full memory" not in options and "Hessian limited memory" not in options
    assert SnoptRefiner().snopt_options(lifted=False)["Hessian full memory"] == 1
    assert "Hessian full memory" not in SnoptRefiner(
        {"hessian": "limited-memory"}).snopt_options(lifted=False)


# ---- without pydrake -------------------------------------------------------------------------
# sys.modules["pydrake"] = None makes `import pydrake` raise ModuleNotFoundError and
# importlib.util.find_spec("pydrake") return None, exactly as when it is not installed.
_HIDE_PYDRAKE = "import sys; sys.modules['pydrake'] = None\n"


def _run_without_pydrake(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _HIDE_PYDRAKE + textwrap.dedent(code)],
                          capture_output=True, text=True, cwd=REPO, timeout=120, check=False)


def _bench_without_pydrake(*args: str) -> subprocess.CompletedProcess[str]:
    return _run_without_pydrake(
        f"import runpy; sys.argv = ['bench', *{list(args)!r}]\n"
        "runpy.run_module('bench', run_name='__main__')\n")


def test_without_pydrake_the_module_imports_and_skip_says_why():
    result = _run_without_pydrake("""
        import json
        from bench.errors import ConfigError
        from bench.registry import create_problem, plugin_class
        cls = plugin_class("refiner", "snopt")
        out = {"skip": cls.skip(), "pydrake_imported": "pydrake" in sys.modules
               and sys.modules["pydrake"] is not None}
        try:
            cls().prepare(create_problem("tabletop"))
        except ConfigError as err:
            out["build_error"] = str(err)
        print(json.dumps(out))
    """)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["skip"] == NOT_INSTALLED
    assert "pip install -e '.[snopt]'" in out["skip"] and "pydrake" in out["skip"]
    assert not out["pydrake_imported"]
    assert NOT_INSTALLED in out["build_error"]


def test_without_pydrake_describe_refiner_shows_the_reason():
    result = _bench_without_pydrake("describe-refiner", "snopt", "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["skip"] == NOT_INSTALLED


def _listed_snopt() -> dict:
    result = _bench_without_pydrake("list", "--kind", "refiner", "--json")
    assert result.returncode == 0, result.stderr
    (entry,) = [r for r in json.loads(result.stdout)["refiner"] if r["name"] == "snopt"]
    assert entry["target"] == "refiners.snopt:SnoptRefiner"
    return entry


def test_without_pydrake_bench_list_says_not_installed():
    """The module imports without pydrake, so the registry learns it from skip()."""
    entry = _listed_snopt()
    assert entry["status"] == "not installed"
    assert entry["reason"] == f"refiner 'snopt' is not installed: {NOT_INSTALLED}"
    assert entry["description"]


@needs_pydrake
def test_an_interrupt_an_evaluator_saw_is_raised_even_if_snopt_returned():
    """A callback's KeyboardInterrupt can end SNOPT's solve as a status rather than an
    exception; the refiner raises it anyway (found as a rare failure of the Ctrl-C test)."""
    from refiners.snopt.evaluators import reraise_interrupt

    reraise_interrupt(None)
    reraise_interrupt(ValueError("an evaluator's own failure stays a row"))
    wrapped = SystemError("in a C extension")
    wrapped.__cause__ = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        reraise_interrupt(wrapped)
