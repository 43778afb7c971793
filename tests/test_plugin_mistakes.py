"""A problem plugin's mistakes are told in the plugin's words (issue 41): each faulty problem of
tests/plugins (trajbench_faults.problems) makes one mistake an outside author made, and every
command that meets it says so in one line that names the problem, the method and the mismatch,
with exit code 2; ``bench check`` reports it once and skips what depends on it; non-finite
parameters are the sampler's fault, caught once per instance, in the rows, out of the tables."""

from __future__ import annotations

import json
import math

import pyarrow.parquet as pq
import pytest

from tests.conftest import run_bench
from tests.test_bad_input import one_line_error, succeeded

MISTAKES = [
    ("fault_short_dynamics", "dynamics returned 3 components; state_names has 4"),
    ("fault_short_start", "initial_state returned 3 components; state_names has 4"),
    ("fault_raising_dynamics", "dynamics raised IndexError: list index out of range"),
    ("fault_extra_path",
     "path_inequalities returned 2 items; path_constraint_info() declares 1"),
    ("fault_short_terminal",
     "terminal_equalities returned 1 item; terminal_equality_info() declares 2"),
    ("fault_vector_cost", "running_cost returned a list of 2 items; a cost is one number"),
]


@pytest.mark.parametrize(("name", "words"), MISTAKES, ids=[m[0] for m in MISTAKES])
def test_a_problem_plugins_mistake_is_one_line_in_its_words(faults, name, words):
    line = one_line_error(run_bench("solve", "--problem", name, env=faults))
    assert line.startswith(f"bench: error: problem '{name}': {words}"), line


def test_the_mistake_is_the_same_line_in_every_command(faults, tmp_path):
    """data, run, sample and a command with --set (the registry's check of the settings ran
    the plugin and printed a traceback, exit 1) say what solve says; nothing is left behind."""
    name, words = MISTAKES[0]
    for args in (("solve", "--problem", name, "--set", "horizon=5"),
                 ("data", "--problem", name, "--problems", "2", "--starts", "1", "--workers",
                  "1", "--out", str(tmp_path / "ds")),
                 ("run", "--problem", name, "--set", "horizon=5", "--problems", "1",
                  "--per-problem", "1", "--generator", "uniform", "--workers", "1",
                  "--no-plots", "--out", str(tmp_path / "runs")),
                 ("sample", "--problem", name, "--generator", "uniform")):
        line = one_line_error(run_bench(*args, env=faults))
        assert f"problem '{name}': {words}" in line, (args[0], line)
    assert not (tmp_path / "ds").exists()
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_bench_traceback_shows_the_plugins_own_frame(faults):
    result = run_bench("solve", "--problem", "fault_raising_dynamics", env={
        **faults, "BENCH_TRACEBACK": "1"})
    assert result.returncode == 2
    assert "trajbench_faults/problems.py" in result.stderr and "in dynamics" in result.stderr


def _check(faults, name: str) -> dict:
    result = run_bench("check", name, "--json", env=faults)
    assert result.returncode == 1, (result.stdout, result.stderr)
    (report,) = json.loads(result.stdout)
    return {r["check"]: r for r in report["results"]}


def test_bench_check_reports_a_mistake_once_and_skips_what_depends_on_it(faults):
    results = _check(faults, "fault_short_dynamics")
    bad = {name: r for name, r in results.items() if r["outcome"] in ("failed", "error")}
    assert list(bad) == ["dimensions"], bad
    assert "dynamics returned 3 components; state_names has 4" in bad["dimensions"]["message"]
    skipped = {name for name, r in results.items()
               if r["message"] == "not run: check 'dimensions' failed"}
    assert {"casadi_matches_torch", "gradient", "rollout", "plot"} <= skipped
    assert results["registered"]["outcome"] == "passed"  # what does not build on it runs
    # describe meets the same error (it shows the dynamics): reported once, not twice
    assert results["describe"] == {**results["describe"], "outcome": "skipped",
                                   "message": "stopped by the error check 'dimensions' reported"}


def test_bench_check_finds_a_sampler_that_draws_nan_now_and_then(faults):
    """About 5% of rows NaN: 12 rows of one seed often missed it; 1,024 rows of four seeds
    find it and name the column and the row."""
    results = _check(faults, "fault_nan_sampler")
    message = results["sampler"]["message"]
    assert results["sampler"]["outcome"] == "failed"
    assert "y[1] (goal_y) = nan at row" in message and "of seed 7" in message, message
    assert results["rollout"]["message"] == "not run: check 'sampler' failed"
    assert [n for n, r in results.items() if r["outcome"] in ("failed", "error")] == ["sampler"]
    wide = _check(faults, "fault_wide_sampler")["sampler"]["message"]
    assert "has shape (256, 3); param_space() declares k = 2" in wide


def test_a_sound_problem_plugin_conforms_through_the_checked_methods(faults):
    result = run_bench("check", "fault_rover", "--json", env=faults)
    assert result.returncode == 0, result.stdout
    (report,) = json.loads(result.stdout)
    assert report["ok"] and report["counts"]["passed"] >= 13


def _nan_rows(rows: list[dict]) -> list[dict]:
    return [r for r in rows if any(math.isnan(v) for v in r["y"])]


def test_non_finite_parameters_are_the_samplers_in_data_and_run(faults, tmp_path):
    """Caught once per instance: no solve, an error row that says why, one warning naming the
    sampler; in a run no generator is asked for them and no table counts them."""
    from pathlib import Path

    from bench.dataset import read_rows

    out = tmp_path / "ds"
    stderr = succeeded(run_bench("data", "--problem", "fault_nan_sampler", "--problems", "40",
                                 "--starts", "2", "--workers", "1", "--out", str(out),
                                 env=faults))
    rows = read_rows(Path(out)).to_pylist()
    bad = _nan_rows(rows)
    assert bad and all(r["status"] == "error" and r["iterations"] == 0 for r in bad)
    assert all(r["message"].startswith("non-finite parameters: the sample_params of problem "
                                       "'fault_nan_sampler' drew y[1] (goal_y) = nan")
               for r in bad)
    instances = sorted({r["problem_index"] for r in bad})
    assert stderr.count("drew non-finite parameters") == 1, stderr
    assert f"for {len(instances)} of 40 instances" in stderr, stderr

    stderr = succeeded(run_bench("run", "--problem", "fault_nan_sampler", "--problems", "40",
                                 "--per-problem", "1", "--generator", "uniform", "--workers",
                                 "1", "--no-plots", "--out", str(tmp_path), "--run-id", "r",
                                 env=faults))
    assert stderr.count("drew non-finite parameters") == 1, stderr
    assert "failed on" not in stderr  # no generator is blamed
    rows = pq.read_table(tmp_path / "r" / "results.parquet").to_pylist()
    bad = _nan_rows(rows)
    assert bad and all(r["message"].startswith("non-finite parameters") for r in bad)
    assert all(r["sample_time_s"] == 0.0 for r in bad)
    tables = (tmp_path / "r" / "tables.md").read_text()
    table1 = tables.split("### Table 1:")[1].split("###")[0]
    (uniform,) = [line for line in table1.splitlines() if "| uniform |" in line]
    samples, non_finite = uniform.split("|")[3], uniform.split("|")[9]
    assert int(samples) == 40 - len({r["instance"] for r in bad}), uniform
    assert int(non_finite) == 0, uniform


def test_a_sampler_of_the_wrong_width_is_one_line_before_any_folder(faults, tmp_path):
    name = "fault_wide_sampler"
    words = (f"problem '{name}': sample_params(rng, 1) returned shape (1, 3); param_space() "
             "declares k = 2, so (1, 2) was expected")
    for args in (("solve", "--problem", name),
                 ("data", "--problem", name, "--problems", "2", "--starts", "1", "--workers",
                  "1", "--out", str(tmp_path / "ds")),
                 ("run", "--problem", name, "--problems", "1", "--per-problem", "1",
                  "--generator", "uniform", "--workers", "1", "--no-plots", "--out",
                  str(tmp_path / "runs"))):
        line = one_line_error(run_bench(*args, env=faults))
        assert line == f"bench: error: {words}", (args[0], line)
    assert not (tmp_path / "ds").exists() and not (tmp_path / "runs").exists()
