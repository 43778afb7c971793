"""The analysis scripts in examples/ that read a finished run's rows."""

from __future__ import annotations

import re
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


REBUILD = REPO / "examples" / "rebuild_checkpoints.sh"
FAKE_BENCH = """#!/usr/bin/env bash
# records each call; `train` leaves what a finished run leaves
echo "$*" >> "$CALLS"
if [ "$1" = train ]; then
  while [ $# -gt 0 ]; do [ "$1" = --out ] && out=$2; shift; done
  mkdir -p "$out" && touch "$out/best.safetensors" "$out/best.json"
  echo "held-out check: fake"
fi
"""


def _rebuild(tmp_path: Path, **env: str) -> tuple[list[str], str]:
    """examples/rebuild_checkpoints.sh in a copy of the layout, with a `bench` that records."""
    (tmp_path / "examples").mkdir(exist_ok=True)
    (tmp_path / "examples" / REBUILD.name).write_text(REBUILD.read_text())
    (tmp_path / "data" / "twocar-seed0").mkdir(parents=True, exist_ok=True)
    (tmp_path / "data" / "twocar-seed0" / "metadata.json").write_text("{}")
    (tmp_path / "bin").mkdir(exist_ok=True)
    (tmp_path / "bin" / "bench").write_text(FAKE_BENCH)
    (tmp_path / "bin" / "bench").chmod(0o755)
    calls = tmp_path / "calls.txt"
    calls.unlink(missing_ok=True)
    done = subprocess.run(
        ["bash", str(tmp_path / "examples" / REBUILD.name)], capture_output=True, text=True,
        timeout=60, check=False,
        env={"PATH": f"{tmp_path / 'bin'}:/usr/bin:/bin", "CALLS": str(calls),
             "PROBLEMS": "twocar", "GENERATORS": "constrained", "SEEDS": "0 1", **env})
    assert done.returncode == 0, done.stderr
    return calls.read_text().splitlines(), done.stdout


def test_rebuild_trains_a_variant_beside_the_defaults_and_ships_only_the_defaults(tmp_path):
    calls, _ = _rebuild(tmp_path, VARIANT="lambda0.01", TRAIN_SET="lambda_vio=0.01 k_max=100")
    trains = sorted(c for c in calls if c.startswith("train"))
    assert len(trains) == 2
    for seed, call in enumerate(trains):
        assert f"--out runs/twocar-constrained-lambda0.01-seed{seed}" in call
        assert call.endswith("--train-set lambda_vio=0.01 --train-set k_max=100")
    assert not (tmp_path / "generators").exists()
    calls, _ = _rebuild(tmp_path)
    assert sorted(c.split("--out ")[1].split()[0] for c in calls if c.startswith("train")) == [
        "runs/twocar-constrained-seed0", "runs/twocar-constrained-seed1"]
    assert (tmp_path / "generators" / "checkpoints" / "twocar-constrained.safetensors").exists()


def test_rebuild_trains_each_student_after_its_teacher(tmp_path):
    """A one-step student (distilled) learns from its seed's vanilla model: it is queued after
    every other run, even two at a time, and told its teacher."""
    calls, _ = _rebuild(tmp_path, GENERATORS="distilled ddpm constrained", SEEDS="0 1",
                        JOBS="2")
    trains = [c for c in calls if c.startswith("train")]
    outs = [c.split("--out ")[1].split()[0] for c in trains]
    assert sorted(outs[-2:]) == ["runs/twocar-distilled-seed0", "runs/twocar-distilled-seed1"]
    assert sorted(outs[:-2]) == sorted(f"runs/twocar-{g}-seed{s}" for g in ("ddpm", "constrained")
                                       for s in (0, 1))
    for seed in (0, 1):
        student = next(c for c in trains if f"distilled-seed{seed}" in c)
        assert f"--train-set teacher=runs/twocar-ddpm-seed{seed}/best.safetensors" in student


def test_rebuild_queues_the_constrained_runs_first_and_times_each_part(tmp_path):
    calls, out = _rebuild(tmp_path, GENERATORS="ddpm constrained", SEEDS="0", JOBS="1")
    trains = [c.split("--out ")[1].split()[0] for c in calls if c.startswith("train")]
    assert trains == ["runs/twocar-constrained-seed0", "runs/twocar-ddpm-seed0"]
    lines = out.splitlines()
    assert re.fullmatch(r"dataset data/twocar-seed0: \d+\.\d min", lines[0]), out
    assert re.fullmatch(r"trained runs/twocar-constrained-seed0 in \d+\.\d min: "
                        r"held-out check: fake", lines[1]), out
    # the machine's cores, not the 1 that nproc reports under the script's OMP_NUM_THREADS=1
    cores = subprocess.run(["nproc"], capture_output=True, text=True, check=True,
                           env={"PATH": "/usr/bin:/bin"}).stdout.strip()
    assert re.fullmatch(rf"rebuild took \d+\.\d min \(datasets \d+\.\d min\) on {cores} cores, "
                        r"1 trainings at a time", lines[-1]), out
