"""``knn``: the nearest training problems' solutions, on a hand-made dataset whose answers are
known, and one clear line for a dataset that does not fit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench import shards
from bench.dataset import METADATA
from bench.errors import BenchError
from bench.io import write_atomic, write_table_atomic
from bench.registry import create_problem, plugin_class
from bench.running import data
from tests.conftest import run_bench

SETTINGS = {"horizon": 10}


def hand_made_dataset(out: Path, problem, ys: np.ndarray, solutions: list[list[tuple]]) -> Path:
    """A dataset directory with the given problem parameters and (objective, x fill value)
    solutions per problem, written the way `bench data` writes one."""
    spec = data.GenerationSpec(problem=problem.name,
                               problem_settings=problem.settings.model_dump(mode="json"),
                               refiner="ipopt", refiner_settings={}, seed=0, problems=len(ys),
                               starts=max(len(s) for s in solutions), problems_per_shard=len(ys))
    columns: dict[str, list] = {key: [] for key in (
        "problem_index", "start", "y", "x", "status", "success", "kept", "objective",
        "violation", "solve_time_s", "iterations")}
    for index, (y, rows) in enumerate(zip(ys, solutions, strict=True)):
        for start, (objective, fill) in enumerate(rows):
            for key, value in (("problem_index", index), ("start", start), ("y", y),
                               ("x", np.full(problem.n, fill)), ("status", "converged"),
                               ("success", True), ("kept", True), ("objective", objective),
                               ("violation", 0.0), ("solve_time_s", 0.01), ("iterations", 5)):
                columns[key].append(value)
    out.mkdir(parents=True)
    table = shards.to_table({key: np.asarray(value) for key, value in columns.items()}, spec,
                            0, len(ys))
    write_table_atomic(out / data.shard_name(0, len(ys)), table)
    meta = data.DatasetMeta(spec=spec, versions={}, created="now", complete=True,
                            rows=table.num_rows, kept=table.num_rows)
    write_atomic(out / METADATA, meta.model_dump_json().encode())
    return out


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", SETTINGS)


@pytest.fixture(scope="module")
def dataset(problem, tmp_path_factory) -> tuple[Path, np.ndarray]:
    ys = problem.sample_params(np.random.default_rng(0), 5)
    # problem p's solutions: x filled with p + 0.1 (objective 2) and p + 0.2 (objective 1)
    solutions = [[(2.0, p + 0.1), (1.0, p + 0.2)] for p in range(5)]
    return hand_made_dataset(tmp_path_factory.mktemp("knn") / "data", problem, ys,
                             solutions), ys


def test_candidates_are_the_nearest_problems_best_solutions(problem, dataset):
    path, ys = dataset
    generator = plugin_class("generator", "knn")({"data": str(path), "orbit": False})
    assert generator.ready(problem) is None
    query = ys[[3, 1]] + 1e-3  # next to training problems 3 and 1
    ranked = generator.neighbours(problem, query)
    assert ranked[0, 0] == 3 and ranked[1, 0] == 1
    low = np.array([p.low for p in problem.param_space()])
    high = np.array([p.high for p in problem.param_space()])
    by_hand = (((query[0] - low) / (high - low) - (ys - low) / (high - low)) ** 2).sum(axis=1)
    assert ranked[0].tolist() == np.argsort(by_hand, kind="stable").tolist()
    x = generator.sample(problem, query, 7, seed=0)
    assert x.shape == (2, 7, problem.n)
    # candidate j: the best (lowest objective) solution of the j-th nearest; 7 > 5 wraps
    for i in range(2):
        expected = [ranked[i, j % 5] + 0.2 for j in range(7)]
        np.testing.assert_allclose(x[i, :, 5], expected)
    assert len({float(v) for v in x[0, :5, 5]}) == 5  # distinct neighbours


def test_orbit_retrieves_the_mapped_solution_of_a_mapped_problem(problem, dataset):
    """A query that is the mirror image g(y_p) of a training problem is answered, with
    ``orbit`` (the default), by g of p's best solution: a solution of P_{g(y_p)} at the same
    cost; without it, by some training problem's own solution."""
    from bench.symmetry import group

    path, ys = dataset
    elements = group(problem)
    assert len(elements) == 48
    knn = plugin_class("generator", "knn")
    assert knn({"data": str(path)}).settings.orbit is True
    for e in (1, 17, 47):
        g = elements[e]
        query = g.apply_y(ys[2:3])
        orbit = knn({"data": str(path)})
        assert orbit.neighbours(problem, query).shape == (1, 5 * 48)
        x = orbit.sample(problem, query, 1, seed=0)
        np.testing.assert_allclose(x[0, 0], g.apply_x(np.full(problem.n, 2.2)))
        np.testing.assert_allclose(problem.objective(x[0, :1], query),
                                   problem.objective(np.full((1, problem.n), 2.2), ys[2:3]))
        plain = knn({"data": str(path), "orbit": False}).sample(problem, query, 1, seed=0)
        assert np.unique(plain[0, 0]).size == 1  # an unmapped stored solution


def test_random_pick_and_jitter_stay_in_the_box(problem, dataset):
    path, ys = dataset
    knn = plugin_class("generator", "knn")
    picked = knn({"data": str(path), "pick": "random", "orbit": False}).sample(
        problem, ys[:1], 5, seed=3)
    fills = picked[0, :, 5] % 1
    assert set(np.round(fills, 6)) <= {0.1, 0.2}
    jittered = knn({"data": str(path), "jitter": 0.5}).sample(problem, ys[:1], 5, seed=3)
    lower, upper = problem.bounds()
    assert np.all(jittered >= lower) and np.all(jittered <= upper)
    assert not np.allclose(jittered, knn({"data": str(path)}).sample(problem, ys[:1], 5, 3))


def test_without_a_dataset_or_with_one_that_does_not_fit_it_says_so(problem, dataset,
                                                                    tmp_path):
    path, _ = dataset
    knn = plugin_class("generator", "knn")
    assert "bench data --problem tabletop" in knn().ready(problem)
    other = create_problem("tabletop", {"horizon": 12})
    reason = knn({"data": str(path)}).ready(other)
    assert "other 'tabletop' settings: horizon=" in reason and "(here 12)" in reason, reason
    assert "obstacle_radius" not in reason  # only what differs (it printed every setting)
    assert "not 'twocar'" in knn({"data": str(path)}).ready(create_problem("twocar"))
    with pytest.raises(BenchError):
        knn({"data": str(tmp_path / "missing")}).sample(problem, np.zeros((1, problem.k)), 1, 0)
    result = run_bench("run", "--problem", "twocar", "--generator", "knn",
                       "--generator-set", f"knn.data={path}", "--problems", "1",
                       "--per-problem", "1", "--workers", "1", "--no-plots",
                       "--out", str(tmp_path / "runs"))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "not 'twocar'" in lines[0], result.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_knn_in_a_run_reports_its_sampling_time(problem, dataset, tmp_path):
    path, _ = dataset
    result = run_bench("run", "--problem", "tabletop", "--set", "horizon=10",
                       "--generator", "knn", "--generator-set", f"knn.data={path}",
                       "--refiner", "none", "--problems", "2", "--per-problem", "3",
                       "--workers", "1", "--no-plots", "--out", str(tmp_path), "--run-id", "k")
    assert result.returncode == 0, result.stderr
    manifest = json.loads((tmp_path / "k" / "manifest.json").read_text())
    assert manifest["generators"] == ["knn"]
    assert "| knn |" in (tmp_path / "k" / "tables.md").read_text()


def test_ranking_in_chunks_equals_ranking_at_once(problem, dataset, monkeypatch):
    """The distances are computed a few queries at a time (the orbit library of a full dataset
    is 48 x its problems); the ranking does not depend on the chunk size."""
    import generators.knn

    path, ys = dataset
    knn = plugin_class("generator", "knn")({"data": str(path)})
    queries = problem.sample_params(np.random.default_rng(1), 7)
    at_once = knn.neighbours(problem, queries)
    monkeypatch.setattr(generators.knn, "_CHUNK", 1)  # one query per chunk
    np.testing.assert_array_equal(knn.neighbours(problem, queries), at_once)
    monkeypatch.setattr(generators.knn, "_CHUNK", 3 * 5 * 48 * problem.k)  # 3 per chunk
    np.testing.assert_array_equal(knn.neighbours(problem, queries), at_once)
