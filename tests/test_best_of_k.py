"""The first refined sample, the best of the first K and their wall time (Table 3's first-sample
columns and Table 3b), on rows small enough to work out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.reporting import best_of_k, table_text, tables


def _rows() -> tables.Rows:
    """Two instances x three samples of generators a and b, refiner r.

    Instance 0 (best found 10, by b's sample 2): a solves samples 0 and 1 to 12 and 11, then
    fails; b fails, fails, solves to 10. Instance 1 (best found 20, by a's sample 0): a solves
    sample 0 to 20, the rest fail; b solves all three to 25, 22 and 21. Solve times 1, 2, 3 s
    in sample order; a's candidates cost 0.5 s each to draw, b's 0.1 s.
    """
    instance = np.repeat([0, 1], 6)
    generator = np.tile(np.repeat(["a", "b"], 3), 2)
    sample = np.tile([0, 1, 2], 4)
    success = np.array([1, 1, 0, 0, 0, 1, 1, 0, 0, 1, 1, 1], bool)
    objective = np.array([12, 11, np.nan, np.nan, np.nan, 10, 20, np.nan, np.nan, 25, 22, 21],
                         float)
    return tables.Rows(
        model_seed=np.zeros(12, int), instance=instance, generator=generator,
        refiner=np.full(12, "r"), sample=sample, v_before=np.zeros(12), success=success,
        solve_time_s=np.tile([1.0, 2.0, 3.0], 4), iterations=np.ones(12, int),
        objective=objective, sample_time_s=np.where(generator == "a", 0.5, 0.1),
        raw=np.zeros(12, bool))


def _curve(rows: list[dict], generator: str) -> dict:
    return next(r for r in rows if r["generator"] == generator)


def test_first_sample_and_best_of_k_by_hand() -> None:
    a, b = (_curve(best_of_k.curves(_rows(), ["a", "b"], ["r"]), g) for g in "ab")
    assert list(a["k"]) == [1, 2, 3]
    # a: K = 1 succeeds on both, gaps 0.2 and 0; K = 2: best 11 and 20, gaps 0.1 and 0
    assert list(a["success"]) == [1.0, 1.0, 1.0]
    assert a["gap_mean"] == pytest.approx([0.1, 0.05, 0.05])
    assert a["gap_median"] == pytest.approx([0.1, 0.05, 0.05])
    # b: K = 1 succeeds on instance 1 only (gap 5/20); K = 2 likewise (22: 0.1); K = 3 both
    # (0 and 1/20)
    assert list(b["success"]) == [0.5, 0.5, 1.0]
    assert b["gap_mean"] == pytest.approx([0.25, 0.1, 0.025])
    # wall: K draws plus K solves one after another, the same on both instances
    assert a["wall_median"] == pytest.approx([1.5, 4.0, 7.5])
    assert b["wall_median"] == pytest.approx([1.1, 3.2, 6.3])


def test_a_generator_that_ranks_its_draw_pays_for_all_of_it() -> None:
    a = _curve(best_of_k.curves(_rows(), ["a", "b"], ["r"], ranked={"a"}), "a")
    assert a["wall_median"] == pytest.approx([1.5 + 1, 1.5 + 3, 1.5 + 6])


def test_the_k_at_which_a_pair_reaches_the_baseline() -> None:
    """Baseline b reaches success 1.0 and mean gap 0.025 with all three samples: a has success
    1.0 at every K but a mean gap of 0.05 >= 0.025, so never; b itself at K = 3."""
    rows = best_of_k.curves(_rows(), ["a", "b"], ["r"], baseline="b")
    assert _curve(rows, "a")["matches_baseline_at"] is None
    assert _curve(rows, "b")["matches_baseline_at"] == 3
    rows = best_of_k.curves(_rows(), ["a", "b"], ["r"], baseline="a")
    assert _curve(rows, "a")["matches_baseline_at"] == 2  # 0.05 at K = 2 already
    assert _curve(rows, "b")["matches_baseline_at"] == 3  # success 1.0, gap 0.025 <= 0.05
    assert all(r["matches_baseline_at"] is None and r["baseline"] is None
               for r in best_of_k.curves(_rows(), ["a", "b"], ["r"]))


def test_table3_and_table3b_cells() -> None:
    rows = _rows()
    t2 = tables.table2(rows, ["a", "b"], ["r"])
    by_k = {(r["generator"], r["refiner"]): r
            for r in best_of_k.curves(rows, ["a", "b"], ["r"], baseline="b")}
    cells = {c[0]: c for c in table_text.table3_cells(t2, by_k)}
    header = table_text.TABLE3_HEADER
    a = dict(zip(header, cells["a"], strict=True))
    assert a["first sample: success %"] == "100.0"
    assert a["first sample: gap median %"] == "10.000"
    assert a["first sample: gap mean %"] == "10.000"
    assert a["best of K: gap mean %"] == "5.000"
    # every success of a: 12, 11 on instance 0 and 20 on instance 1: gaps 0.2, 0.1, 0
    assert a["every success: gap mean %"] == "10.000"
    title, head, cells_3b = table_text.table3b([by_k["a", "r"], by_k["b", "r"]], "b")
    assert head == ["generator", "refiner", "K = 1", "K = 2", "K = 3", "reaches b at"]
    assert cells_3b[0] == ["a", "r", "100.0 / 10.00 / 1.500", "100.0 / 5.00 / 4.000",
                           "100.0 / 5.00 / 7.500", "not within K = 3"]
    assert cells_3b[1][-1] == "K = 3" and "b's success" in title


def test_the_k_grid() -> None:
    assert best_of_k.table_ks(10) == [1, 2, 5, 10]
    assert best_of_k.table_ks(3) == [1, 2, 3]
    assert best_of_k.table_ks(20) == [1, 2, 5, 10, 20]
    assert best_of_k.table_ks(1) == [1]


def test_an_instance_nothing_solved_has_no_gap() -> None:
    rows = _rows()
    failed = tables.Rows(**{**rows.__dict__, "success": np.zeros(12, bool)})
    a = _curve(best_of_k.curves(failed, ["a"], ["r"]), "a")
    assert list(a["success"]) == [0.0, 0.0, 0.0]
    assert all(math.isnan(g) for g in a["gap_mean"])


def test_the_figure_is_drawn_from_the_curves(tmp_path) -> None:
    from PIL import Image

    from bench.reporting.best_of_k_plot import plot_best_of_k

    path = plot_best_of_k(best_of_k.curves(_rows(), ["a", "b"], ["r"]), tmp_path / "k.png")
    assert path == tmp_path / "k.png"
    with Image.open(path) as image:
        assert image.width > 600 and image.height > 200
    assert plot_best_of_k([], tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_a_runs_ranked_and_baseline_generators_are_read_from_its_manifest(tmp_path):
    """Reporting reads a run's roles from its manifest, not from the plugins installed when
    the report is made (issue 39); a run that predates the records falls back to them."""
    from bench.reporting.best_of_k import recorded_roles
    from bench.running import runner, store
    from bench.running.config import make_config
    from bench.running.execution import ExecutionSettings

    config = make_config({"problem": "tabletop", "problem_settings": {"horizon": 10},
                          "generators": ["uniform", "uniform[again]"], "refiners": ["none"],
                          "problems": 1, "per_problem": 2, "out": str(tmp_path),
                          "run_id": "r"})
    runner.run(config, ExecutionSettings(workers=1))
    manifest = store.read_manifest(tmp_path / "r")
    records = manifest.plugins["generator"]
    assert records["uniform"].baseline and not records["uniform[again]"].baseline
    assert not records["uniform"].ranks_candidates
    assert recorded_roles(manifest) == (set(), "uniform")
    records["uniform"].baseline = False  # what the run recorded wins over the plugin
    records["uniform[again]"].ranks_candidates = True
    assert recorded_roles(manifest) == ({"uniform[again]"}, None)
    manifest.plugins = {}
    assert recorded_roles(manifest) == (set(), "uniform")


def test_the_answer_sentence_by_hand() -> None:
    """bench.reporting.answer's rule on the hand-made rows: a succeeds on both instances at
    K = 1 (gaps 0.2 and 0, 1.5 s), b on one (gap 0.25, 1.1 s); within five points of a's
    success there is a alone, so a is the answer and b the fastest."""
    from bench.reporting import answer

    curves = best_of_k.curves(_rows(), ["a", "b"], ["r"])
    a, b = (_curve(curves, g) for g in "ab")
    (s_low, s_high), (g_low, g_high) = a["first_intervals"]
    assert (s_low, s_high) == (1.0, 1.0)
    assert (g_low, g_high) == pytest.approx((0.0, 0.2))  # resampled means of {0.2, 0}
    chosen, fastest = answer.choose(curves)
    assert chosen is a and fastest is b
    text = answer.sentence(curves, "toy")
    assert text.startswith("**Which warm start for toy:** `a` with `r`. Its first refined "
                           "sample succeeds on 100.0% of the problems (95% CI 100.0-100.0%) "
                           "and lands 10.00% (median) and 10.00% (mean, 95% CI 0.00-20.00%)")
    assert "1.500 s (median)" in text and "`b` with `r` (1.100 s), succeeds on 50.0%" in text
    # b within the slack of a's success and of its gap: the faster one is the answer
    b["success"][0], b["gap_mean"][0] = 0.97, 0.105
    assert answer.choose(curves) == (b, b)
    assert "The fastest of all" not in answer.sentence(curves, "toy")
    for c in curves:  # nothing succeeded: no sentence
        c["success"][0] = 0.0
    assert answer.sentence(curves, "toy") is None
