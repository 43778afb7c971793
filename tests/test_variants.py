"""Variants NAME[LABEL]: one run crosses several settings of one generator or refiner, each
under its own name in the rows, the files and the tables."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from bench.cli.arguments import named_settings
from bench.errors import ConfigError
from bench.running.config import RunConfig, variant_base, variant_settings
from tests.conftest import run_bench


def test_a_variant_names_its_plugin_and_starts_from_its_settings():
    assert variant_base("ddpm") == "ddpm"
    assert variant_base("constrained[lambda-0.01]") == "constrained"
    by_name = {"ddpm": {"sampler": "ddim", "network": {"a": 1, "b": 2}},
               "ddpm[x]": {"steps": 3, "network": {"b": 5}}}
    assert variant_settings(by_name, "ddpm[x]") == {"sampler": "ddim", "steps": 3,
                                                    "network": {"a": 1, "b": 5}}
    assert variant_settings(by_name, "ddpm") == by_name["ddpm"]
    for bad in ("ddpm[", "ddpm[]", "ddpm[a/b]", "ddpm[a b]", "a]b", "x.y[z]"):
        with pytest.raises(ConfigError, match="NAME\\[LABEL\\]"):
            variant_base(bad)
    # the label may hold dots: NAME.KEY splits after the closing bracket
    assert named_settings(["constrained[lambda-0.01].checkpoint=a/b-{seed}.st",
                           "ddpm.steps=5"], "--generator-set") == {
        "constrained[lambda-0.01]": {"checkpoint": "a/b-{seed}.st"}, "ddpm": {"steps": 5}}


def test_the_runner_builds_a_variant_with_the_settings_merged():
    from bench.registry import create_problem
    from bench.running.plan import ready_generators

    config = RunConfig(problem="tabletop", generators=["ddpm", "ddpm[one-step]"],
                       generator_settings={"ddpm": {"sampler": "ddim", "steps": 4},
                                           "ddpm[one-step]": {"steps": 1}})
    built, skipped = ready_generators(config, create_problem("tabletop"))
    assert not skipped and list(built) == ["ddpm", "ddpm[one-step]"]
    base, variant = built["ddpm"][0].settings, built["ddpm[one-step]"][0].settings
    assert (base.sampler, base.steps) == ("ddim", 4)
    assert (variant.sampler, variant.steps) == ("ddim", 1)


def test_a_run_crosses_variants_of_a_generator_and_a_refiner(tmp_path):
    result = run_bench(
        "run", "--problem", "tabletop", "--generator", "ddpm", "ddpm[one-step]",
        "--refiner", "ipopt", "ipopt[lbfgs]", "--problems", "2", "--per-problem", "2",
        "--workers", "1", "--no-plots", "--out", str(tmp_path), "--run-id", "v",
        "--generator-set", "ddpm.sampler=ddim", "--generator-set", "ddpm.steps=4",
        "--generator-set", "ddpm[one-step].steps=1",
        "--refiner-set", "ipopt[lbfgs].hessian=limited-memory")
    assert result.returncode == 0, result.stderr
    table = pq.read_table(tmp_path / "v" / "results.parquet").to_pydict()
    pairs = {(g, r) for g, r in zip(table["generator"], table["refiner"], strict=True)}
    assert pairs == {(g, r) for g in ("ddpm", "ddpm[one-step]")
                     for r in ("none", "ipopt", "ipopt[lbfgs]")}
    key = ("generator", "instance", "sample")
    start = {tuple(table[k][i] for k in key): table["x0"][i]
             for i in range(len(table["x0"])) if table["refiner"][i] == "none"}
    # each generator variant draws its own candidates, and both refiners start from them
    assert start[("ddpm", 0, 0)] != start[("ddpm[one-step]", 0, 0)]
    iterations = {}
    for i, refiner in enumerate(table["refiner"]):
        assert table["x0"][i] == start[tuple(table[k][i] for k in key)]
        iterations.setdefault(refiner, []).append(table["iterations"][i])
    # the limited-memory Hessian took another path than the exact one from the same starts
    assert iterations["ipopt"] != iterations["ipopt[lbfgs]"]
    tables_md = (tmp_path / "v" / "tables.md").read_text()
    assert "| ddpm[one-step] | ipopt[lbfgs] |" in tables_md.replace("  ", " ")
    # the terminal shows the label too (rich would take [one-step] for markup)
    assert "ddpm[one-step]" in result.stdout and "ipopt[lbfgs]" in result.stdout


@pytest.mark.parametrize(("args", "words"), [
    (["--generator", "uniform", "ddpx[a]"], "unknown generator 'ddpx'; did you mean 'ddpm'"),
    (["--generator", "uniform[a/b]"], "NAME[LABEL]"),
    (["--generator", "uniform", "--generator-set", "uniform[a].x=1"],
     "sets generator 'uniform[a]', which this run does not use"),
    (["--generator", "uniform", "--refiner", "ipopt[fast]", "--refiner-set",
      "ipopt[fast].no_such_option=1"], "no_such_option"),
])
def test_a_bad_variant_is_one_line(args, words):
    result = run_bench("run", "--problem", "tabletop", *args, "--problems", "1")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], result.stderr


def test_a_config_file_names_a_variant_and_its_settings(tmp_path):
    config = tmp_path / "run.toml"
    config.write_text('problem = "tabletop"\nproblem_settings = { horizon = 20 }\n'
                      'generators = ["uniform"]\nrefiners = ["ipopt", "ipopt[lbfgs]"]\n'
                      'problems = 2\nper_problem = 2\n'
                      '[refiner_settings."ipopt[lbfgs]"]\nhessian = "limited-memory"\n')
    result = run_bench("run", "--config", str(config), "--workers", "1", "--no-plots",
                       "--out", str(tmp_path / "runs"), "--run-id", "c")
    assert result.returncode == 0, result.stderr
    manifest = json.loads((tmp_path / "runs" / "c" / "manifest.json").read_text())
    assert manifest["config"]["refiner_settings"] == {"ipopt[lbfgs]": {"hessian": "limited-memory"}}
    table = pq.read_table(tmp_path / "runs" / "c" / "results.parquet").to_pydict()
    assert sorted(set(table["refiner"])) == ["ipopt", "ipopt[lbfgs]", "none"]
