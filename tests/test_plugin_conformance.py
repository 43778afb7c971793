"""`bench check`, the shipped conformance suite, as a user runs it: it passes on the built-ins,
fails with a clear report on deliberately broken plugins, and `bench list` / `bench describe`
say `broken` (with the reason, never a traceback) for plugins that cannot be built."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest

from bench import registry
from bench.conformance import check_plugin
from tests.conftest import run_bench

BROKEN_PLUGINS = textwrap.dedent('''\
    """Plugins that are broken on purpose, for `bench check` and `bench list`."""
    from bench.conformance.reference import ReferenceTransfer
    from bench.ocp import OCPSettings, OptimalControlProblem
    from bench.refiner import Refiner, SolverOutcome


    class TorchDisagrees(ReferenceTransfer):
        """Its torch path adds 1 to the speed bound: the two backends disagree."""
        name = "torch_disagrees"

        def path_inequalities(self, s, y, ops):
            g = super().path_inequalities(s, y, ops)
            return [g[0] + 1.0, g[1]] if ops.batched else g


    class Unfinished(OptimalControlProblem):
        """An optimal-control problem that forgot control_bounds."""
        name = "unfinished"
        description = "forgot control_bounds"
        state_names = ("p",)
        control_names = ("u",)

        def param_space(self):
            return []

        def sample_params(self, rng, m):
            return rng.uniform(size=(m, 0))

        def initial_state(self, y, ops):
            return [0.0]

        def dynamics(self, s, u, y, ops):
            return [u[0]]


    class NeedsSettings(ReferenceTransfer):
        """Settings without defaults."""
        name = "needs_settings"

        class Settings(OCPSettings):
            horizon: int


    class Boasting(Refiner):
        """Says converged and returns the start unchanged."""
        name = "boasting"
        description = "returns the start and claims convergence"

        def build(self, problem):
            return None

        def solve(self, problem, built, y, x0):
            return SolverOutcome(x=x0, status="converged", message="trust me", iterations=1,
                                 solve_time_s=1e-6)
    ''')


@pytest.fixture(scope="module")
def broken_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """PYTHONPATH with a distribution registering the broken plugins above."""
    root = tmp_path_factory.mktemp("broken_plugins")
    dist = root / "broken_plugins-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugins\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(textwrap.dedent("""\
        [bench.problems]
        torch_disagrees = broken_plugins:TorchDisagrees
        unfinished = broken_plugins:Unfinished
        needs_settings = broken_plugins:NeedsSettings

        [bench.refiners]
        boasting = broken_plugins:Boasting
        """))
    (root / "broken_plugins.py").write_text(BROKEN_PLUGINS)
    return {"PYTHONPATH": str(root)}


def _report(result) -> list[dict]:
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    return json.loads(result.stdout)


def test_check_passes_on_a_builtin():
    """Through the real CLI (every built-in runs in-process: below, and the problems in
    tests/test_problem_conformance.py)."""
    result = run_bench("check", "ipopt", timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "refiner 'ipopt': conforms" in result.stdout


@pytest.mark.parametrize("name", [n for n in registry.names("refiner")])
def test_every_refiner_passes_the_shipped_checks(name):
    report = check_plugin("refiner", name)
    assert report.ok, [(r.check, r.message) for r in report.results if r.outcome != "passed"]
    skipped = {r.check for r in report.results if r.outcome == "skipped"}
    if not registry.plugin_class("refiner", name).skip():
        assert "converges" in skipped or "identity" in skipped


@pytest.mark.parametrize("name", ["uniform", "knn", "ddpm"])
def test_generators_pass_the_shipped_checks(name):
    report = check_plugin("generator", name)
    assert report.ok, [(r.check, r.message) for r in report.results if r.outcome != "passed"]


def test_check_reports_a_problem_whose_backends_disagree(broken_env):
    only = ["--only", "casadi_matches_torch", "--only", "transcriptions", "--only", "sampler"]
    result = run_bench("check", "torch_disagrees", "--json", *only, env=broken_env, timeout=300)
    assert result.returncode == 1, result.stdout + result.stderr
    [report] = _report(result)
    outcomes = {r["check"]: r for r in report["results"]}
    assert not report["ok"] and outcomes["builds"]["outcome"] == "passed"
    failed = outcomes["casadi_matches_torch"]
    assert failed["outcome"] == "failed" and "g (seed 0, candidate 0)" in failed["message"]
    assert outcomes["transcriptions"]["outcome"] == "failed"
    assert outcomes["sampler"]["outcome"] == "passed"
    table = run_bench("check", "torch_disagrees", *only, env=broken_env, timeout=300)
    assert table.returncode == 1 and "does not conform" in table.stdout
    assert "Traceback" not in table.stdout + table.stderr


@pytest.mark.parametrize(("name", "words"), [("unfinished", "does not implement control_bounds"),
                                             ("needs_settings", "horizon: Field required")])
def test_unbuildable_plugins_are_broken_everywhere(broken_env, name, words):
    """bench list says broken with the reason; describe is one line; check fails `builds`."""
    listing = run_bench("list", "--json", "--kind", "problem", env=broken_env)
    assert listing.returncode == 0, listing.stderr
    info = {p["name"]: p for p in json.loads(listing.stdout)["problem"]}[name]
    assert info["status"] == "broken" and words in info["reason"], info
    describe = run_bench("describe", name, env=broken_env)
    assert describe.returncode == 2 and "Traceback" not in describe.stderr
    assert len(describe.stderr.strip().splitlines()) == 1 and words in describe.stderr
    check = run_bench("check", name, "--json", env=broken_env)
    assert check.returncode == 1
    [report] = _report(check)
    assert report["results"][0]["check"] == "builds"
    assert report["results"][0]["outcome"] == "failed" and words in report["results"][0]["message"]
    assert all(r["outcome"] == "skipped" for r in report["results"][1:])


def test_check_reports_a_refiner_that_claims_success(broken_env):
    result = run_bench("check", "boasting", "--json", env=broken_env, timeout=300)
    assert result.returncode == 1
    [report] = _report(result)
    outcomes = {r["check"]: r for r in report["results"]}
    assert outcomes["outcomes"]["outcome"] == "passed"  # its claims are checked, and honest
    assert outcomes["converges"]["outcome"] == "failed"
    assert "3 of 3 starts failed on a convex problem" in outcomes["converges"]["message"]


def test_check_usage_errors_are_one_line():
    for args, words in ((("check", "cartpol"), "did you mean 'cartpole'"),
                        (("check", "ipopt", "--only", "no_such_check"), "unknown check")):
        result = run_bench(*args)
        assert result.returncode == 2, result.stdout + result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and words in result.stderr


def test_check_runs_from_outside_the_repository(tmp_path: Path):
    """The suite ships in the package: it runs with no tests/ folder in reach."""
    result = run_bench("check", "none", "--only", "identity", "--json", cwd=str(tmp_path))
    assert result.returncode == 0, result.stderr
    [report] = json.loads(result.stdout)
    assert [r["check"] for r in report["results"]] == ["builds", "identity"]


def test_list_shows_the_snopt_install_hint_whole():
    """A `[snopt]` extra in a reason is text, not rich markup (it used to vanish)."""
    from bench.cli.render import plain

    assert plain("pip install -e '.[snopt]'").endswith("'.\\[snopt]'")


def test_a_plugin_whose_every_check_was_skipped_is_not_called_conforming(capsys):
    """`bench check snopt` without pydrake skipped five of seven checks and said "conforms";
    a skip's reason now stands beside the verdict."""
    from bench.cli import render
    from bench.conformance.core import CheckResult, Report

    reason = "not installed: needs pydrake (the 'drake' package): pip install -e '.[snopt]'"
    skipped = Report("refiner", "snopt", "reference", [
        CheckResult("builds", "skipped", reason), CheckResult("converges", "skipped", reason)])
    some = Report("refiner", "ipopt", "reference", [
        CheckResult("builds", "passed"), CheckResult("converges", "skipped", "too slow")])
    render.print_check_reports([skipped, some])
    out = capsys.readouterr().out
    assert f"refiner 'snopt': not checked (2 skipped; skipped: {reason})" in out
    assert "refiner 'ipopt': conforms (1 passed, 1 skipped; skipped: too slow)" in out
