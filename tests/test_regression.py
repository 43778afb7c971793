"""End-to-end regression: `bench data` -> `bench train` -> `bench run`, all through the real CLI,
at tiny size, with real IPOPT solves and a tiny trained ddpm. The run's aggregate figures
(Table 1 and Table 2, computed from its rows) must match the stored values in
``tests/expected/e2e_tabletop.json`` within the tolerances stored beside them.

Everything is seeded and runs on one thread, so the figures are reproducible on one machine;
the tolerances absorb float32 rounding differences between CPUs, not behaviour changes. After
an intended change of behaviour (a new default, a fixed bug), rewrite the stored values with

    TRAJBENCH_UPDATE_EXPECTED=1 python -m pytest tests/test_regression.py

and say in the commit message why they moved.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from bench import tables
from bench.runner import read_results
from tests.conftest import REPO, run_bench

EXPECTED = REPO / "tests" / "expected" / "e2e_tabletop.json"
PROBLEM = ["--problem", "tabletop", "--set", "horizon=10"]
NET = ["--train-set", "network.mlp_dims=[32,32,64]", "--train-set", "network.groups=4",
       "--train-set", "network.time_dim=16", "--train-set", "network.time_emb_dim=16",
       "--train-set", "network.cond_hidden=16", "--train-set", "network.cond_emb_dim=16"]
# What each aggregate may move by: counts and ratios of discrete outcomes exactly, figures
# computed from float32 samples to a relative 1e-3 (rounding across CPUs), solver objectives
# to 1e-6 relative.
TOLERANCES = {
    "table1": {"samples": 0.0, "v_mean": 1e-3, "v_std": 1e-3, "v_q25": 1e-3,
               "feasible_permille": 0.0},
    "table2": {"samples": 0.0, "success": 0.0, "best_of_k": 0.0, "iterations_median": 0.0,
               "optima_per_instance": 0.0, "gap_mean": 1e-6},
}


def bench(*args: str):
    result = run_bench(*args, env={"COLUMNS": "200", "OMP_NUM_THREADS": "1"}, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, str]:
    root = tmp_path_factory.mktemp("e2e")
    bench("data", *PROBLEM, "--problems", "8", "--starts", "3", "--seed", "0",
          "--workers", "1", "--out", str(root / "data"))
    bench("train", "--problem", "tabletop", "--generator", "ddpm", "--data", str(root / "data"),
          "--epochs", "150", "--device", "cpu", "--seed", "0", "--out", str(root / "model"),
          "--train-set", "batch_size=8", "--train-set", "checkpoint_every=50", *NET)
    result = bench("run", *PROBLEM, "--generator", "uniform", "ddpm",
                   "--generator-set", f"ddpm.checkpoint={root / 'model' / 'best.safetensors'}",
                   "--generator-set", "ddpm.sampler=ddim", "--generator-set", "ddpm.steps=20",
                   "--refiner", "ipopt", "--problems", "3", "--per-problem", "4",
                   "--workers", "1", "--no-plots", "--out", str(root), "--run-id", "e2e")
    return root / "e2e", result.stdout


def aggregates(run_dir: Path) -> dict[str, dict[str, dict[str, float]]]:
    manifest, table = read_results(run_dir)
    rows = tables.Rows.from_table(table)
    t1 = tables.table1(rows, manifest.generators, 1e-3)
    t2 = tables.table2(rows, manifest.generators, manifest.config.refiners)
    return {
        "table1": {r["generator"]: {k: float(r[k]) for k in TOLERANCES["table1"]} for r in t1},
        "table2": {f"{r['generator']}/{r['refiner']}": {k: float(r[k])
                                                       for k in TOLERANCES["table2"]}
                   for r in t2},
    }


def close(got: float, want: float, rtol: float) -> bool:
    if math.isnan(want) or math.isinf(want):
        return (math.isnan(got) and math.isnan(want)) or got == want
    return abs(got - want) <= rtol * max(1.0, abs(want))


def test_end_to_end_aggregates_match_the_stored_values(run):
    run_dir, stdout = run
    assert "Table 1" in stdout and "Table 2" in stdout
    got = aggregates(run_dir)
    if os.environ.get("TRAJBENCH_UPDATE_EXPECTED"):
        EXPECTED.parent.mkdir(parents=True, exist_ok=True)
        EXPECTED.write_text(json.dumps({"tolerances": TOLERANCES, **got}, indent=2) + "\n")
        pytest.skip(f"rewrote {EXPECTED.relative_to(REPO)}")
    want = json.loads(EXPECTED.read_text())
    assert want["tolerances"] == TOLERANCES, "tolerances changed: rewrite the stored values"
    mismatches = []
    for table in ("table1", "table2"):
        assert set(got[table]) == set(want[table]), (table, sorted(got[table]))
        for key, figures in want[table].items():
            for name, value in figures.items():
                if not close(got[table][key][name], value, TOLERANCES[table][name]):
                    mismatches.append(f"{table} {key} {name}: got {got[table][key][name]!r}, "
                                      f"stored {value!r}")
    assert not mismatches, "\n".join(mismatches)


def test_the_stored_run_is_not_trivial():
    """The stored figures exercise the pipeline: some IPOPT solves succeed, and the trained
    model is scored (a regression of a run where nothing works would be worthless)."""
    want = json.loads(EXPECTED.read_text())
    assert set(want["table1"]) == {"uniform", "ddpm"}
    assert all(0 < r["success"] for r in want["table2"].values())
    assert want["table1"]["ddpm"]["samples"] == 12
    assert np.isfinite(want["table1"]["ddpm"]["v_mean"])
