"""`bench solve` and `bench describe-refiner` through the real CLI."""

from __future__ import annotations

import json

from tests.conftest import run_bench

KEYS = {"problem", "y", "x0", "x", "status", "success", "objective", "violation",
        "solve_time_s", "iterations"}


def test_solve_json_has_the_documented_keys(tmp_path):
    plot = tmp_path / "solve.png"
    result = run_bench("solve", "--problem", "twocar", "--seed", "3", "--json",
                       "--plot", str(plot))
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert KEYS <= set(report)
    assert report["problem"] == "twocar" and len(report["y"]) == 6
    assert len(report["x0"]) == len(report["x"]) == 161
    assert report["status"] == "converged" and report["success"] is True
    assert report["violation"] < 1e-3 and report["objective"] == report["x"][0]
    assert plot.stat().st_size > 1000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_solve_human_output_and_refiner_settings():
    result = run_bench("solve", "--problem", "tabletop", "--seed", "0", "--refiner-set",
                       "hessian=limited-memory")
    assert result.returncode == 0, result.stderr
    assert "tabletop seed 0" in result.stdout and "iterations" in result.stdout


def test_solve_bad_input_is_one_line():
    for args, words in ((("--problem", "twocar", "--refiner", "ipopx"), "did you mean 'ipopt'"),
                        (("--problem", "twocar", "--init", "unifrom"), "did you mean 'uniform'"),
                        (("--problem", "twocar", "--refiner-set", "tol=-1"), "tol"),
                        (("--problem", "twocar", "--plot", "/no/such/p.png"), "does not exist")):
        result = run_bench("solve", *args)
        assert result.returncode == 2, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1 and words in result.stderr, args


def test_describe_refiner_prints_defaults():
    result = run_bench("describe-refiner", "ipopt", "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["settings"]["transcription"]["default"] == "multiple_shooting"
    assert info["settings"]["options"]["default"] == {}
