"""The suite's warm `bench` (tests/warm_cli.py) gives what a plain subprocess gives: the same
exit code, stdout and stderr, the call's own cwd and environment, and a timeout."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from tests import warm_cli
from tests.conftest import run_bench

CALLS = [
    ("list", "--json"),
    ("describe", "tabletop", "--json"),
    ("run", "--problem", "nosuch"),  # bad input: one line, exit 2
    ("solve", "--problem", "tabletop", "--set", "horizon=abc"),
]


def _plain(*args: str, env: dict[str, str] | None = None, cwd=None):
    return run_bench(*args, env={**(env or {}), "TRAJBENCH_TEST_FRESH_CLI": "1"}, cwd=cwd)


@pytest.mark.parametrize("args", CALLS, ids=[c[0] + "-" + c[-1] for c in CALLS])
def test_a_warm_call_is_the_plain_call(args):
    plain = _plain(*args)
    for _ in range(2):  # the first call of a start-up environment is plain, the second warm
        warm = run_bench(*args)
    assert warm_cli._servers, "no server was started"
    assert (warm.returncode, warm.stdout, warm.stderr) == (plain.returncode, plain.stdout,
                                                          plain.stderr)


def test_the_call_has_its_own_cwd_environment_and_path(tmp_path):
    for _ in range(2):
        result = run_bench("solve", "--problem", "tabletop", "--set", "horizon=10", "--json",
                           "--plot", "solved.png", cwd=str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["problem"] == "tabletop"
    assert (tmp_path / "solved.png").stat().st_size > 0  # written where the call ran
    assert os.getcwd() != str(tmp_path)  # the test's own cwd is untouched
    missing = run_bench("list", env={"PYTHONPATH": str(tmp_path / "nowhere")})
    assert missing.returncode == 0
    widths = {}
    for columns in ("70", "200"):
        for _ in range(2):
            listing = run_bench("list", env={"COLUMNS": columns})
        widths[columns] = max(len(line) for line in listing.stdout.splitlines())
    assert widths["70"] <= 70 < widths["200"]  # the call's COLUMNS, not the server's


def test_a_call_past_its_timeout_is_killed_and_raises():
    run_bench("list")
    with pytest.raises(subprocess.TimeoutExpired):
        run_bench("solve", "--problem", "twocar", timeout=0.2)
