"""The real `bench` CLI in a subprocess: listing, describing, and one-line user errors."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from tests.conftest import run_bench, write_dist_info


def _one_line_error(result) -> str:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def test_list_shows_the_builtin_problems():
    result = run_bench("list", "--json")
    assert result.returncode == 0, result.stderr
    listing = json.loads(result.stdout)
    problems = {p["name"]: p for p in listing["problem"]}
    for name in ("tabletop", "twocar"):
        assert problems[name]["status"] == "ok"
        assert problems[name]["distribution"] == "trajbench"
        assert problems[name]["description"]
    assert set(listing) == {"problem", "generator", "refiner"}
    table = run_bench("list")
    assert table.returncode == 0 and "tabletop" in table.stdout and "twocar" in table.stdout


def test_describe_twocar_json():
    result = run_bench("describe", "twocar", "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["name"] == "twocar" and info["n"] == 161 and info["k"] == 6
    assert info["horizon"] == 40 and "RK4" in info["integrator"]
    assert info["bounds"]["t"] == [1.0, 20.0] and info["bounds"]["omega2"] == [-1.0, 1.0]
    assert [b["name"] for b in info["x_layout"]] == ["t", "u"]
    assert info["x_layout"][1]["components"] == ["a1", "omega1", "a2", "omega2"]
    assert info["constraints"]["n_ineq"] == 9 * 41 + 2 and info["constraints"]["n_eq"] == 0
    assert info["settings"]["horizon"] == 40


def test_describe_human_readable_and_settings_override():
    result = run_bench("describe", "tabletop", "--set", "horizon=20")
    assert result.returncode == 0, result.stderr
    assert "n = 41" in result.stdout and "obstacle 4" in result.stdout


def test_unknown_problem_is_one_line_with_suggestion():
    line = _one_line_error(run_bench("describe", "twocr"))
    assert "unknown problem 'twocr'" in line and "did you mean 'twocar'" in line
    assert "tabletop" in line


def test_invalid_setting_is_one_line():
    line = _one_line_error(run_bench("describe", "twocar", "--set", "horizon=-3"))
    assert "horizon" in line
    line = _one_line_error(run_bench("describe", "twocar", "--set", "no_such_setting=1"))
    assert "no_such_setting" in line
    line = _one_line_error(run_bench("describe", "twocar", "--set", "t_min=30"))
    assert "t_min" in line


def test_usage_error_is_one_line():
    line = _one_line_error(run_bench("list", "--kind", "solver"))
    assert "invalid choice" in line
    _one_line_error(run_bench("no-such-command"))


def test_broken_plugins_are_listed_without_breaking_others(tmp_path):
    """A distribution whose plugins fail to import shows them as broken / not installed."""
    write_dist_info(tmp_path, "fake-plugins", "0.1", {"bench.problems": {
        "exploding": "fake_exploding:Problem", "needs_missing": "fake_missing_dep:Problem",
        "not_a_problem": "fake_not_a_problem:Thing", "twocar": "fake_not_a_problem:Thing"}})
    (tmp_path / "fake_exploding.py").write_text("raise RuntimeError('boom at import')\n")
    (tmp_path / "fake_missing_dep.py").write_text("import no_such_module_anywhere\n")
    (tmp_path / "fake_not_a_problem.py").write_text("class Thing:\n    pass\n")
    env = {"PYTHONPATH": str(tmp_path)}
    result = run_bench("list", "--json", env=env)
    assert result.returncode == 0, result.stderr
    problems = {p["name"]: p for p in json.loads(result.stdout)["problem"] if p["status"] != "ok"
                or p["distribution"] == "trajbench"}
    assert problems["exploding"]["status"] == "broken"
    assert "boom at import" in problems["exploding"]["reason"]
    assert problems["needs_missing"]["status"] == "not installed"
    assert "no_such_module_anywhere" in problems["needs_missing"]["reason"]
    assert problems["not_a_problem"]["status"] == "broken"
    assert problems["exploding"]["distribution"] == "fake-plugins"
    assert problems["tabletop"]["status"] == "ok"
    # a second distribution claiming a taken name is listed as broken (which one is first
    # depends on sys.path order, as for imports)
    twocars = [p for p in json.loads(result.stdout)["problem"] if p["name"] == "twocar"]
    assert len(twocars) == 2 and "broken" in {p["status"] for p in twocars}
    assert any("is already registered by" in p["reason"] for p in twocars)
    # using a broken plugin is a one-line error, not a traceback
    line = _one_line_error(run_bench("describe", "exploding", env=env))
    assert "broken" in line and "boom at import" in line


def test_a_progress_bar_in_a_log_file_prints_plain_lines():
    """rich shows a progress bar only when it stops where stderr is not a terminal: a
    nohup'ed two-hour run left its log silent. There it now prints a plain line per task at
    most every log_every_s seconds (60 by default), and the bar once at the end as before."""
    import io

    from rich.console import Console

    from bench.cli import render

    stream = io.StringIO()
    console = Console(file=stream, force_terminal=False, soft_wrap=True)
    bar = render.progress_bar(console, "solving", "rate", log_every_s=0.0)
    task = bar.add_task("solve", total=8, rate="")
    bar.start()
    for done in (2, 4):
        bar.update(task, completed=done, rate=f"{done} solves/s")
    render.stop_bar(bar)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("solving: 2/8 (25%), 2 solves/s, 0:00:00 elapsed, ETA ")
    assert lines[1].startswith("solving: 4/8 (50%), 4 solves/s, 0:00:00 elapsed, ETA ")
    assert len(lines) == 3 and "4/8" in lines[2]  # the bar itself, as rich prints it at stop
    quiet = io.StringIO()
    bar = render.progress_bar(Console(file=quiet, force_terminal=False), "solving")
    task = bar.add_task("solve", total=8)
    bar.start()
    bar.update(task, completed=2)
    render.stop_bar(bar)
    assert len(quiet.getvalue().splitlines()) == 1  # under a minute: the final bar alone
    terminal = render.progress_bar(Console(file=io.StringIO(), force_terminal=True), "x")
    assert type(terminal).__name__ == "Progress"


def test_listing_and_a_run_without_a_model_import_no_torch(tmp_path):
    """torch costs ~2 s of every process that imports it: ``bench list`` took 5 s, a run of
    uniform starts 9 s at 9 solves. Listing plugins, scoring through CasADi (V, V per family)
    and recording the machine need none of it; a model imports it where it is used."""
    script = textwrap.dedent("""
        import sys
        from bench.cli.main import main
        for argv in (["list"], ["run", "--problem", "tabletop", "--set", "horizon=10",
                                "--generator", "uniform", "--problems", "2",
                                "--per-problem", "2", "--workers", "1", "--no-plots",
                                "--out", sys.argv[1], "--run-id", "r"]):
            sys.argv = ["bench", *argv]
            try:
                main()
            except SystemExit as done:
                assert not done.code, done.code
            assert "torch" not in sys.modules, argv
    """)
    result = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True,
                            text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "r" / "results.parquet").exists()


def test_v_per_family_through_casadi_is_torchs():
    import numpy as np

    from bench.registry import create_problem

    problem = create_problem("twocar")
    rng = np.random.default_rng(3)
    y = problem.sample_params(rng, 6)
    x = rng.uniform(*problem.bounds(), size=(6, problem.n))
    x[2, 0] = np.nan
    by_torch = problem.violation_by_family(x, y)
    problem.symbolic()  # now the CasADi graph is built, and used
    by_casadi = problem.violation_by_family(x, y)
    assert by_torch.keys() == by_casadi.keys()
    for family in by_torch:
        np.testing.assert_allclose(by_casadi[family], by_torch[family], rtol=1e-9, atol=1e-12)
        assert by_casadi[family][2] == np.inf
    np.testing.assert_allclose(sum(by_casadi.values()), problem.violation(x, y), rtol=1e-9)
