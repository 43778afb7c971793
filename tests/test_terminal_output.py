"""Output that fits a terminal (issue 40): ``bench run``'s compact tables where the terminal is
narrower than a table, and strict JSON from every ``--json``."""

from __future__ import annotations

import json
import math
import os
import tomllib

import numpy as np
import pytest

from bench.cli import render, run_tables
from bench.reporting import table_text
from bench.reporting.table_text import COMPACT_COLUMNS, TABLE2_HEADER
from tests.conftest import REPO, run_bench, write_dist_info

TINY_RUN = ("run", "--problem", "twocar", "--generator", "constrained", "--problems", "2",
            "--per-problem", "2", "--workers", "1", "--no-plots")


def strict(text: str) -> object:
    """``text`` as JSON, refusing NaN and infinities as any parser but Python's does."""
    def refuse(constant: str) -> None:
        raise AssertionError(f"not strict JSON: bare {constant}")

    return json.loads(text, parse_constant=refuse)


def no_colours(env: dict[str, str] | None = None) -> dict[str, str]:
    return {"NO_COLOR": "1", **(env or {})}


# ---- bench run's tables ------------------------------------------------------------------------
LONG = "ddpm[a-long-variant-label]"  # a variant's name, kept whole


def sample_tables() -> list[table_text.Table]:
    """A run's six tables as `bench run` prints them: the real titles and headers, cells as
    wide as real ones, one generator named as a long variant."""
    tol = 1e-3
    t2c = table_text.table2c([
        {"generator": "constrained", "refiner": "ipopt", "attempts": 100, "failed": 0,
         "by_status": {}},
        {"generator": LONG, "refiner": "ipopt[lbfgs]", "attempts": 100, "failed": 12,
         "by_status": {"max_iter": 7, "infeasible": 4, "converged": 1}}], tol)
    return [
        (table_text.TABLE1_TITLE.format(tol=tol), table_text.TABLE1_HEADER, [
            ["1", "constrained", "100", "0.00 +- 0.00", "0.00", "950.0", "[880.0, 1000.0]", "-",
             "0", "155.62"],
            ["2", LONG, "100", "12.31 +- 40.20", "0.85", "120.0", "[60.0, 190.0]",
             "118.0 +- 12.4", "3", "3.10"]]),
        (table_text.TABLE1B_TITLE.format(tol=tol), ["generator", "obstacles", "car-car",
                                                    "speed", "goal"], [
            ["constrained", "0.00 (100.0%)", "0.00 (100.0%)", "0.00 (97.0%)", "0.00 (98.0%)"],
            [LONG, "3.12 (41.0%)", "0.20 (88.0%)", "0.01 (97.0%)", "9.04 (12.0%)"]]),
        (table_text.TABLE2_TITLE.format(tol=tol, shift=0.01), TABLE2_HEADER, [
            ["1", "constrained", "ipopt", "100", "100.0", "[100.0, 100.0]", "-",
             "0.095 +- 0.049", "0.061", "0.082", "17", "0.233", "1.00 (0.086)", "1.00 (0.247)"],
            ["2", LONG, "ipopt[lbfgs]", "100", "88.0", "[79.0, 95.0]", "87.5 +- 3.1",
             "1.204 +- 2.951", "0.310", "0.507", "112", "0.612", "9.87 (0.849)",
             "3.82 (0.943)"]]),
        (table_text.TABLE2B_TITLE, table_text.table2b_header(tol), [
            ["constrained", "ipopt", "100.0 (95)", "100.0 (5)", "-", "-", "-", "-"],
            [LONG, "ipopt[lbfgs]", "100.0 (12)", "97.0 (33)", "90.0 (20)", "80.0 (25)",
             "50.0 (8)", "0.0 (2)"]]),
        t2c,
        (table_text.TABLE3_TITLE, table_text.TABLE3_HEADER, [
            ["constrained", "ipopt", "100.0", "0.000", "0.000", "100.0", "0.000", "0.000",
             "100.0", "1.00"],
            [LONG, "ipopt[lbfgs]", "97.0", "1.250", "6.731", "100.0", "0.412", "4.217", "61.0",
             "2.30"]]),
        (table_text.TABLE3B_TITLE.format(baseline="uniform"),
         ["generator", "refiner", "K = 1", "K = 2", "K = 5", "K = 10", "reaches uniform at"], [
            ["constrained", "ipopt", "100.0 / 0.00 / 0.233", "100.0 / 0.00 / 0.301",
             "100.0 / 0.00 / 0.455", "100.0 / 0.00 / 0.702", "K = 1"],
            [LONG, "ipopt[lbfgs]", "97.0 / 6.73 / 0.612", "99.0 / 3.10 / 1.402",
             "100.0 / 1.02 / 3.310", "100.0 / 0.41 / 6.502", "not within K = 10"]]),
    ]


def test_run_at_120_columns_shows_the_deciding_columns_then_where_the_rest_are(tmp_path):
    """The main job's shape (twocar, the shipped constrained model, IPOPT) at a small size,
    through the real CLI as in a 120-column terminal; then --wide reprints every column."""
    result = run_bench(*TINY_RUN, "--out", str(tmp_path), "--run-id", "r",
                       env=no_colours({"COLUMNS": "120"}), timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    run_dir, lines = tmp_path / "r", result.stdout.splitlines()
    assert max(map(len, lines[:-3])) <= 120, max(lines[:-3], key=len)
    assert "…" not in result.stdout  # no cell cut off
    assert "(9 of its 14 columns)" in result.stdout and "(6 of its 10 columns)" in result.stdout
    assert "success across model seeds" not in result.stdout  # a column left out
    # Table 2's row whole on one line: rank, names, success, its CI, the times
    [row] = [line for line in lines if line.startswith("│ 1 ") and "ipopt" in line]
    cells = [c.strip() for c in row.strip("│").split("│")]
    assert cells[:3] == ["1", "constrained", "ipopt"] and len(cells) == 9
    assert cells[4].startswith("[") and cells[4].endswith("]")
    # the last two lines say where every column is (the run folder named in each: a
    # default one, results/<time>-<problem>, keeps them within 120 columns too)
    assert str(run_dir / "tables.md") in lines[-3]
    assert "left out to fit 120" in lines[-2] and f"bench report {run_dir}" in lines[-2]
    assert f"bench run --resume {run_dir} --wide" in lines[-1]
    assert all(len(line.replace(str(run_dir), "results/20261223-135550-twocar")) <= 120
               for line in lines[-3:])
    # the run's answer, wrapped to the terminal, and first in tables.md
    assert "Which warm start for twocar: " in result.stdout
    # tables.md keeps every column
    assert "| " + " | ".join(TABLE2_HEADER) + " |" in (run_dir / "tables.md").read_text()
    assert (run_dir / "tables.md").read_text().startswith("**Which warm start for twocar:** `")

    wide = run_bench("run", "--resume", str(run_dir), "--no-plots", "--wide",
                     env=no_colours({"COLUMNS": "80"}))
    assert wide.returncode == 0, wide.stdout + wide.stderr
    assert "of its" not in wide.stdout and "…" not in wide.stdout
    header = next(line for line in wide.stdout.splitlines() if "success across" in line)
    assert all(f" {name} " in header for name in TABLE2_HEADER)  # one line, nothing wrapped
    assert wide.stdout.splitlines()[-1] == (f"rows: {run_dir / 'results.parquet'}; "
                                            f"tables: {run_dir / 'tables.md'}")


def test_a_pipe_without_columns_gets_every_column_on_long_lines(monkeypatch, capsys):
    """A log file is read in a pager or an editor: every column, however long the lines."""
    monkeypatch.delenv("COLUMNS", raising=False)  # pytest-xdist's workers set it to 80
    assert run_tables.tables_width() is None  # capsys: stdout is not a terminal
    assert run_tables.print_tables(sample_tables()) is None
    shown = capsys.readouterr().out
    assert "of its" not in shown and "…" not in shown
    header = next(line for line in shown.splitlines() if "success across" in line)
    assert all(f" {name} " in header for name in TABLE2_HEADER)
    title = table_text.TABLE2_TITLE.format(tol=1e-3, shift=0.01)
    assert title in shown.splitlines()  # titles one line too


@pytest.mark.parametrize("columns", [120, 100, 80])
def test_narrow_terminals_drop_columns_rather_than_fold_cells(monkeypatch, capsys, columns):
    monkeypatch.setenv("COLUMNS", str(columns))
    assert run_tables.print_tables(sample_tables()) == columns
    shown = capsys.readouterr().out
    assert max(map(len, shown.splitlines())) <= columns and "…" not in shown
    rows = [line for line in shown.splitlines() if line.startswith("│")]
    # every body row one line, no cell folded onto a second: each names its generator
    assert len(rows) == 14 and all("constrained" in r or LONG in r for r in rows), rows
    # the most deciding columns stay however narrow: the names and the success
    assert sum("100.0" in r and "88.0" not in r for r in rows) >= 1
    assert run_tables.print_tables(sample_tables(), wide=True) is None
    assert "success across model seeds (mean +- 95% t)" in capsys.readouterr().out


def test_a_very_narrow_terminal_folds_cells_but_cuts_none(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "40")
    run_tables.print_tables(sample_tables())
    shown = capsys.readouterr().out
    assert max(map(len, shown.splitlines())) <= 40 and "…" not in shown


def test_compact_columns_name_real_columns():
    headers = {"Table 1": table_text.TABLE1_HEADER, "Table 2": table_text.TABLE2_HEADER,
               "Table 3": table_text.TABLE3_HEADER}
    for prefix, keep in COMPACT_COLUMNS.items():
        if keep is not None:
            assert set(keep) <= set(headers[prefix]), prefix
    title = table_text.TABLE2_TITLE.format(tol=1e-3, shift=0.01)
    cells = [[str(i) for i in range(len(TABLE2_HEADER))]]
    _, header, row = table_text.compact_table((title, TABLE2_HEADER, cells), 4)
    assert header == ["generator", "refiner", "success %", "time median"]  # table order
    assert row == [["1", "2", "4", "9"]]


# ---- strict JSON ------------------------------------------------------------------------------
def test_print_json_writes_non_finite_numbers_as_null(capsys):
    render.print_json({"a": [1.0, math.nan, (math.inf, -math.inf)],
                       "b": np.array([[1.0, np.nan], [np.inf, 2.0]]), "c": np.float32("nan"),
                       "d": {"e": np.float64("-inf"), "f": np.int64(3), "g": np.bool_(True)},
                       "h": "NaN", "i": None, "j": 0.5}, indent=2)
    assert strict(capsys.readouterr().out) == {
        "a": [1.0, None, [None, None]], "b": [[1.0, None], [None, 2.0]], "c": None,
        "d": {"e": None, "f": 3, "g": True}, "h": "NaN", "i": None, "j": 0.5}


@pytest.fixture(scope="module")
def faults(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """A subprocess environment that sees tests/plugins' fault refiners, as a pip install
    would (see tests/test_bad_input.py)."""
    plugins = REPO / "tests" / "plugins"
    project = tomllib.loads((plugins / "pyproject.toml").read_text())["project"]
    site = tmp_path_factory.mktemp("fault-plugins")
    write_dist_info(site, project["name"], project["version"], project["entry-points"])
    return {"PYTHONPATH": os.pathsep.join([str(plugins / "src"), str(site)])}


def test_a_failed_solve_is_strict_json(faults):
    # fault_nan returns an all-NaN x: the objective is NaN and V infinite
    result = run_bench("solve", "--problem", "tabletop", "--set", "horizon=10", "--init",
                       "uniform", "--refiner", "fault_nan", "--json", env=faults)
    assert result.returncode == 0, result.stderr
    report = strict(result.stdout)
    assert report["status"] == "error" and report["success"] is False
    assert report["objective"] is None and report["violation"] is None
    assert report["x"] == [None] * len(report["x0"])
    # a real solver stopped at its iteration limit
    result = run_bench("solve", "--problem", "tabletop", "--set", "horizon=10", "--init",
                       "uniform", "--refiner-set", "max_iter=1", "--json")
    assert result.returncode == 0, result.stderr
    assert strict(result.stdout)["status"] == "max_iter"


@pytest.mark.parametrize("args", [
    ("list",), ("describe", "twocar"), ("describe-refiner", "ipopt"),
    ("describe-generator", "constrained", "--problem", "twocar"),
    ("check", "none", "--only", "builds"),
    ("sample", "--problem", "tabletop", "--set", "horizon=10", "--generator", "uniform",
     "--problems", "2", "--per-problem", "2"),
], ids=lambda a: a[0])
def test_every_json_option_is_strict(args):
    result = run_bench(*args, "--json")
    assert result.returncode == 0, result.stderr
    strict(result.stdout)


def test_data_info_with_nothing_kept_is_strict_json(tmp_path):
    # the identity refiner keeps no uniform start: every objective statistic is NaN
    made = run_bench("data", "--problem", "tabletop", "--set", "horizon=10", "--problems", "2",
                     "--starts", "2", "--workers", "1", "--refiner", "none", "--out",
                     str(tmp_path / "d"))
    assert made.returncode == 0, made.stderr
    result = run_bench("data", "info", str(tmp_path / "d"), "--json")
    assert result.returncode == 0, result.stderr
    info = strict(result.stdout)
    assert info["kept"] == 0 and info["objective"]["mean"] is None


def test_json_help_says_non_finite_is_null():
    for command in ("solve", "list", "describe", "describe-refiner", "describe-generator",
                    "check", "sample", "data"):
        result = run_bench(command, "--help", env={"COLUMNS": "400"})
        assert render.JSON_NOTE in result.stdout, command
