"""IPOPT's ``backoff``: solutions that keep a slack on every inequality (real solves).

A minimum-time optimum sits on its active constraints (every tabletop solution of the default
dataset touches the goal disc's rim and an obstacle), so a model that reproduces such data
violates them about half the time. ``backoff`` solves with g(x) <= -backoff instead."""

from __future__ import annotations

import numpy as np
import pytest

from bench import registry
from tests.conftest import seeded_instance

BACKOFF = 0.01


@pytest.mark.parametrize("pname", ["tabletop", "twocar"])
def test_backed_off_solutions_keep_the_slack_and_still_count_as_solutions(pname):
    problem = registry.create_problem(pname)
    plain = registry.create("refiner", "ipopt")
    backed = registry.create("refiner", "ipopt", {"backoff": BACKOFF})
    checked = 0
    for seed in (0, 4, 5, 6):
        y, x0 = seeded_instance(problem, seed)
        first = plain.refine(problem, y, x0)
        if not first.success:
            continue
        # the plain optimum touches a constraint; the backed-off one from there keeps its slack
        assert np.max(problem.inequalities(first.x[None], y[None])) > -1e-4
        second = backed.refine(problem, y, first.x)
        assert second.success, f"seed {seed}: {second.status} {second.message}"
        ineq = np.asarray(problem.inequalities(second.x[None], y[None]))[0]
        assert ineq.max() <= -BACKOFF + 1e-6, f"seed {seed}: max g {ineq.max()}"
        assert ineq.max() >= -BACKOFF - 1e-4  # still active, at the tightened bound
        assert second.violation == 0.0
        assert second.objective >= first.objective - 1e-6  # a smaller feasible set
        checked += 1
    assert checked >= 2


def test_backoff_is_refused_when_negative_and_recorded_by_a_dataset(tmp_path):
    from tests.conftest import run_bench

    result = run_bench("solve", "--problem", "tabletop", "--refiner-set", "backoff=-1")
    assert result.returncode == 2 and "backoff" in result.stderr
    assert "Traceback" not in result.stderr
    out = tmp_path / "data"
    result = run_bench("data", "--problem", "tabletop", "--problems", "2", "--starts", "1",
                       "--workers", "1", "--refiner-set", f"backoff={BACKOFF}", "--out", str(out))
    assert result.returncode == 0, result.stderr
    from bench.running import data

    assert data.read_meta(out).spec.refiner_settings["backoff"] == BACKOFF


def _data(tmp_path, name, *args):
    from tests.conftest import run_bench

    out = tmp_path / name
    result = run_bench("data", "--problem", "tabletop", "--problems", "1", "--starts", "1",
                       "--workers", "1", "--out", str(out), *args)
    return out, result


def test_the_default_tabletop_dataset_is_backed_off_and_a_named_preset_is_not(tmp_path):
    from bench.running import data

    preset = registry.create_problem("tabletop").presets["default"]["margin"]
    assert preset == 0.02
    for name, args, expected in [("default", (), preset),
                                 ("flag", ("--backoff", "0.05"), 0.05),
                                 ("off", ("--backoff", "0"), 0.0),
                                 ("refiner-set", ("--refiner-set", "backoff=0.03"), 0.03),
                                 ("paper", ("--preset", "paper"), 0.0)]:
        out, result = _data(tmp_path, name, *args)
        assert result.returncode == 0, f"{name}: {result.stderr}"
        spec = data.read_meta(out).spec
        assert spec.refiner == "ipopt" and spec.refiner_settings["backoff"] == expected, name
    # --preset paper takes the paper's sizes, not the default preset's margin
    assert data.read_meta(tmp_path / "paper").spec.starts == 1
    # and `bench describe` says what the default dataset is
    from tests.conftest import run_bench

    text = run_bench("describe", "tabletop", env={"COLUMNS": "200"})
    assert "dataset preset default (bench data): problems=1000, starts=4, margin=0.02" \
        in text.stdout


def test_a_margin_a_refiner_cannot_keep_is_a_warning_from_the_preset_and_an_error_asked(
        tmp_path):
    from bench.running import data

    out, result = _data(tmp_path, "sqp", "--refiner", "sqp")
    assert result.returncode == 0, result.stderr
    assert "refiner 'sqp' declares no margin setting" in result.stderr
    assert data.read_meta(out).spec.refiner == "sqp"
    for name, args, message in [
            ("asked", ("--refiner", "sqp", "--backoff", "0.02"), "cannot keep the margin"),
            ("disagree", ("--backoff", "0.01", "--refiner-set", "backoff=0.02"), "disagree"),
            ("negative", ("--backoff", "-1"), ">= 0"),
            ("nan", ("--backoff", "nan"), ">= 0")]:
        out, result = _data(tmp_path, name, *args)
        assert result.returncode == 2, f"{name}: {result.stderr}"
        assert message in result.stderr and "Traceback" not in result.stderr, name
        assert not (out / "metadata.json").exists(), name


def test_resuming_a_dataset_made_before_the_default_margin_says_what_differs(tmp_path):
    out, result = _data(tmp_path, "old", "--backoff", "0")
    assert result.returncode == 0, result.stderr
    out, result = _data(tmp_path, "old", "--resume")
    assert result.returncode == 2 and "backoff" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    out, result = _data(tmp_path, "old", "--resume", "--backoff", "0")
    assert result.returncode == 0, result.stderr
