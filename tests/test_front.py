"""The quality-latency front (issue 38, point 4): which variants form a sweep of one setting,
their figures from the rows, and which of them are on the Pareto front, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from bench.reporting import front
from bench.reporting.best_of_k import curves
from bench.reporting.tables import Rows
from bench.running.config import Manifest, PluginRecord, RunConfig


def _record(plugin: str, **settings) -> PluginRecord:
    return PluginRecord(plugin=plugin, settings=settings)


def test_a_sweep_is_the_variants_of_one_plugin_that_differ_in_one_number():
    records = {
        "g[s1]": _record("g", sampler="ddim", steps=1, schedule={"beta": 0.1}),
        "g[s5]": _record("g", sampler="ddim", steps=5, schedule={"beta": 0.1}),
        "g[s2]": _record("g", sampler="ddim", steps=2, schedule={"beta": 0.1}),
        "g": _record("g", sampler="ddpm", steps=None, schedule={"beta": 0.1}),  # not a number
        "g[dpm-5]": _record("g", sampler="dpm", steps=5, schedule={"beta": 0.1}),  # alone
        "g[b2]": _record("g", sampler="ddpm", steps=None, schedule={"beta": 0.2}),
        "h[a]": _record("h", width=1.0),
        "h[b]": _record("h", width=1.0),  # the same value twice: no sweep
        "u": _record("u"),
    }
    found = front.sweeps(records, list(records))
    assert ("g", "steps", [("g[s1]", 1.0), ("g[s2]", 2.0), ("g[s5]", 5.0)]) in found
    # g and g[b2] differ in one number, the nested schedule.beta, and in nothing else
    assert ("g", "schedule.beta", [("g", 0.1), ("g[b2]", 0.2)]) in found
    assert len(found) == 2


def _rows():
    """Three variants of g (steps 1, 2, 5) with K = 1 on two problems: raw rows (refiner
    none) and IPOPT rows; sampling 0.01 s per candidate."""
    # (generator, instance, v_before, success, objective, solve time)
    spec = [("g[s1]", 0, 1.0, True, 2.0, 0.50), ("g[s1]", 1, 1.0, False, np.nan, 0.90),
            ("g[s2]", 0, 0.0, True, 1.0, 0.30), ("g[s2]", 1, 1.0, True, 3.0, 0.40),
            ("g[s5]", 0, 0.0, True, 1.0, 0.20), ("g[s5]", 1, 0.0, True, 3.3, 0.25)]
    out = {k: [] for k in ("model_seed", "instance", "generator", "refiner", "sample",
                           "v_before", "success", "solve_time_s", "iterations", "objective",
                           "sample_time_s")}
    for name, i, v, ok, j, t in spec:
        for refiner in ("none", "ipopt"):
            raw = refiner == "none"
            values = (0, i, name, refiner, 0, v, (v < 1e-3) if raw else ok,
                      0.0 if raw else t, 0, j, 0.01)
            for key, value in zip(out, values, strict=True):
                out[key].append(value)
    arrays = {k: np.array(v) for k, v in out.items()}
    return Rows(**arrays, raw=arrays["refiner"] == "none")


def test_the_front_by_hand():
    generators = ["g[s1]", "g[s2]", "g[s5]"]
    records = {name: _record("g", sampler="ddim", steps=int(name[3]))
               for name in generators}
    manifest = Manifest(config=RunConfig(problem="tabletop", generators=generators,
                                         refiners=["ipopt"]),
                        run_id="hand", command="", generators=generators,
                        skipped_generators={}, versions={}, machine={}, git_commit="",
                        started="", plugins={"generator": records})
    rows = _rows()
    [entry] = front.front(manifest, rows, curves(rows, generators, ["ipopt"]), 1e-3)
    assert (entry["plugin"], entry["setting"], entry["refiner"]) == ("g", "steps", "ipopt")
    points = {p["generator"]: p for p in entry["points"]}
    assert [p["value"] for p in entry["points"]] == [1.0, 2.0, 5.0]
    # raw feasible: candidates with V < 1e-3, per mille
    assert [points[g]["feasible_permille"] for g in generators] == [0.0, 500.0, 1000.0]
    assert [points[g]["success"] for g in generators] == [0.5, 1.0, 1.0]
    # best found: instance 0 -> 1.0, instance 1 -> 3.0; gaps over the successes
    assert points["g[s1]"]["gap_mean"] == pytest.approx((2.0 - 1.0) / 1.0)
    assert points["g[s2]"]["gap_mean"] == pytest.approx(0.0)
    assert points["g[s5]"]["gap_mean"] == pytest.approx((3.3 - 3.0) / 3.0 / 2)
    # median of sampling + the one solve
    assert points["g[s1]"]["wall_median"] == pytest.approx(np.median([0.51, 0.91]))
    assert points["g[s2]"]["wall_median"] == pytest.approx(np.median([0.31, 0.41]))
    assert points["g[s5]"]["wall_median"] == pytest.approx(np.median([0.21, 0.26]))
    assert points["g[s1]"]["sample_ms"] == pytest.approx(10.0)
    # s1 is dominated by s2 (better in all three); s2 (smaller gap) and s5 (faster: 0.235 s
    # against 0.36 s median) trade gap for time: both on the front
    assert [points[g]["on_front"] for g in generators] == [False, True, True]
    [(title, header, cells)] = front.front_tables([entry])
    assert title.startswith("Table 6: the quality-latency front of g over steps")
    assert [c[-1] for c in cells] == ["", "*", "*"] and len(cells[0]) == len(header)


def test_pareto_dominance_treats_gaps_of_one_optimum_as_equal():
    # the same success and a gap that differs in the solver's last digits: the faster wins
    points = [(1.0, 0.05, 0.2), (1.0, 0.05 + 1e-11, 0.1)]
    assert front._dominated(points[0], points)
    assert not front._dominated(points[1], points)
    # a larger gap beyond the tie is a real trade-off against time
    points = [(1.0, 0.05, 0.2), (1.0, 0.06, 0.1)]
    assert not any(front._dominated(p, points) for p in points)
    # no gap (nothing succeeded: inf) is worse than any gap
    points = [(0.0, float("inf"), 0.1), (0.5, 0.1, 0.1)]
    assert front._dominated(points[0], points) and not front._dominated(points[1], points)


def test_a_leaderboard_page_adds_the_front_of_a_sweep_run_of_its_problem(tmp_path):
    """bench leaderboard with a test run and a run that holds a sweep (here polish steps 2 and
    5 on uniform starts) of the same problem: one page, the first run's, with the sweep's
    Table 6 (its title naming the run) and its figure, in the markdown and the HTML page."""
    from tests.conftest import finished_run, run_bench
    from tests.test_leaderboard_dirty import record_commit

    tiny = ["--problem", "tabletop", "--set", "horizon=20", "--refiner", "ipopt",
            "--problems", "2", "--per-problem", "2", "--workers", "1", "--no-plots"]
    runs = tmp_path / "runs"
    test = record_commit(finished_run(runs, "tiny", "--generator", "uniform", *tiny))
    swept = record_commit(finished_run(
        runs, "tiny-front", "--generator", "uniform", "polished[p2]", "polished[p5]",
        "--generator-set", "polished[p2].polish_steps=2",
        "--generator-set", "polished[p5].polish_steps=5", *tiny))
    out = tmp_path / "boards"
    result = run_bench("leaderboard", "--run", str(test), "--run", str(swept), "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in out.glob("*.md")) == ["tabletop.md"]
    page = (out / "tabletop.md").read_text()
    assert "quality-latency front of polished over polish_steps" in page
    assert "from run tiny-front" in page and "run `tiny-front`" in page
    assert "| polished[p2] | 2 |" in page and "| polished[p5] | 5 |" in page
    assert "img/tabletop-front.png" in page and (out / "img" / "tabletop-front.png").is_file()
    assert "quality-latency front of polished" in (out / "tabletop.html").read_text()
    # the test run alone: no front on its page
    alone = run_bench("leaderboard", "--run", str(test), "--out", str(tmp_path / "b2"))
    assert alone.returncode == 0, alone.stderr
    assert "quality-latency front" not in (tmp_path / "b2" / "tabletop.md").read_text()
