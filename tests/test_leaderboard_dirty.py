"""`bench leaderboard` publishes only runs that a commit reproduces (issue 40, item 4).

A run's manifest records the commit it was made at, ``<sha>+dirty`` when the tree had
uncommitted changes (:func:`bench.provenance.git_commit`). A test run from a
developer's uncommitted tree records ``+dirty`` and one from a clean clone (CI) does not, so
these tests, and every other test that makes a leaderboard, write the recorded commit
explicitly (:func:`record_commit`) instead of depending on the checkout they run from.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from bench.reporting.report import unreproducible
from bench.running.config import Manifest, RunSession
from tests.conftest import finished_run, run_bench

TINY = ("--problem", "tabletop", "--set", "horizon=10", "--generator", "uniform",
        "--refiner", "none", "--problems", "1", "--per-problem", "2", "--workers", "1",
        "--no-plots")
SHA = "0123456789abcdef0123456789abcdef01234567"
WARNING = (f"made from a tree with uncommitted changes at {SHA}: it cannot be reproduced "
           "from any commit")


def record_commit(run_dir: Path, commit: str | None = None) -> Path:
    """Write ``commit`` as the one ``run_dir``'s manifest and each of its sessions recorded;
    by default the commit they recorded less any ``+dirty``, as a clean tree would have
    (forty zeros where git gave none). Returns ``run_dir``."""
    file = run_dir / "manifest.json"
    manifest = json.loads(file.read_text())
    clean = manifest["git_commit"].removesuffix("+dirty")
    commit = commit or (clean if clean not in ("", "unknown") else "0" * 40)
    manifest["git_commit"] = commit
    for session in manifest.get("sessions", []):
        session["git_commit"] = commit
    file.write_text(json.dumps(manifest, indent=2))
    return run_dir


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return finished_run(tmp_path_factory.mktemp("runs"), "r", *TINY)


@pytest.fixture
def dirty(made: Path, tmp_path: Path) -> Path:
    run = tmp_path / "results" / "dirty"
    shutil.copytree(made, run)
    return record_commit(run, f"{SHA}+dirty")


@pytest.fixture
def clean(made: Path, tmp_path: Path) -> Path:
    run = tmp_path / "results" / "clean"
    shutil.copytree(made, run)
    return record_commit(run, SHA)


def one_line_error(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_a_dirty_run_is_refused_in_one_line(dirty: Path, tmp_path: Path):
    out = tmp_path / "boards"
    line = one_line_error(run_bench("leaderboard", "--run", str(dirty), "--out", str(out)))
    assert line.startswith(f"bench: error: run {dirty} was {WARNING}"), line
    assert "commit the changes and make the run again" in line and "--allow-dirty" in line
    assert not out.exists()  # refused before any folder is made


def test_the_newest_run_found_dirty_is_refused_not_passed_over(dirty: Path, tmp_path: Path):
    """Without --run, the newest run of the problem is the page's; an older clean one does
    not stand in for it."""
    line = one_line_error(run_bench("leaderboard", "--results", str(dirty.parent), "--out",
                                    str(tmp_path / "boards")))
    assert f"run {dirty} was made from a tree with uncommitted changes at {SHA}" in line


def test_allow_dirty_writes_the_pages_with_the_warning_on_top(dirty: Path, tmp_path: Path):
    out = tmp_path / "boards"
    result = run_bench("leaderboard", "--run", str(dirty), "--out", str(out), "--allow-dirty")
    assert result.returncode == 0, result.stderr
    assert f"warning: run {dirty} was {WARNING}; its pages say so at the top" in result.stderr
    lines = (out / "tabletop.md").read_text().splitlines()
    assert lines[:4] == ["# Leaderboard: tabletop", "", f"> **Warning: {WARNING}.**", ""]
    assert f"(git {SHA}+dirty)" in lines[8]  # and the provenance line says it too
    page = (out / "tabletop.html").read_text()
    banner = f'<p class="warning" role="alert">Warning: {WARNING}.</p>'
    assert banner in page and page.index(banner) < page.index("<header>")
    assert "p.warning {" in page  # styled: a visible red box, not a plain line


def test_a_clean_run_has_no_warning(clean: Path, tmp_path: Path):
    out = tmp_path / "boards"
    result = run_bench("leaderboard", "--run", str(clean), "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "warning" not in result.stderr.lower()
    text = (out / "tabletop.md").read_text()
    assert "Warning" not in text and f"(git {SHA})" in text
    assert 'class="warning"' not in (out / "tabletop.html").read_text()


def _manifest(made: Path, start: str, sessions: list[str]) -> Manifest:
    """The run's manifest as if started at ``start`` and made by one session per commit."""
    manifest = Manifest.model_validate_json((made / "manifest.json").read_bytes())
    return manifest.model_copy(update={
        "git_commit": start,
        "sessions": [RunSession(started=manifest.started, git_commit=c) for c in sessions]})


def test_a_run_resumed_from_a_dirty_tree_cannot_be_reproduced(made: Path):
    """Started clean, resumed with uncommitted changes: some rows came from the dirty tree."""
    other = "f" * 40
    assert unreproducible(_manifest(made, SHA, [SHA, f"{other}+dirty"])) == (
        f"made from a tree with uncommitted changes at {other}: it cannot be reproduced from "
        "any commit")
    assert unreproducible(_manifest(made, SHA, [SHA, other])) is None


def test_a_run_without_a_commit_cannot_be_reproduced(made: Path):
    """git gave no commit (not a git checkout): no commit reproduces the run either."""
    why = unreproducible(_manifest(made, "unknown", ["unknown"]))
    assert why is not None and "no commit" in why
