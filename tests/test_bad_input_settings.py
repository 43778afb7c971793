"""Hostile settings, configs and pipes (issue 42), through the real CLI in subprocesses.

A ``--set`` value or a config file too deep or too big for any setting (a 50,000-deep JSON
list, a YAML alias bomb) is one line at once; ``true`` is not a number; settings that cannot
be meant (DDIM's eta past 1, margins past 1) are refused by their validators, with the range
in their description; ``bench check`` fails a refiner that ignores its time limit and calls
a bad ``--problem`` or ``--train-set`` a usage error; output into a pipe that closes early
ends quietly with exit code 141.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests.conftest import run_bench
from tests.test_bad_input import TINY, one_line_error

ENV = {"COLUMNS": "200"}


def test_a_50000_deep_set_value_is_one_line() -> None:
    # found by an outsider: a RecursionError traceback from json's decoder
    deep = "[" * 50_000 + "]" * 50_000
    for args in (("describe", "twocar", "--set", f"t_max={deep}"),
                 ("describe-refiner", "ipopt", "--set", f"options={{\"x\": {deep}}}")):
        line = one_line_error(run_bench(*args, env=ENV))
        assert "is nested more than 32 levels deep" in line, line


def _alias_bomb(path: Path) -> Path:
    """Billion laughs as one IPOPT option: nine levels of nine aliases, 9^9 strings once
    spelt out, a few hundred bytes of YAML."""
    levels = ['&a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for previous, name in zip("abcdefgh", "bcdefghi", strict=True):
        levels.append(f"&{name} [" + ", ".join([f"*{previous}"] * 9) + "]")
    path.write_text("problem: tabletop\nproblems: 1\nper_problem: 1\ngenerators: [uniform]\n"
                    "refiner_settings:\n  ipopt:\n    options:\n"
                    f"      bomb: [{', '.join(levels)}]\n")
    return path


def test_an_alias_bomb_in_a_config_is_refused_at_once(tmp_path: Path) -> None:
    # found by an outsider: it hung (in repr() of the value, for the validator's message)
    # until killed, then named a run folder to resume that was never made
    out = tmp_path / "runs"
    big_toml = tmp_path / "big.toml"  # TOML has no aliases: a list that is merely huge
    big_toml.write_text('problem = "tabletop"\n[refiner_settings.ipopt.options]\n'
                        f"x = [{', '.join(['0'] * 200_000)}]\n")
    for config in (_alias_bomb(tmp_path / "bomb.yaml"), big_toml):
        line = one_line_error(run_bench("run", "--config", str(config), "--out", str(out),
                                        env=ENV, timeout=60))
        assert "holds more than 100,000 entries" in line and config.name in line, line
    assert not out.exists()


def test_an_interrupt_before_the_run_folder_exists_names_none(monkeypatch, capsys,
                                                              tmp_path: Path) -> None:
    """Ctrl-C (or SIGTERM) while a run's settings are checked: nothing to resume, so no
    ``--resume`` hint; once the folder exists, the hint names it."""
    from bench.cli.main import EXIT_INTERRUPTED, main
    from bench.running import runner

    def interrupted_early(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run", interrupted_early)
    args = ["run", *TINY, "--out", str(tmp_path)]
    assert main(args) == EXIT_INTERRUPTED
    stderr = capsys.readouterr().err
    assert stderr.startswith("bench: interrupted") and "--resume" not in stderr, stderr

    def interrupted_late(config, execution, events, **kwargs):
        manifest = SimpleNamespace(run_id="r", skipped_generators={}, generators=["uniform"],
                                   config=config)
        events.started(manifest, tmp_path / "r")
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run", interrupted_late)
    assert main(args) == EXIT_INTERRUPTED
    assert f"bench run --resume {tmp_path / 'r'} continues it" in capsys.readouterr().err


def test_guided_settings_that_cannot_be_meant_are_refused() -> None:
    # found by an outsider: guided.eta=1e308 made every candidate NaN with exit 0 and
    # nothing on stderr; margins of 1e308 silently degraded V
    line = one_line_error(run_bench("describe-generator", "guided", "--set", "eta=1e308",
                                    "--set", "guidance_margin=1e308", "--set",
                                    "polish_margin=1e308", env=ENV))
    assert line == ("bench: error: invalid settings for generator 'guided': eta: Input should "
                    "be less than or equal to 1; polish_margin: Input should be less than or "
                    "equal to 1; guidance_margin: Input should be less than or equal to 1"), line
    described = run_bench("describe-generator", "guided", "--json")
    assert described.returncode == 0, described.stderr
    settings = json.loads(described.stdout)["settings"]
    assert "DDIM's eta in [0, 1]" in settings["eta"]["description"]
    for margin in ("guidance_margin", "polish_margin"):
        assert "at most 1," in settings[margin]["description"]


def test_true_is_not_a_count_in_a_config(tmp_path: Path) -> None:
    # found by an outsider: problems = true ran one problem
    config = tmp_path / "config.toml"
    config.write_text('problem = "tabletop"\nproblems = true\n')
    line = one_line_error(run_bench("run", "--config", str(config), "--out", str(tmp_path),
                                    env=ENV))
    assert line == "bench: error: invalid run config: problems: true is not a number", line


def test_true_is_not_a_number_in_a_plugin_setting() -> None:
    for args, words in ((("describe", "twocar", "--set", "horizon=true"),
                         "problem 'twocar': horizon: true is not a number"),
                        (("describe", "twocar", "--set", "obstacle_radius=[true, 2]"),
                         "problem 'twocar': obstacle_radius.0: true is not a number"),
                        (("describe-generator", "guided", "--set", "steps=false"),
                         "generator 'guided': steps: false is not a number")):
        line = one_line_error(run_bench(*args, env=ENV))
        assert words in line, line


def test_an_empty_generator_list_says_what_to_do(tmp_path: Path) -> None:
    # found by an outsider: "no generator is ready:" with nothing after the colon
    config = tmp_path / "config.toml"
    config.write_text('problem = "tabletop"\ngenerators = []\n')
    line = one_line_error(run_bench("run", "--config", str(config), "--out", str(tmp_path),
                                    env=ENV))
    assert "generators: an empty list runs no generator: name at least one" in line, line


def test_check_fails_a_refiner_that_ignores_its_time_limit(faults) -> None:  # noqa: F811
    # found by an outsider: a refiner taking 12 s per solve under time_limit_s=1, its
    # signals blocked, "conforms (6 passed)"; this one sleeps an hour
    result = run_bench("check", "fault_hang", "--json", env=faults, timeout=90)
    assert result.returncode == 1, (result.stdout, result.stderr)
    outcomes = {r["check"]: r for r in json.loads(result.stdout)[0]["results"]}
    assert outcomes["time_limit"]["outcome"] == "failed"
    assert "ignores its time limit" in outcomes["time_limit"]["message"]
    assert outcomes["outcomes"]["outcome"] == "skipped"  # no more hour-long solves


@pytest.mark.parametrize(("args", "words"), [
    (("check", "uniform", "--problem", "twocra"), "unknown problem 'twocra'; did you mean "
     "'twocar'?"),
    (("check", "ddpm", "--train", "--train-set", "epochs=0"),
     "invalid training settings for generator 'ddpm': epochs"),
    (("check", "uniform", "--train", "--train-set", "epochs=2"),
     "generator 'uniform' does not train"),
    (("check", "ddpm", "--train-set", "epochs=2"), "add --train"),
], ids=["problem-misspelt", "train-set-invalid", "train-set-untrainable",
        "train-set-without-train"])
def test_check_calls_a_bad_problem_or_train_set_a_usage_error(args: tuple[str, ...],
                                                              words: str) -> None:
    # found by an outsider: reported as the plugin's non-conformance, exit 1
    line = one_line_error(run_bench(*args, env=ENV))
    assert words in line, line


@pytest.mark.parametrize("args", [("list", "--json"), ("describe", "twocar")],
                         ids=["print", "rich"])
def test_a_pipe_closed_early_ends_quietly_with_141(args: tuple[str, ...]) -> None:
    # found by an outsider: `bench list --json | head` ended in a BrokenPipeError traceback.
    # The reading end is closed before bench writes, as `head` does once it has its lines.
    process = subprocess.Popen([sys.executable, "-m", "bench", *args], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True,
                               env={**os.environ, **ENV})
    process.stdout.close()
    stderr = process.stderr.read()
    assert process.wait(60) == 141 and stderr == "", (process.returncode, stderr)
