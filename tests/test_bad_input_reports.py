"""Hostile input to ``bench report`` and ``bench leaderboard`` (issue 42, point 2), through the
real CLI in subprocesses: a manifest's run id names no file outside ``--out`` and no other
run's page, rows that cannot be the run's are one line naming the file, rows that can be told
apart from the run's are dropped with one warning, non-finite numbers are counted as what
they are, and a run folder is only read (:mod:`bench.reporting.run_rows`,
:mod:`bench.reporting.page_names`)."""

from __future__ import annotations

import json
import os
import shutil
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from bench.reporting.report import run_report
from tests.conftest import finished_run, run_bench
from tests.test_bad_input import one_line_error, succeeded
from tests.test_leaderboard_dirty import TINY, record_commit

# with its plots drawn, which a report reuses (one instance figure is all it draws then)
PLOTTED = tuple(a for a in TINY if a != "--no-plots")
REFINED = (*PLOTTED[:PLOTTED.index("--refiner")], "--refiner", "ipopt",
           *PLOTTED[PLOTTED.index("--refiner") + 2:])


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished run, raw candidates and IPOPT: 1 instance x 2 samples."""
    return finished_run(tmp_path_factory.mktemp("runs"), "r", *REFINED)


def damaged(run: Path, target: Path, manifest: Callable[[dict], None] | None = None,
            rows: Callable[[Any], Any] | None = None) -> Path:
    """A copy of ``run`` in ``target`` with its manifest (a dict) and rows (a pyarrow table)
    edited."""
    import pyarrow.parquet as pq

    shutil.copytree(run, target)
    if manifest:
        data = json.loads((target / "manifest.json").read_text())
        manifest(data)
        (target / "manifest.json").write_text(json.dumps(data))
    if rows:
        pq.write_table(rows(pq.read_table(target / "results.parquet")),
                       target / "results.parquet")
    return target


def report(run_dir: Path, out: Path) -> Any:
    return run_bench("report", str(run_dir), "--out", str(out), "--instances", "1")


def set_column(table: Any, name: str, values: list[Any]) -> Any:
    import pyarrow as pa

    index = table.column_names.index(name)
    return table.set_column(index, name, pa.array(values, table.schema.field(name).type))


def cells(run_dir: Path, title: str) -> list[dict[str, str]]:
    """The rows of the table of ``run_dir`` whose title starts with ``title``, as dicts."""
    [(_, header, rows)] = [t for t in run_report(run_dir, lambda m: None).tables
                           if t[0].startswith(title + ":")]
    return [dict(zip(header, row, strict=True)) for row in rows]


@pytest.mark.parametrize("run_id", ["../escaped", "a/b", ".hidden", "bell\x07", "x" * 300])
def test_a_run_id_that_is_no_run_id_names_no_page(run: Path, tmp_path: Path, run_id: str):
    bad = damaged(run, tmp_path / "runs" / "r", manifest=lambda m: m.update(run_id=run_id))
    line = one_line_error(report(bad, tmp_path / "out" / "pages"))
    assert str(bad / "manifest.json") in line and "is not a run id" in line, line
    assert not list((tmp_path / "out").rglob("*.html"))


@pytest.fixture(scope="module")
def twins(run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two runs of one run id in two results folders, started at two times (as one
    leaderboard config run twice makes)."""
    base = tmp_path_factory.mktemp("twins")

    def started(at: str) -> Callable[[dict], None]:
        return lambda m: m.update(run_id="leaderboard-tabletop", started=at)

    return tuple(record_commit(damaged(run, base / folder / "leaderboard-tabletop",
                                       manifest=started(f"2026-01-0{day}T10:00:00+00:00")))
                 for day, folder in ((1, "a"), (2, "b")))


def test_two_runs_of_one_id_get_a_page_each(twins: tuple[Path, Path], tmp_path: Path):
    out = tmp_path / "pages"
    result = run_bench("report", *map(str, twins), "--out", str(out), "--instances", "1")
    warning = succeeded(result)
    pages = [out / "leaderboard-tabletop.html", out / "leaderboard-tabletop@2.html"]
    assert result.stdout.split() == [*map(str, pages), str(out / "index.html")]
    assert len(warning.splitlines()) == 1 and "leaderboard-tabletop@2.html" in warning
    starts = [json.loads((run / "manifest.json").read_text())["started"] for run in twins]
    for page, started in zip(pages, starts, strict=True):
        assert started in page.read_text()
    index = (out / "index.html").read_text()
    assert [index.count(f'href="{p.name}"') for p in pages] == [1, 1]
    # and a later report of the second run alone does not write over the first's page
    succeeded(report(twins[1], out))
    assert starts[0] in pages[0].read_text()


def test_a_leaderboard_of_two_runs_of_one_problem_is_refused(twins: tuple[Path, Path],
                                                             tmp_path: Path):
    result = run_bench("leaderboard", "--run", *map(str, twins), "--out", str(tmp_path / "lb"))
    line = one_line_error(result)
    assert "both of problem tabletop" in line, line
    assert not (tmp_path / "lb").exists()


def test_rows_of_another_problem_are_refused(run: Path, tmp_path: Path):
    def other(manifest: dict) -> None:
        manifest["config"]["problem"] = "twocar"

    bad = damaged(run, tmp_path / "r", manifest=other)
    line = one_line_error(report(bad, tmp_path / "out"))
    assert str(bad / "results.parquet") in line and "rows of problem tabletop" in line, line
    assert not (tmp_path / "out").exists()


def test_a_manifest_whose_problem_settings_were_edited_is_refused(run: Path, tmp_path: Path):
    def edited(manifest: dict) -> None:
        manifest["config"]["problem_settings"]["horizon"] = 20

    bad = damaged(run, tmp_path / "r", manifest=edited)
    line = one_line_error(report(bad, tmp_path / "out"))
    assert str(bad / "results.parquet") in line and "n = 41" in line, line


def test_a_results_file_with_no_rows_is_refused(run: Path, tmp_path: Path):
    bad = damaged(run, tmp_path / "r", rows=lambda table: table.slice(0, 0))
    line = one_line_error(report(bad, tmp_path / "out"))
    assert str(bad / "results.parquet") in line and "holds no rows" in line, line


def test_non_finite_objective_violation_and_time_are_counted_as_such(run: Path,
                                                                      tmp_path: Path):
    def nan(table: Any) -> Any:
        for name in ("objective", "v_before", "solve_time_s"):
            table = set_column(table, name, [float("nan")] * table.num_rows)
        return table

    bad = damaged(run, tmp_path / "r", rows=nan)
    warning = succeeded(report(bad, tmp_path / "out"))
    assert len(warning.splitlines()) == 1 and "non-finite objective" in warning, warning
    assert (tmp_path / "out" / "r.html").is_file()
    [raw] = cells(bad, "Table 1")
    assert raw["non-finite"] == raw["samples"] == "2"
    [refined] = cells(bad, "Table 2")
    assert refined["time median"] == "inf" and refined["time mean +- std"] == "inf +- -"
    [gaps] = cells(bad, "Table 3")
    if refined["success %"] != "0.0":  # a success with no finite objective: an infinite gap
        assert gaps["every success: gap mean %"] == "inf"


def test_doubled_rows_are_dropped_with_a_warning(run: Path, tmp_path: Path):
    import pyarrow as pa

    bad = damaged(run, tmp_path / "r", rows=lambda table: pa.concat_tables([table, table]))
    warning = succeeded(report(bad, tmp_path / "out"))
    assert len(warning.splitlines()) == 1, warning
    assert "4 rows repeating" in warning and "first of each is kept" in warning, warning
    [raw] = cells(bad, "Table 1")
    assert raw["samples"] == "2"


def test_rows_of_a_generator_the_manifest_does_not_list_are_dropped_with_a_warning(
        run: Path, tmp_path: Path):
    def ghost(table: Any) -> Any:  # the first raw candidate's row
        first = table["refiner"].to_pylist().index("none")
        names = table["generator"].to_pylist()
        return set_column(table, "generator", [*names[:first], "ghost", *names[first + 1:]])

    bad = damaged(run, tmp_path / "r", rows=ghost)
    warning = succeeded(report(bad, tmp_path / "out"))
    assert len(warning.splitlines()) == 1, warning
    assert "1 row of generators the manifest does not list (ghost) dropped" in warning
    assert sum(int(r["samples"]) for r in cells(bad, "Table 1")) == 1


def _tree(folder: Path) -> dict[str, tuple[int, float]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime)
            for p in folder.rglob("*")}


def test_a_read_only_run_gets_a_page_and_stays_as_it_was(run: Path, tmp_path: Path):
    """Its figures are drawn under --out; the run folder is not written (made read-only,
    which binds where the tests do not run as root, and compared before and after)."""
    archived = damaged(run, tmp_path / "archive" / "r")
    shutil.rmtree(archived / "plots")  # so that the report draws them
    before = _tree(archived)
    for path in [archived, *archived.rglob("*")]:
        path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    try:
        out = tmp_path / "out"
        result = report(archived, out)
        succeeded(result)
        assert result.stdout.split() == [str(out / "r.html")]
        assert _tree(archived) == before
        assert (out / "plots" / "r" / "violation_ecdf.png").is_file()
    finally:
        for path in [archived, *archived.rglob("*")]:
            path.chmod(path.stat().st_mode | stat.S_IWUSR)
    assert os.access(archived, os.W_OK)


def test_a_page_from_before_the_run_mark_is_written_over_by_its_own_run_only(tmp_path: Path):
    """Pages written before they carried their run's mark: `bench report` into the same
    folder wrote RUN-ID@2.html beside the stale page, calling it another run's."""
    from bench.reporting.page_names import _free_for

    page = tmp_path / "leaderboard-tabletop.html"
    page.write_text('<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
                    "<title>trajbench report: tabletop, run leaderboard-tabletop</title>\n")
    assert _free_for(page, "leaderboard-tabletop 2026-12-20T10:00:00")
    assert not _free_for(page, "leaderboard-twocar 2026-12-20T10:00:00")
    page.write_text("<html><head><title>someone else's page</title></head></html>")
    assert not _free_for(page, "leaderboard-tabletop 2026-12-20T10:00:00")
