"""`bench run`: rows, resumability, honest failure rows, tables derived from the rows."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from bench.reporting import table_text, tables
from bench.running.runner import RunEvents
from bench.running.store import read_results
from tests.conftest import run_bench
from tests.test_leaderboard_dirty import record_commit

COLUMNS = {"run_id", "problem", "model_seed", "instance", "generator", "refiner", "sample",
           "row_seed", "y", "x0", "v_before", "status", "success", "message", "solve_time_s",
           "setup_time_s", "iterations", "objective", "v_after", "x"}
TINY = ["--problem", "tabletop", "--set", "horizon=20", "--generator", "uniform",
        "--problems", "3", "--per-problem", "3", "--workers", "1", "--no-plots"]


class Heard(RunEvents):
    """A run's events, kept: the warnings and the draws."""

    def __init__(self, warnings: list[str] | None = None,
                 draws: list[tuple[str, int, int]] | None = None) -> None:
        self.warnings = warnings if warnings is not None else []
        self.draws = draws if draws is not None else []

    def drew(self, label: str, drawn: int, to_draw: int) -> None:
        self.draws.append((label, drawn, to_draw))

    def warning(self, message: str) -> None:
        self.warnings.append(message)


def _rows(run_dir: Path) -> list[tuple]:
    table = pq.read_table(run_dir / "results.parquet").drop_columns(
        ["run_id", "solve_time_s", "setup_time_s", "sample_time_s"])
    return sorted(zip(*[table[c].to_pylist() for c in table.column_names], strict=True),
                  key=lambda r: json.dumps(r[:6], default=str))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    result = run_bench("run", *TINY, "--out", str(out), "--run-id", "whole")
    assert result.returncode == 0, result.stderr
    return out / "whole"


def test_rows_hold_every_column(uninterrupted):
    table = pq.read_table(uninterrupted / "results.parquet")
    assert COLUMNS <= set(table.column_names)
    assert table.num_rows == 3 * 3 * 2  # problems x samples x (none, ipopt)
    rows = {c: table[c].to_pylist() for c in ("refiner", "v_before", "v_after", "success")}
    for refiner, before, after, success in zip(*rows.values(), strict=True):
        if refiner == "none":
            assert before == pytest.approx(after) and success == (before < 1e-3)
    manifest = json.loads((uninterrupted / "manifest.json").read_text())
    for key in ("config", "versions", "machine", "git_commit", "started", "finished"):
        assert manifest[key]
    tables_md = (uninterrupted / "tables.md").read_text()
    assert tables_md.startswith("**Which warm start for tabletop:**") and "\n### Table 1:" in tables_md


def test_the_manifest_records_what_each_plugin_ran_with(uninterrupted):
    """Every setting, defaults included, not only those typed (issue 39); where the plugin
    came from; an identity refiner and each time limit, which reporting reads from here."""
    from bench.reporting.report import time_limits
    from bench.running.store import read_manifest

    manifest = read_manifest(uninterrupted)
    assert manifest.config.refiner_settings == {}  # nothing typed
    ipopt = manifest.plugins["refiner"]["ipopt"]
    assert (ipopt.plugin, ipopt.distribution, ipopt.identity) == ("ipopt", "trajbench", False)
    assert ipopt.settings["linear_solver"] == "mumps" and ipopt.time_limit_s == 10.0
    assert manifest.plugins["refiner"]["none"].identity
    assert set(manifest.plugins["generator"]) == {"uniform"}
    manifest.plugins["refiner"]["ipopt"].time_limit_s = None  # read from the record: none
    assert time_limits(manifest) == {"none": 10.0, "ipopt": math.inf}
    manifest.plugins = {}  # a run that predates the records: the refiner is asked
    assert time_limits(manifest)["ipopt"] == 10.0


def test_a_plugin_records_the_settings_it_resolves_and_its_libraries():
    """``guided`` with nothing typed samples two-car with its tuned sampler: the record says
    so (a default run recorded ``{}``); a composite records its base's resolved settings;
    a refiner's solver library is in its record and the run's versions."""
    from bench import registry
    from bench.running.config import RunConfig
    from bench.running.plan import generator_records, libraries, refiner_record

    problem = registry.create_problem("twocar")
    config = RunConfig(problem="twocar", generators=["guided", "polished"])
    records = generator_records(config, problem, {"guided": [], "polished": []})
    guided = records["guided"].settings
    assert (guided["sampler"], guided["steps"], guided["guidance_step"]) == ("dpm", 20, 0.0)
    assert records["guided"].libraries.keys() == {"diffusers"}
    assert records["polished"].settings["base_settings"] == {}  # uniform: nothing to resolve
    sqp = refiner_record("sqp", registry.plugin_class("refiner", "sqp")(), problem)
    assert sqp.libraries.keys() == {"osqp"} and sqp.settings["qp_backend"] == "osqp"
    assert "osqp" in libraries({"refiner": {"sqp": sqp}})


def test_parts_are_refined_problem_by_problem(uninterrupted):
    """Every generator x refiner pair of a problem before the next problem, so the progress
    bar's rate (and its ETA) mixes the slow pairs with the fast ones from the start."""
    expected = [(refiner, i) for i in range(3) for refiner in ("none", "ipopt")]
    written = {(p.stem.split("-")[-2], int(p.stem.split("-")[-1])): p.stat().st_mtime_ns
               for p in (uninterrupted / "parts").glob("*.parquet")}
    assert sorted(written) == sorted(expected)
    # File times tick coarsely (a few ms on Linux): two parts written within one tick share a
    # time and say nothing of their order, so only strictly earlier writes are compared.
    for a, b in itertools.combinations(expected, 2):
        assert written[a] <= written[b], f"{b} written before {a}"


def test_results_are_written_in_the_order_submitted_when_they_end_together():
    """``wait`` gives the futures that ended within one poll as a set; iterated as such, two
    parts ending together were written in either order (CI saw (none, 1) before (ipopt, 0))."""
    from concurrent.futures import Future

    from bench.running.supervision import _run_plain

    class Done:  # every future has ended by the time wait() looks
        def submit(self, fn, *args):
            future: Future = Future()
            future.set_result(fn(*args))
            return future

    keys = list(range(64))
    seen: list[int] = []
    _run_plain(Done(), list(keys), lambda key, skip: ((lambda k: k * k), (key,)),
               lambda key, result: seen.append(key) or None, limit=len(keys))
    assert seen == keys


def test_a_name_given_twice_runs_once_with_a_warning(tmp_path):
    args = [*TINY[:TINY.index("uniform") + 1], "uniform", *TINY[TINY.index("uniform") + 1:]]
    result = run_bench("run", *args, "--refiner", "ipopt", "ipopt", "--problems", "1",
                       "--per-problem", "1", "--out", str(tmp_path), "--run-id", "twice")
    assert result.returncode == 0, result.stderr
    assert "--generator names 'uniform' 2 times; it runs once" in result.stderr
    assert "--refiner names 'ipopt' 2 times; it runs once" in result.stderr
    rows = pq.read_table(tmp_path / "twice" / "results.parquet")
    assert rows.num_rows == 2  # one sample, refiners none and ipopt
    config = tmp_path / "twice.toml"  # the same from a config file, which names the file
    config.write_text('problem = "tabletop"\nproblem_settings = { horizon = 20 }\n'
                      'generators = ["uniform", "uniform", "uniform"]\nrefiners = ["none"]\n'
                      'problems = 1\nper_problem = 1\n')
    result = run_bench("run", "--config", str(config), "--workers", "1", "--no-plots",
                       "--out", str(tmp_path), "--run-id", "twice-config")
    assert result.returncode == 0, result.stderr
    assert f"'generators' in {config} names 'uniform' 3 times; it runs once" in result.stderr
    assert "refiners" not in result.stderr.split("warning:", 1)[-1].split("\n")[0]
    from bench.running.config import make_config
    assert make_config({"problem": "tabletop", "seeds": [2, 0, 2]}).model_seeds == [2, 0]
    assert pq.read_table(tmp_path / "twice-config" / "results.parquet").num_rows == 1


def test_each_row_can_be_reproduced_alone(uninterrupted):
    from bench.registry import create_problem, plugin_class

    table = pq.read_table(uninterrupted / "results.parquet")
    problem = create_problem("tabletop", {"horizon": 20})
    ipopt = plugin_class("refiner", "ipopt")()
    row = next(r for r in table.to_pylist() if r["refiner"] == "ipopt" and r["success"])
    again = ipopt.refine(problem, np.array(row["y"]), np.array(row["x0"]))
    assert again.status == row["status"]
    assert again.objective == pytest.approx(row["objective"], rel=1e-9)


def test_killed_run_resumes_to_the_same_rows(uninterrupted, tmp_path):
    args = ["-m", "bench", "run", *TINY, "--out", str(tmp_path), "--run-id", "killed"]
    proc = subprocess.Popen([sys.executable, *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    parts = tmp_path / "killed" / "parts"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(parts.glob("*ipopt*.parquet"))) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "killed" / "results.parquet").exists(), "killed too late"
    done_before = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.parquet")}
    again = run_bench("run", "--resume", str(tmp_path / "killed"), "--workers", "1",
                      "--no-plots")
    assert again.returncode == 0, again.stderr
    for name, mtime in done_before.items():
        assert (parts / name).stat().st_mtime_ns == mtime, f"{name} was redone"
    assert _rows(tmp_path / "killed") == _rows(uninterrupted)


FLAKY = '''
import time
import numpy as np
from bench.refiner import Refiner, SolverOutcome

class Flaky(Refiner):
    """Raises on sample 1, hangs on sample 2, returns garbage on sample 3."""
    name = "flaky"
    description = "test refiner that misbehaves"
    calls = 0

    def build(self, problem):
        return None

    def solve(self, problem, built, y, x0):
        Flaky.calls += 1
        which = (Flaky.calls - 1) % 4
        if which == 1:
            raise RuntimeError("flaky refiner exploded")
        if which == 2:
            time.sleep(60)
        if which == 3:
            return SolverOutcome(x=np.full(problem.n + 3, np.nan), status="converged",
                                 message="garbage", iterations=1, solve_time_s=0.0)
        return SolverOutcome(x=x0, status="converged", message="ok", iterations=1,
                             solve_time_s=0.001)
'''


def test_misbehaving_refiner_becomes_rows(tmp_path):
    plugin = tmp_path / "plugin"
    plugin.mkdir()
    dist = plugin / "flaky_refiner-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: flaky-refiner\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[bench.refiners]\nflaky = flaky_refiner:Flaky\n")
    (plugin / "flaky_refiner.py").write_text(textwrap.dedent(FLAKY))
    result = run_bench("run", "--problem", "tabletop", "--set", "horizon=20", "--generator",
                       "uniform", "--refiner", "flaky", "--problems", "1", "--per-problem", "4",
                       "--workers", "1", "--no-plots", "--refiner-set", "flaky.time_limit_s=0.5",
                       "--out", str(tmp_path / "runs"), "--run-id", "r",
                       env={"PYTHONPATH": str(plugin)}, timeout=120)
    assert result.returncode == 0, result.stderr
    _, table = read_results(tmp_path / "runs" / "r")
    rows = [r for r in table.to_pylist() if r["refiner"] == "flaky"]
    statuses = [r["status"] for r in sorted(rows, key=lambda r: r["sample"])]
    assert statuses == ["converged", "error", "time_limit", "error"]
    by_sample = {r["sample"]: r for r in rows}
    assert "exploded" in by_sample[1]["message"]
    assert "shape" in by_sample[3]["message"]
    # the "none" rows are intact
    assert len([r for r in table.to_pylist() if r["refiner"] == "none"]) == 4


def test_bad_run_input_is_one_line(tmp_path):
    cases = [
        (["run", "--problem", "tabletop", "--generator", "unifrom"], "did you mean 'uniform'"),
        (["run", "--problem", "tabletop", "--refiner", "ipop"], "did you mean 'ipopt'"),
        (["run", "--problem", "tabletop", "--problems", "0"], "problems"),
        (["run", "--resume", str(tmp_path)], "not a benchmark run"),
        (["run", "--problem", "tabletop", "--config", str(tmp_path / "none.toml")],
         "does not exist"),
        (["plot", str(tmp_path)], "neither a benchmark run"),
    ]
    for args, words in cases:
        result = run_bench(*args)
        assert result.returncode == 2, (args, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (args, result.stderr)


def test_config_file_with_cli_override(tmp_path):
    config = tmp_path / "run.toml"
    config.write_text(textwrap.dedent("""\
        problem = "tabletop"
        problem_settings = { horizon = 20 }
        generators = ["uniform"]
        refiners = ["none"]
        problems = 2
        per_problem = 5
        """))
    result = run_bench("run", "--config", str(config), "--per-problem", "2", "--workers", "1",
                       "--no-plots", "--out", str(tmp_path / "runs"), "--run-id", "c")
    assert result.returncode == 0, result.stderr
    _, table = read_results(tmp_path / "runs" / "c")
    assert table.num_rows == 2 * 2
    bad = tmp_path / "bad.toml"
    bad.write_text('problem = "tabletop"\nno_such_option = 1\n')
    result = run_bench("run", "--config", str(bad))
    assert result.returncode == 2 and "no_such_option" in result.stderr


GOLDEN_TABLE1 = """\
### Table 1: constraint violation V before refinement (feasible when V < 0.001; per mille)

| rank | generator | samples | V mean +- std | V 25% quantile | feasible (per mille) | feasible 95% CI (problems) | feasible across model seeds (mean +- 95% t) | non-finite | sampling ms / candidate |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| 1 | good | 4 | 0.50 +- 0.50 | 0.00 | 500.0 | [500.0, 500.0] | - | 0 | 2.50 |
| 2 | bad | 4 | inf +- - | 2.00 | 0.0 | [0.0, 0.0] | - | 1 | - |

### Table 1b: V before refinement by constraint family: mean V (share of samples where the family holds, V < 0.001)

| generator | goal | obstacles |
| --- | --- | --- |
| good | 0.25 (75.0%) | 0.25 (75.0%) |
| bad | inf (0.0%) | inf (25.0%) |
"""


def test_markdown_layout_is_stable():
    v = np.array([0, 1, 0, 1, 2, 2, 3, np.inf])
    goal = np.array([0, 1, 0, 0, 1, 1, 3, np.inf])
    rows = tables.Rows(
        model_seed=np.zeros(8, int), instance=np.array([0, 0, 1, 1] * 2),
        generator=np.array(["good"] * 4 + ["bad"] * 4), refiner=np.array(["none"] * 8),
        sample=np.array([0, 1] * 4), v_before=v,
        success=np.array([1, 0, 1, 0, 0, 0, 0, 0], bool), solve_time_s=np.zeros(8),
        iterations=np.zeros(8, int), objective=np.full(8, np.nan),
        sample_time_s=np.array([2e-3, 3e-3, 2e-3, 3e-3] + [np.nan] * 4),
        families={"goal": goal, "obstacles": np.array([0, 0, 0, 1, 1, 1, 0, np.inf])})
    built = table_text.all_tables(rows, ["bad", "good"], ["none"], 1e-3)
    assert table_text.render_markdown(built) == GOLDEN_TABLE1


GOLDEN_TABLE2B = """\
### Table 2b: refinement success by the start's V before refinement: success % (starts) in each range of V

| generator | refiner | V < 0.001 (feasible) | 0.001 <= V < 0.1 | 0.1 <= V < 1 | 1 <= V < 10 | 10 <= V < 100 | V >= 100 or non-finite |
| --- | --- | --- | --- | --- | --- | --- | --- |
| a | ipopt | 100.0 (2) | 50.0 (2) | - | - | - | - |
| b | ipopt | - | - | 100.0 (1) | 0.0 (1) | 0.0 (1) | 0.0 (1) |
"""


def test_success_by_the_starts_violation():
    """Table 2b puts each refined row in the decade of its start's V (inf and NaN in the last
    range), in Table 2's order (a: 3 of 4 solved, before b: 1 of 4)."""
    v = np.array([0.0, 5e-4, 1e-3, 0.05, 0.5, 9.99, 10.0, np.inf])
    rows = tables.Rows(
        model_seed=np.zeros(8, int), instance=np.array([0, 0, 1, 1] * 2),
        generator=np.array(["b"] * 4 + ["a"] * 4)[[4, 5, 6, 7, 0, 1, 2, 3]],
        refiner=np.array(["ipopt"] * 8), sample=np.array([0, 1] * 4), v_before=v,
        success=np.array([1, 1, 1, 0, 1, 0, 0, 0], bool), solve_time_s=np.ones(8),
        iterations=np.zeros(8, int), objective=np.ones(8))
    [table2b] = [t for t in table_text.all_tables(rows, ["b", "a"], ["ipopt"], 1e-3)
                 if t[0].startswith("Table 2b")]
    assert table_text.markdown_table(*table2b) == GOLDEN_TABLE2B
    with_nan = tables.Rows(**{**rows.__dict__, "v_before": np.where(v == np.inf, np.nan, v)})
    [b] = [r for r in tables.table2_by_violation(with_nan, ["b"], ["ipopt"], 1e-3)]
    assert b["bins"][-1] == (1, 0.0)  # a NaN start counted, as the last range says


GOLDEN_TABLE2C = """\
### Table 2c: why refinement fails: failed attempts by the solver's status (converged, V >= 0.001: the solver's tolerance met, not the benchmark's)

| generator | refiner | attempts | failed | infeasible | time_limit | converged, V >= 0.001 | stalled |
| --- | --- | --- | --- | --- | --- | --- | --- |
| a | ipopt | 4 | 1 (25.0%) | 0 | 1 | 0 | 0 |
| b | ipopt | 4 | 3 (75.0%) | 1 | 0 | 1 | 1 |
"""


def test_failures_by_status():
    """Table 2c counts each pair's failed attempts by status, in Table 2's order, with a
    column only for a status some failure has (a plugin's own status last) and a converged
    row that failed the benchmark's tolerance as such; a solved row's status is not counted."""
    rows = tables.Rows(
        model_seed=np.zeros(8, int), instance=np.array([0, 0, 1, 1] * 2),
        generator=np.array(["a"] * 4 + ["b"] * 4), refiner=np.array(["ipopt"] * 8),
        sample=np.array([0, 1] * 4), v_before=np.ones(8),
        success=np.array([1, 1, 1, 0, 1, 0, 0, 0], bool), solve_time_s=np.ones(8),
        iterations=np.zeros(8, int), objective=np.ones(8),
        status=np.array(["converged", "converged", "converged", "time_limit",
                         "converged", "infeasible", "converged", "stalled"]))
    [table2c] = [t for t in table_text.all_tables(rows, ["b", "a"], ["ipopt"], 1e-3)
                 if t[0].startswith("Table 2c")]
    assert table_text.markdown_table(*table2c) == GOLDEN_TABLE2C


def test_rows_split_v_by_constraint_family_and_time_the_sampling(uninterrupted):
    """Every row carries V before refinement per family (they add up to v_before) and the
    sampling time per candidate; Table 1b and the time columns come from them."""
    table = pq.read_table(uninterrupted / "results.parquet")
    families = [c for c in table.column_names if c.startswith("v_before:")]
    assert families == ["v_before:obstacles", "v_before:goal"]
    total = sum(np.asarray(table[c].to_numpy()) for c in families)
    np.testing.assert_allclose(total, table["v_before"].to_numpy(), rtol=1e-9)
    seconds = table["sample_time_s"].to_numpy()
    assert np.all(seconds > 0) and np.all(np.isfinite(seconds))
    text = (uninterrupted / "tables.md").read_text()
    assert "### Table 1b:" in text and "| uniform |" in text
    assert "median sampling + solve" in text


def test_leaderboard_and_plots_from_a_run(uninterrupted, tmp_path):
    result = run_bench("plot", str(uninterrupted))
    assert result.returncode == 0, result.stderr
    for name in ("trajectories.png", "violation_ecdf.png", "mu_gt.png"):
        assert (uninterrupted / "plots" / name).read_bytes()[:4] == b"\x89PNG"
    out = tmp_path / "boards"
    record_commit(uninterrupted)  # a clean tree's commit, whether or not this checkout is clean
    result = run_bench("leaderboard", "--results", str(uninterrupted.parent), "--out", str(out))
    assert result.returncode == 0, result.stderr
    page = (out / "tabletop.md").read_text()
    assert page.startswith("# Leaderboard: tabletop")
    for words in ("trajbench", "libraries:", "command:", "### Table 1:", "### Table 2:",
                  "img/tabletop-mu_gt.png", "**Which warm start for tabletop:** `uniform` with "
                  "`ipopt`"):
        assert words in page
    assert (out / "img" / "tabletop-trajectories.png").exists()


def test_leaderboard_states_whether_the_papers_effect_shows():
    """The diffusion plugin adds the line through Generator.report_sections; the core only
    asks each generator of the run."""
    from bench.registry import plugin_class

    effect = plugin_class("generator", "constrained").report_sections

    def row(name, feasible, q25):
        return {"generator": name, "feasible_permille": feasible, "v_q25": q25}

    [shown] = effect([row("constrained", 5.0, 0.1), row("ddpm", 1.0, 0.2)])
    assert "effect shown" in shown and "constrained vs ddpm" in shown
    assert "NOT shown" in effect([row("constrained", 5.0, 0.3), row("ddpm", 1.0, 0.2)])[0]
    # over a quarter feasible for both: the quantile ties at 0 and the feasible ratio decides
    # (the quadrotor's leaderboard said NOT shown for 630 against 470 per mille)
    [tied] = effect([row("constrained", 630.0, 0.0), row("ddpm", 470.0, 0.0)])
    assert "effect shown" in tied and "tied on the quantile" in tied
    assert "NOT shown" in effect([row("constrained", 400.0, 0.0), row("ddpm", 470.0, 0.0)])[0]
    assert "NOT shown" in effect([row("constrained", 0.0, 0.0), row("ddpm", 0.0, 0.0)])[0]
    assert effect([row("uniform", 0.0, 30.0)]) == []
    for name in ("uniform", "ddpm"):  # only the constraint-aware model says anything
        assert plugin_class("generator", name).report_sections(
            [row("constrained", 5.0, 0.1), row("ddpm", 1.0, 0.2)]) == []


def test_across_model_seeds_is_the_mean_and_the_95_t_half_width():
    """The Tables' "across model seeds (mean +- 95% t)" column: the mean of the per-seed
    figures and the half-width of their 95% t-interval (scipy's), not their standard
    deviation. The two-car leaderboard's seeds 884 / 928 / 862 per mille read 891.3 +- 83.5."""
    from scipy import stats

    from bench.reporting.tables import Rows, across_models, feasible_permille

    feasible = {0: 884, 1: 928, 2: 862}
    v = np.concatenate([np.r_[np.zeros(k), np.ones(1000 - k)] for k in feasible.values()])
    seed = np.repeat(list(feasible), 1000)
    n = len(v)
    rows = Rows(model_seed=seed, instance=np.arange(n) % 100, generator=np.full(n, "g"),
                refiner=np.full(n, "none"), sample=np.arange(n), v_before=v,
                success=np.zeros(n, bool), solve_time_s=np.zeros(n), iterations=np.zeros(n),
                objective=np.zeros(n))
    mean, half = across_models(rows, feasible_permille(1e-3))
    values = list(feasible.values())
    low, high = stats.t.interval(0.95, len(values) - 1, loc=np.mean(values),
                                 scale=stats.sem(values))
    assert mean == pytest.approx(np.mean(values))
    assert half == pytest.approx((high - low) / 2, rel=1e-3)  # _T95 holds t to 3 decimals
    assert f"{mean:.1f} +- {half:.1f}" == "891.3 +- 83.5"
    assert half > 2 * np.std(values, ddof=1)  # with 3 seeds it is no standard deviation
    assert across_models(rows.where(seed == 0), feasible_permille(1e-3)) is None


def test_the_papers_effect_across_seeds_is_a_welch_interval():
    """With 3 model seeds a side, the verdict follows the 95% Welch interval of the
    difference (here checked against scipy's own Welch t-test), not the pooled figures."""
    from scipy import stats

    from bench.registry import plugin_class
    from bench.stats import difference_ci

    a, b = [60.0, 75.0, 70.0], [40.0, 65.0, 50.0]
    diff, low, high = difference_ci(a, b)
    test = stats.ttest_ind(a, b, equal_var=False)
    ci = test.confidence_interval(0.95)
    assert diff == pytest.approx(np.mean(a) - np.mean(b))
    assert (low, high) == pytest.approx((ci.low, ci.high))
    assert difference_ci([1.0], b) is None

    def row(name, feasible, q25):
        return {"generator": name, "feasible_permille": float(np.mean(feasible)),
                "v_q25": float(np.mean(q25)),
                "by_model": {"feasible_permille": dict(enumerate(feasible)),
                             "v_q25": dict(enumerate(q25)), "v_mean": dict(enumerate(q25))}}

    effect = plugin_class("generator", "constrained").report_sections
    clear = effect([row("constrained", [60, 62, 61], [0.1, 0.11, 0.12]),
                    row("ddpm", [40, 41, 42], [0.3, 0.31, 0.32])])
    assert "effect shown" in clear[0] and "constrained better" in clear[1]
    assert "3 vs 3 model seeds" in clear[1]
    # pooled means favour constrained, but one seed of ddpm is as good: not shown
    noisy = effect([row("constrained", [60, 20, 61], [0.1, 0.5, 0.12]),
                    row("ddpm", [40, 55, 5], [0.3, 0.05, 0.32])])
    assert "NOT shown" in noisy[0] and "beyond the seeds' spread" in noisy[1]


def test_model_seeds_run_each_trained_model_and_a_model_free_generator_once(tmp_path):
    """--seeds 0 1 with a '{seed}' checkpoint: ddpm runs both models (Table 1's 'across
    models' column is filled for it), uniform, which has no model, runs once."""
    import shutil

    from tests.e2e import PINNED

    for seed in (0, 1):
        for suffix in (".safetensors", ".json"):
            shutil.copy(PINNED.with_suffix(suffix), tmp_path / f"model-{seed}{suffix}")
    result = run_bench("run", "--problem", "tabletop", "--set", "horizon=10",
                       "--generator", "uniform", "ddpm", "--generator-set",
                       f"ddpm.checkpoint={tmp_path / 'model-{seed}.safetensors'}",
                       "--generator-set", "ddpm.steps=5", "--seeds", "0", "1",
                       "--refiner", "none", "--problems", "2", "--per-problem", "2",
                       "--workers", "1", "--no-plots", "--out", str(tmp_path), "--run-id", "s")
    assert result.returncode == 0, result.stderr
    table = pq.read_table(tmp_path / "s" / "results.parquet")
    seeds = {(g, s) for g, s in zip(table["generator"].to_pylist(),
                                    table["model_seed"].to_pylist(), strict=True)}
    assert seeds == {("uniform", 0), ("ddpm", 0), ("ddpm", 1)}
    rows = {line.split("|")[2].strip(): line for line in
            (tmp_path / "s" / "tables.md").read_text().splitlines()
            if line.startswith("| ") and "Table" not in line}
    assert " +- " in rows["ddpm"].split("|")[8] and rows["uniform"].split("|")[8].strip() == "-"


def test_a_resume_reads_relative_paths_from_the_folder_the_run_started_in(tmp_path):
    """`--generator-set knn.data=data` names a folder relative to where the run started; a
    resume from elsewhere read it from there (a missing dataset, or another one of that
    name), and now reads it from the start folder, saying so."""
    from bench.registry import create_problem
    from tests.test_knn import hand_made_dataset

    problem = create_problem("tabletop", {"horizon": 20})
    start, elsewhere = tmp_path / "start", tmp_path / "elsewhere"
    elsewhere.mkdir()
    ys = problem.sample_params(np.random.default_rng(0), 3)
    hand_made_dataset(start / "data", problem, ys, [[(1.0, 0.1 * p)] for p in range(3)])
    args = ["run", *TINY[:TINY.index("uniform")], "knn", *TINY[TINY.index("uniform") + 1:],
            "--generator-set", "knn.data=data", "--refiner", "none", "--problems", "2",
            "--per-problem", "2", "--out", "results", "--run-id", "r"]
    first = run_bench(*args, cwd=str(start))
    assert first.returncode == 0, first.stderr
    run_dir = start / "results" / "r"
    rows = _rows(run_dir)
    for name in ("parts", "candidates"):  # as if killed before drawing: all to do again
        for file in (run_dir / name).iterdir():
            file.unlink()
    (run_dir / "results.parquet").unlink()
    again = run_bench("run", "--resume", str(Path("..") / "start" / "results" / "r"),
                      "--workers", "1", "--no-plots", cwd=str(elsewhere))
    assert again.returncode == 0, again.stderr
    assert f"resuming in {start}, the folder the run was started from" in again.stderr
    assert _rows(run_dir) == rows
    assert not (elsewhere / "results").exists()
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["cwd"] == str(start)
    manifest["cwd"] = str(tmp_path / "moved-away")  # the run folder copied to another machine
    (run_dir / "manifest.json").write_text(json.dumps(manifest))
    (run_dir / "results.parquet").unlink()
    moved = run_bench("run", "--resume", str(run_dir), "--workers", "1", "--no-plots",
                      cwd=str(start))
    assert moved.returncode == 0, moved.stderr
    assert (f"the folder this run was started from ({tmp_path / 'moved-away'}) is not here; "
            f"relative paths in its settings are read from {start}") in moved.stderr


def test_the_manifest_keeps_every_session_of_a_resumed_run(tmp_path, monkeypatch):
    """A run stopped and resumed recorded only the resuming session's wall time and the first
    commit (the two-car solver page: 2 h 22 min of its solves missing from its 'wall'). Each
    session is kept now, an interrupted one too, and the page's header lists them."""
    from bench.reporting.report import provenance, run_report
    from bench.running import runner, store
    from bench.running.config import make_config
    from bench.running.execution import ExecutionSettings

    config = make_config({"problem": "tabletop", "problem_settings": {"horizon": 10},
                          "generators": ["uniform"], "refiners": ["none"], "problems": 2,
                          "per_problem": 2, "out": str(tmp_path), "run_id": "r"})
    real = runner.Run.draw

    def stopped(*args, **kwargs):
        time.sleep(0.2)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner.Run, "draw", stopped)
    with pytest.raises(KeyboardInterrupt):
        runner.run(config, ExecutionSettings(workers=1))
    first = store.read_manifest(tmp_path / "r")
    assert [s.finished for s in first.sessions] == [False]
    assert first.sessions[0].wall_s >= 0.2 and first.wall_s == first.sessions[0].wall_s
    monkeypatch.setattr(runner.Run, "draw", real)
    runner.run(config, ExecutionSettings(workers=1), resume_dir=tmp_path / "r")
    manifest = store.read_manifest(tmp_path / "r")
    assert [s.finished for s in manifest.sessions] == [False, True]
    assert manifest.wall_s == pytest.approx(sum(s.wall_s for s in manifest.sessions))
    assert manifest.finished and manifest.rows == 4
    header = provenance(run_report(tmp_path / "r"))[0]
    assert " s wall in 2 sessions: " in header and "(interrupted)" in header
    said: list[str] = []  # a finished run resumed again is left as it was
    runner.run(config, ExecutionSettings(workers=1), resume_dir=tmp_path / "r",
               events=Heard(warnings=said))
    assert store.read_manifest(tmp_path / "r") == manifest
    assert any("nothing to resume" in line for line in said)
    keys = ["instance", "sample", "generator", "refiner", "status", "x"]
    rows = pq.read_table(tmp_path / "r" / "results.parquet").select(keys).to_pylist()
    part = sorted((tmp_path / "r" / "parts").glob("*.parquet"))[0]
    for damaged in (part, tmp_path / "r" / "results.parquet"):  # a finished run, damaged
        damaged.write_bytes(damaged.read_bytes()[:40])
        said.clear()
        runner.run(config, ExecutionSettings(workers=1), resume_dir=tmp_path / "r",
                   events=Heard(warnings=said))
        assert not any("nothing to resume" in line for line in said)
        assert (f"{part} is unreadable" in " ".join(said)) == (damaged == part)
        again = pq.read_table(tmp_path / "r" / "results.parquet").select(keys).to_pylist()
        assert again == rows  # the damaged file made again, the same rows
    assert len(store.read_manifest(tmp_path / "r").sessions) == 4


def test_an_interrupted_draw_resumes_at_the_instance_where_it_stopped(tmp_path, monkeypatch):
    """Candidates were written only once a generator had drawn every instance, so stopping a
    run while DDPM-500 sampled (minutes per model) lost the whole draw. The instances drawn
    so far are now kept every PARTIAL_EVERY_S seconds and a resume draws only the rest, the
    same candidates as a draw that was never stopped (one seed per instance)."""
    from bench import seeds
    from bench.registry import create, create_problem
    from bench.running import drawing
    from bench.running.config import make_config

    problem = create_problem("tabletop", {"horizon": 10})
    config = make_config({"problem": "tabletop", "problems": 5, "per_problem": 3})
    y = seeds.held_out_params(problem, config.seed, config.problems)
    uniform = create("generator", "uniform")
    drawn: list[int] = []

    class Stops:  # uniform, counting instances, Ctrl-C at the fourth
        def ready(self, problem):
            return None

        def sample(self, problem, y_i, k, seed):
            if len(drawn) == 3 and stop:
                raise KeyboardInterrupt
            drawn.append(seed)
            return uniform.sample(problem, y_i, k, seed)

    (tmp_path / "candidates").mkdir()
    (tmp_path / "parts").mkdir()
    monkeypatch.setattr(drawing, "PARTIAL_EVERY_S", 0.0)
    stop = True
    with pytest.raises(KeyboardInterrupt):
        drawing.candidates(tmp_path, problem, Stops(), y, config, 0, "uniform", [], print)
    assert not (tmp_path / "candidates" / "s0-uniform.npy").exists()
    assert (tmp_path / "candidates" / "s0-uniform-partial.npz").exists()
    stop = False
    got = drawing.candidates(tmp_path, problem, Stops(), y, config, 0, "uniform", [], print)
    assert len(drawn) == 5  # the resume drew instances 3 and 4 alone
    fresh = tmp_path / "fresh"
    (fresh / "candidates").mkdir(parents=True)
    whole = drawing.candidates(fresh, problem, uniform, y, config, 0, "uniform", [], print)
    np.testing.assert_array_equal(got.x, whole.x)
    assert np.all(np.isfinite(got.seconds))
    assert not (tmp_path / "candidates" / "s0-uniform-partial.npz").exists()


def test_rows_reproduce_under_todays_code(uninterrupted):
    """benchmarks/reproduce_rows.py re-solves a run's rows from their stored starts: IPOPT,
    deterministic, gives every row's status, x and objective back."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "reproduce_rows", Path(__file__).resolve().parents[1] / "benchmarks" / "reproduce_rows.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    report = module.reproduce(uninterrupted, "ipopt", rows=9, seed=0)
    assert report["both_solved"] >= 1, report
    assert report["rows"] == 9 and report["same_status"] == 9 and report["same_success"] == 9
    assert report["max_abs_x_difference_both_solved"] == 0.0
    assert report["status_changes"] == {}


def test_the_drawing_is_followed_instance_by_instance(tmp_path):
    """bench run drew candidates for minutes (DDPM-500: 27 min on the two-car solver page)
    with nothing on its progress bar; the drew event now counts the instances over every generator
    and model seed still to draw, and the CLI shows a 'drawing' bar."""
    from bench.running import runner
    from bench.running.config import make_config
    from bench.running.execution import ExecutionSettings

    config = make_config({"problem": "tabletop", "problem_settings": {"horizon": 10},
                          "generators": ["uniform", "uniform[other]"], "refiners": ["none"],
                          "problems": 3, "per_problem": 2, "out": str(tmp_path),
                          "run_id": "r"})
    calls: list[tuple[str, int, int]] = []
    runner.run(config, ExecutionSettings(workers=1), events=Heard(draws=calls))
    assert calls == [("uniform (model seed 0)", i, 6) for i in (1, 2, 3)] + [
        ("uniform[other] (model seed 0)", i, 6) for i in (4, 5, 6)]
    (tmp_path / "r" / "candidates" / "s0-uniform[other].npy").unlink()
    calls.clear()
    runner.run(config, ExecutionSettings(workers=1), resume_dir=tmp_path / "r",
               events=Heard(draws=calls))
    assert calls == [("uniform[other] (model seed 0)", i, 3) for i in (1, 2, 3)]
    # a stored file that does not read back is drawn again and counted (the bar said 3 of 0)
    (tmp_path / "r" / "candidates" / "s0-uniform.npy").write_bytes(b"damaged")
    calls.clear()
    runner.run(config, ExecutionSettings(workers=1), resume_dir=tmp_path / "r",
               events=Heard(draws=calls))
    assert calls == [("uniform (model seed 0)", i, 3) for i in (1, 2, 3)]
    shown = run_bench("run", *TINY, "--problems", "1", "--per-problem", "1", "--out",
                      str(tmp_path), "--run-id", "cli")
    assert shown.returncode == 0, shown.stderr
    assert "drawing uniform (model seed 0)" in shown.stderr and "refining" in shown.stderr


def test_split_validation_draws_the_validation_problems(tmp_path):
    """--split validation holds out the validation stream's problems (the training checks'),
    never the test ones; the split is in the manifest and the page's header."""
    from bench import seeds
    from bench.registry import create_problem
    from bench.reporting.report import provenance, run_report

    result = run_bench("run", *TINY[:-5], "--problems", "2", "--per-problem", "1",
                       "--refiner", "none", "--split", "validation", "--no-plots",
                       "--out", str(tmp_path), "--run-id", "v")
    assert result.returncode == 0, result.stderr
    manifest, table = read_results(tmp_path / "v")
    assert manifest.config.split == "validation"
    problem = create_problem("tabletop", {"horizon": 20})
    y = np.array(table["y"].to_pylist())[np.argsort(table["instance"].to_numpy())]
    np.testing.assert_array_equal(y, seeds.params(problem, seeds.VALIDATION, 0, range(2)))
    assert not np.allclose(y, seeds.held_out_params(problem, 0, 2))
    assert "validation seed stream" in "\n".join(provenance(run_report(tmp_path / "v")))


def test_a_field_added_to_refine_result_is_a_column_of_every_row(monkeypatch):
    """The row schema is declared once (issue 39): a refiner's result field becomes a column
    of the run's parts with no change to the tasks, the store or the runner; a failure row
    holds the field's ``failed`` value."""
    import dataclasses

    from bench import refiner as refiners
    from bench.registry import create_problem
    from bench.running import store

    @dataclasses.dataclass
    class WithDuals(refiners.RefineResult):
        dual_norm: float = dataclasses.field(default=0.0, metadata={"failed": math.nan})

    monkeypatch.setattr(refiners, "RefineResult", WithDuals)
    problem = create_problem("twocar")
    y, x0 = problem.sample_params(np.random.default_rng(0), 1)[0], np.zeros(problem.n)
    solved = WithDuals(x=x0, status="converged", success=True, message="", solve_time_s=0.1,
                       setup_time_s=0.0, iterations=3, objective=1.5, violation=0.0,
                       dual_norm=2.5)
    rows = [{**refiners.result_row(solved), "sample": 0, "row_seed": 1},
            {**refiners.failure_row("error", "raised", x0, 0.0), "sample": 1, "row_seed": 2}]
    table = store.part_table("r", problem, (0, "uniform", "ipopt", 0), y,
                             np.stack([x0, x0]), rows, 0.01)
    assert table["dual_norm"].to_pylist()[0] == 2.5 and math.isnan(table["dual_norm"][1].as_py())
    assert table["v_after"].to_pylist() == [0.0, math.inf]
