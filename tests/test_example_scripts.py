"""The analysis scripts in examples/ that read a finished run's rows."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "examples" / "success_by_start_violation.py"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=60, check=False)


def test_success_by_start_violation_bins_rows_by_the_starts_family_v(tmp_path):
    rows = {"generator": ["a", "a", "a", "a", "b", "b"],
            "refiner": ["ipopt", "ipopt", "ipopt", "sqp", "ipopt", "ipopt"],
            "success": [True, False, True, False, False, True],
            "v_before:obstacles": [0.0, 7.0, 7.5, 0.0, 0.5, 0.0]}
    pq.write_table(pa.table(rows), tmp_path / "results.parquet")
    out = _run(str(tmp_path))
    assert out.returncode == 0, out.stderr
    lines = {line.split(" | ")[0].strip("| "): line for line in out.stdout.splitlines()}
    # a, ipopt: one start clear (succeeded), two deep (one succeeded); b: one in each low bin
    assert lines["a"] == "| a | 1, 100.0% | 0 | 0 | 2, 50.0% | 3, 66.7% |"
    assert lines["b"] == "| b | 1, 100.0% | 1, 0.0% | 0 | 0 | 2, 50.0% |"
    bad = _run(str(tmp_path), "--family", "speed")
    assert bad.returncode == 2
    assert bad.stderr.strip() == "error: no family 'speed' in this run; it has ['obstacles']"
    missing = _run(str(tmp_path / "nope"))
    assert missing.returncode == 2 and "not found" in missing.stderr
