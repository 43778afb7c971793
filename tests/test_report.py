"""`bench report` and the HTML page: from a real run, its profiles agree with its tables, and
the page works in a real browser (headless Chromium)."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from bench.reporting import profiles, table_text, tables
from bench.reporting.report import run_report
from bench.reporting.timing import TIME_SHIFT_S
from tests.browser import Browser, chromium_binary
from tests.conftest import run_bench
from tests.test_leaderboard_dirty import record_commit

RUN = ["--problem", "tabletop", "--set", "horizon=20", "--generator", "uniform", "--refiner",
       "ipopt", "sqp", "--problems", "3", "--per-problem", "2", "--workers", "1", "--no-plots"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    result = run_bench("run", *RUN, "--out", str(out), "--run-id", "tiny")
    assert result.returncode == 0, result.stderr
    return out / "tiny"


@pytest.fixture(scope="module")
def board(run_dir, tmp_path_factory) -> Path:
    """``bench leaderboard`` of the run; it draws the run's plots, which ``page`` reuses."""
    out = tmp_path_factory.mktemp("boards")
    record_commit(run_dir)  # a clean tree's commit, whether or not this checkout is clean
    result = run_bench("leaderboard", "--run", str(run_dir), "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="module")
def page(run_dir, board, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report")
    result = run_bench("report", str(run_dir), "--out", str(out), "--instances", "2")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(out / "tiny.html")]
    return out / "tiny.html"


def test_a_profile_point_recomputed_by_hand_from_the_rows(run_dir):
    """rho(2) of one pair, counted from results.parquet; rho(inf) is Table 2's success %."""
    import pyarrow.parquet as pq

    table = pq.read_table(run_dir / "results.parquet").to_pydict()
    refined = [r for r in zip(table["instance"], table["refiner"], table["success"],
                              table["solve_time_s"], strict=True) if r[1] != "none"]
    best = {i: min((t for j, _, ok, t in refined if j == i and ok), default=math.inf)
            for i, *_ in refined}
    mine = [(i, ok, t) for i, name, ok, t in refined if name == "sqp"]
    by_hand = sum(ok and t <= 2 * best[i] for i, ok, t in mine) / len(mine)

    report = run_report(run_dir)
    pairs = [("uniform", "ipopt"), ("uniform", "sqp")]
    profile = profiles.performance_profiles(report.rows, pairs)[1]
    assert profile.at(2.0) == by_hand
    [(_, header, cells)] = [t for t in report.tables if t[0].startswith("Table 2:")]
    success = {row[2]: float(row[header.index("success %")]) for row in cells}
    for pair, shown in zip(pairs, profiles.performance_profiles(report.rows, pairs),
                           strict=True):
        assert 100 * shown.at(math.inf) == pytest.approx(success[pair[1]], abs=0.05)


def test_table2_shifted_geometric_mean_from_the_rows(run_dir):
    """The time column of Table 2, recomputed from the rows with failures at the 10 s limit."""
    report = run_report(run_dir)
    assert report.time_limits == {"none": 10.0, "ipopt": 10.0, "sqp": 10.0}
    rows = report.rows
    means = {}
    for name in ("ipopt", "sqp"):
        mine = rows.where(rows.refiner == name)
        times = np.where(mine.success, mine.solve_time_s, 10.0)
        means[name] = math.exp(np.mean(np.log(times + TIME_SHIFT_S))) - TIME_SHIFT_S
    best = min(means.values())
    t2 = {r["refiner"]: r for r in tables.table2(rows, ["uniform"], ["ipopt", "sqp"],
                                                 report.time_limits)}
    for name, value in means.items():
        assert t2[name]["time_sgm_ratio"] == pytest.approx(value / best)


def test_report_page_is_static_and_whole(page):
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>")
    for words in ("trajbench report: tabletop, run tiny", "libraries:", "command:",
                  "Table 1: constraint violation", "Table 2: refinement success",
                  'id="profiles"', 'id="instance-select"', "instance 1: y = ("):
        assert words in text
    # nothing to fetch: no http(s) address, no src or href outside the page and data: URIs
    assert not re.search(r"https?://", text)
    assert set(re.findall(r'(?:src|href)="([a-z]+):', text)) <= {"data"}


def test_a_run_named_twice_is_reported_once(run_dir, board, tmp_path):
    again = run_dir.parent / ".." / run_dir.parent.name / run_dir.name  # the same, another path
    result = run_bench("report", str(run_dir), str(again), "--out", str(tmp_path),
                       "--instances", "1")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(tmp_path / "tiny.html")]


def test_report_of_a_missing_run_is_one_line(tmp_path):
    result = run_bench("report", str(tmp_path / "nothing"), "--out", str(tmp_path))
    assert result.returncode == 2
    assert result.stderr.startswith("bench: error:") and len(result.stderr.splitlines()) == 1


def test_leaderboard_writes_and_links_the_report(board):
    text = (board / "tabletop.md").read_text()
    assert "[tabletop.html](tabletop.html)" in text
    assert "shifted geo. mean time: x best (s)" in text
    assert "img/tabletop-profiles.png" in text
    assert (board / "img" / "tabletop-profiles.png").exists()
    assert "Generated by <code>bench leaderboard</code>" in (board / "tabletop.html").read_text()


def _browser() -> str:
    binary = chromium_binary()
    if binary is None:
        if os.environ.get("TRAJBENCH_REQUIRE_BROWSER") == "1":
            pytest.fail("TRAJBENCH_REQUIRE_BROWSER=1 but no chromium on PATH")
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium)")
    return binary


def test_report_in_a_real_browser(page, run_dir, tmp_path):
    """Headless Chromium loads the page with no console error or failed load and fetches
    nothing but the page; the tables are there and sort on a click; every image decodes; the
    instance list switches the figure shown."""
    report = run_report(run_dir)
    with Browser(_browser()) as browser:
        browser.open(page)
        shown = browser.evaluate("""Array.from(document.querySelectorAll('table'))
            .map(t => [t.dataset.sortable, t.tBodies[0].rows.length])""")
        assert shown == [["ready", len(cells)] for _, _, cells in report.tables]
        column = table_text.TABLE2_HEADER.index("time median")
        order = browser.evaluate(f"""(() => {{
            const t = document.getElementById('table-2'), th = t.tHead.rows[0].cells[{column}];
            const values = () => Array.from(t.tBodies[0].rows,
                                            r => parseFloat(r.cells[{column}].textContent));
            th.click(); const up = values(); th.click();
            return [up, values(), th.getAttribute('aria-sort')];
        }})()""")
        assert order[0] == sorted(order[0]) and order[1] == sorted(order[0], reverse=True)
        assert order[2] == "descending"
        images = browser.evaluate("""Array.from(document.images,
            i => i.complete && i.naturalWidth > 0)""")
        assert len(images) >= 4 and all(images)  # profiles, ECDF, two instances, ...
        visible = """Array.from(document.querySelectorAll('figure.instance'))
            .filter(f => !f.hidden).map(f => f.dataset.instance)"""
        assert browser.evaluate(visible) == ["0"]
        browser.evaluate("""(() => { const s = document.getElementById('instance-select');
            s.value = '1'; s.dispatchEvent(new Event('change')); })()""")
        assert browser.evaluate(visible) == ["1"]
        assert browser.errors() == []
        assert {url.split(":")[0] for url in browser.requested()} <= {"file", "data"}
        shot = browser.screenshot(tmp_path / "page.png", height=900)
        assert shot.read_bytes()[:4] == b"\x89PNG"
