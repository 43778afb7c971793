"""Hostile input and faults (issue 12), through the real CLI in subprocesses.

Every bad input a user can cause is one line on stderr, exit code 2 and no traceback
(:data:`BAD_INPUT`, one parametrised case each, with corrupt files made by the
:func:`corrupt` fixture factory). A fault inside a run (a plugin that raises, returns NaN,
hangs with its signals blocked) is a row with its status and message, and the run goes on.
The faulty plugins live in ``tests/plugins`` (a distribution of their own, reaching trajbench
through the entry-point groups only); they are made visible to the subprocesses alone, so the
registry of this test process, and the conformance tests over it, never see them.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bench.running.store import read_results
from tests.conftest import run_bench
from tests.test_generators import tiny_dataset_dir
from tests.test_leaderboard_dirty import record_commit

REPO = Path(__file__).resolve().parents[1]
PLUGINS = REPO / "tests" / "plugins"
CHECKPOINT = REPO / "tests" / "expected" / "e2e-tabletop-ddpm.safetensors"
# the cheapest real run: 1 tabletop instance of horizon 10, uniform starts, no solver
TINY = ("--problem", "tabletop", "--set", "horizon=10", "--generator", "uniform",
        "--refiner", "none", "--problems", "1", "--per-problem", "2", "--workers", "1",
        "--no-plots")


def one_line_error(result: subprocess.CompletedProcess[str]) -> str:
    """The one line of a user error: exit code 2, one stderr line, no traceback."""
    __tracebackhide__ = True
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    lines = result.stderr.splitlines()  # not stripped: a blank line first is a second line
    assert len(lines) == 1, result.stderr
    return lines[0]


def succeeded(result: subprocess.CompletedProcess[str]) -> str:
    __tracebackhide__ = True
    assert result.returncode == 0, (result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    return result.stderr


# ---- fixtures: small real inputs, and a factory of damaged copies ----------------------------
@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real tiny dataset (tabletop, horizon 10), shared with the diffusion tests."""
    return tiny_dataset_dir(tmp_path_factory)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The committed tiny tabletop model, saved again in the current checkpoint format (so
    its metadata carries a checksum)."""
    from generators.diffusion import checkpoint as ckpt

    tensors, meta = ckpt.read(CHECKPOINT)
    out = tmp_path_factory.mktemp("checkpoint") / "model.safetensors"
    ckpt.save(out, tensors, meta)
    return out


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    succeeded(run_bench("run", *TINY, "--out", str(out), "--run-id", "r"))
    return out / "r"


@pytest.fixture
def corrupt(tmp_path: Path, dataset: Path, checkpoint: Path,
            finished_run: Path) -> Callable[[str], Path]:
    """``corrupt(kind)``: a fresh damaged file or folder of that kind under tmp_path."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    def copy(source: Path, name: str) -> Path:
        target = tmp_path / name
        shutil.copytree(source, target)
        return target

    def checkpoint_with(edit: Callable[[dict], None], rehash: bool) -> Path:
        target = tmp_path / "ckpt" / checkpoint.name
        target.parent.mkdir()
        shutil.copyfile(checkpoint, target)
        meta = json.loads(checkpoint.with_suffix(".json").read_text())
        edit(meta)
        if rehash:  # past the checksum, so the check under test is the one that speaks
            meta["meta_sha256"] = metadata_digest(meta)
        target.with_suffix(".json").write_text(json.dumps(meta))
        return target

    def make(kind: str) -> Path:
        if kind == "config-not-utf8":
            file = tmp_path / "config.toml"
            file.write_bytes(b'problem = "tabletop"\n# caf\xe9\n')
            return file
        if kind == "config-folder":
            (tmp_path / "config.toml").mkdir()
            return tmp_path / "config.toml"
        if kind == "shard-wrong-columns":
            ds = copy(dataset, "ds")
            shard = next(ds.glob("shard-*.parquet"))
            pq.write_table(pa.table({"a": [1, 2]}), shard)
            return ds
        if kind == "dataset-x-100-wide":
            ds = copy(dataset, "ds")
            for shard in ds.glob("shard-*.parquet"):
                table = pq.read_table(shard)
                wide = pa.array([[0.5] * 100] * table.num_rows, pa.list_(pa.float64(), 100))
                table = table.set_column(table.schema.get_field_index("x"), "x", wide)
                pq.write_table(table, shard)
            return ds
        if kind == "normaliser-wrong-length":
            return checkpoint_with(lambda m: m["normaliser"].update(
                x_low=m["normaliser"]["x_low"][:-1]), rehash=True)
        if kind == "normaliser-all-nan":
            def all_nan(meta: dict) -> None:
                for key in ("x_low", "x_high"):
                    meta["normaliser"][key] = [math_nan] * len(meta["normaliser"][key])
            return checkpoint_with(all_nan, rehash=True)
        if kind == "checkpoint-json-edited":
            return checkpoint_with(lambda m: m["problem_settings"].update(
                horizon=12), rehash=False)
        if kind == "manifest-corrupt":
            run = copy(finished_run.parent, "runs") / finished_run.name
            (run / "manifest.json").write_bytes(b'{"config": {"problem": "tab')
            return run
        if kind == "manifest-not-utf8":
            run = copy(finished_run.parent, "runs") / finished_run.name
            (run / "manifest.json").write_bytes(b"\xff\xfe{}")
            return run
        if kind == "a-file":
            (tmp_path / "file").write_text("not a folder")
            return tmp_path / "file"
        raise AssertionError(kind)

    return make


math_nan = float("nan")


def metadata_digest(meta: dict) -> str:
    """The checksum a checkpoint's metadata carries (CheckpointMeta.content_digest), from its
    JSON as written: without its two checksums, keys sorted."""
    import hashlib

    content = {k: v for k, v in meta.items() if k not in ("weights_sha256", "meta_sha256")}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def test_the_corrupt_checkpoints_are_rehashed_as_trajbench_would(checkpoint: Path) -> None:
    """So a corrupt checkpoint with rehash=True is refused for its normaliser, not its
    checksum."""
    meta = json.loads(checkpoint.with_suffix(".json").read_text())
    assert metadata_digest(meta) == meta["meta_sha256"]


# ---- the corpus: (id, arguments, words the line must hold) ------------------------------------
# "{corrupt:KIND}" in an argument is replaced by the path corrupt(KIND) makes; "{tmp}" by a
# fresh folder.
BAD_INPUT: list[tuple[str, tuple[str, ...], str]] = [
    # 1. non-finite and absurd numbers
    ("t_max-infinity", ("describe", "twocar", "--set", "t_max=Infinity"), "t_max"),
    ("radius-nan", ("describe", "twocar", "--set", "obstacle_radius=[NaN,NaN]"),
     "obstacle_radius"),
    ("feasibility-tol-infinity", ("solve", "--problem", "twocar", "--refiner", "none",
                                  "--set", "feasibility_tol=Infinity"), "feasibility_tol"),
    ("time-limit-infinity", ("run", *TINY, "--refiner-set", "none.time_limit_s=Infinity",
                             "--out", "{tmp}"), "time_limit_s"),
    ("guidance-weight-nan", ("sample", "--problem", "tabletop", "--generator", "ddpm",
                             "--guidance-weight", "nan"), "--guidance-weight"),
    ("max-final-time-nan", ("data", "--problem", "twocar", "--max-final-time", "nan",
                            "--out", "{tmp}/ds"), "--max-final-time"),
    ("problems-1e12-run", ("run", "--problem", "twocar", "--problems", "1000000000000",
                           "--out", "{tmp}"), "memory"),
    ("per-problem-1e12", ("run", "--problem", "twocar", "--per-problem", "1e12"),
     "--per-problem"),
    ("problems-1e12-data", ("data", "--problem", "twocar", "--problems", "1000000000000",
                            "--out", "{tmp}/ds"), "memory"),
    ("problems-1e12-sample", ("sample", "--problem", "tabletop", "--generator", "uniform",
                              "--problems", "1000000000000"), "memory"),
    # 2. negative seeds
    ("seed-solve", ("solve", "--problem", "twocar", "--seed", "-1"), "seed"),
    ("seed-data", ("data", "--problem", "twocar", "--seed", "-1", "--out", "{tmp}/ds"), "seed"),
    ("seed-run", ("run", "--problem", "twocar", "--seed", "-1"), "seed"),
    ("seed-sample", ("sample", "--problem", "twocar", "--generator", "uniform", "--seed", "-1"),
     "seed"),
    ("seeds-run-config", ("run", "--config", "{tmp}/seeds.toml"), "seed"),
    # 3. a misspelt plugin inside NAME.KEY
    ("refiner-set-misspelt", ("run", *TINY, "--refiner-set", "ipotp.max_iter=3"),
     "did you mean 'ipopt'"),
    ("generator-set-misspelt", ("run", *TINY, "--generator-set", "unifrom.seed=3"),
     "did you mean 'uniform'"),
    # 4. --resume with other options
    ("resume-other-options", ("run", "--resume", "{run}", "--problem", "twocar", "--problems",
                              "5"), "other options"),
    # 5. bad solver options, refused before any worker starts
    ("ipopt-unknown-option", ("run", *TINY[:-5], "--refiner", "ipopt", "--refiner-set",
                              'ipopt.options={"no_such_option": 1}', "--out", "{tmp}"),
     "no_such_option"),
    ("ipopt-ma57", ("solve", "--problem", "twocar", "--refiner-set", "linear_solver=ma57"),
     "ma57"),
    # 6. file-system errors
    ("data-out-read-only", ("data", "--problem", "twocar", "--problems", "1", "--starts", "1",
                            "--out", "/proc/trajbench-test/ds"), "/proc"),
    ("data-out-a-file", ("data", "--problem", "twocar", "--problems", "1", "--starts", "1",
                         "--out", "{corrupt:a-file}"), "not a folder"),
    ("run-out-a-file", ("run", *TINY, "--out", "{corrupt:a-file}"), "not a folder"),
    ("sample-out-missing", ("sample", "--problem", "tabletop", "--generator", "uniform",
                            "--out", "{tmp}/no/such/x.npz"), "does not exist"),
    ("sample-out-read-only", ("sample", "--problem", "tabletop", "--generator", "uniform",
                              "--out", "/proc/x.npz"), "/proc"),
    ("train-out-a-file", ("train", "--problem", "tabletop", "--generator", "ddpm", "--data",
                          "{dataset}", "--out", "{corrupt:a-file}"), "not a folder"),
    ("solve-plot-missing", ("solve", "--problem", "twocar", "--plot", "{tmp}/no/x.png"),
     "does not exist"),
    ("solve-plot-a-folder", ("solve", "--problem", "twocar", "--plot", "{tmp}"), "folder"),
    ("leaderboard-out-a-file", ("leaderboard", "--results", "{runs}", "--out",
                                "{corrupt:a-file}"), "not a folder"),
    ("report-out-read-only", ("report", "{run}", "--out", "/proc/trajbench-reports"), "/proc"),
    # 7. corrupt inputs
    ("config-not-utf8", ("run", "--config", "{corrupt:config-not-utf8}"), "UTF-8"),
    ("shard-wrong-columns-info", ("data", "info", "{corrupt:shard-wrong-columns}"), "shard"),
    ("shard-wrong-columns-train", ("train", "--problem", "tabletop", "--generator", "ddpm",
                                   "--data", "{corrupt:shard-wrong-columns}", "--out",
                                   "{tmp}/t"), "shard"),
    ("dataset-x-100-wide", ("train", "--problem", "tabletop", "--generator", "ddpm",
                            "--data", "{corrupt:dataset-x-100-wide}", "--out", "{tmp}/t"),
     "width 100"),
    ("normaliser-wrong-length", ("sample", "--problem", "tabletop", "--generator", "ddpm",
                                 "--checkpoint", "{corrupt:normaliser-wrong-length}"),
     "normaliser"),
    ("normaliser-all-nan", ("sample", "--problem", "tabletop", "--generator", "ddpm",
                            "--checkpoint", "{corrupt:normaliser-all-nan}"), "not finite"),
    ("checkpoint-json-edited-sample", ("sample", "--problem", "tabletop", "--generator", "ddpm",
                                       "--checkpoint", "{corrupt:checkpoint-json-edited}"),
     "checksum"),
    ("checkpoint-json-edited-run", ("run", "--problem", "tabletop", "--set", "horizon=10",
                                    "--generator", "ddpm", "--generator-set",
                                    "ddpm.checkpoint={corrupt:checkpoint-json-edited}",
                                    "--refiner", "none", "--out", "{tmp}"), "checksum"),
    ("manifest-corrupt-resume", ("run", "--resume", "{corrupt:manifest-corrupt}"),
     "corrupt: Invalid JSON"),
    ("manifest-not-utf8-resume", ("run", "--resume", "{corrupt:manifest-not-utf8}"),
     "corrupt"),
    ("manifest-corrupt-report", ("report", "{corrupt:manifest-corrupt}", "--out", "{tmp}"),
     "corrupt: Invalid JSON"),
    # 9. found by an outsider's pass over the CLI
    ("sample-checkpoint-for-uniform", ("sample", "--problem", "tabletop", "--generator",
                                       "uniform", "--checkpoint", "x.safetensors"),
     "generator 'uniform' takes no --checkpoint (it marks no setting as an option"),
    # 10. found by a second outsider's pass
    ("range-reversed-solve", ("solve", "--problem", "twocar", "--set", "horizon=10", "--set",
                              "obstacle_radius=[1.5,0.5]"), "needs low <= high"),
    ("range-reversed-data", ("data", "--problem", "cartpole", "--problems", "2", "--starts",
                             "1", "--set", "distance=[1.5,0.5]", "--out", "{tmp}/ds"),
     "distance: a range [low, high] needs low <= high"),
    ("range-reversed-run", ("run", *TINY, "--set", "obstacle_radius=[1.0,0.5]", "--out",
                            "{tmp}"), "obstacle_radius"),
    ("mass-negative", ("solve", "--problem", "cartpole", "--set", "pole_mass=[-1,-0.5]"),
     "pole_mass: a range of sizes needs both ends above 0"),
    ("box-range-reversed", ("describe", "quadrotor", "--set",
                            "obstacle_box=[[1,-1],[0,1],[0,1]]"), "obstacle_box.0"),
    ("setting-overflows-run", ("run", *TINY, "--set", "effector_radius=1e308", "--out",
                               "{tmp}"), "gives a constraint violation of inf"),
    # finite in CasADi (4e301 at the box's upper corner), inf in torch's batched V
    ("final-time-overflows", ("solve", "--problem", "twocar", "--set", "t_max=1e300"),
     "gives a constraint violation of"),
    ("setting-overflows-python", ("solve", "--problem", "tabletop", "--set",
                                  "goal_radius=1e308"),
     "gives an overflow: a setting is out of range"),
    ("setting-too-wide-to-sample", ("data", "--problem", "tabletop", "--problems", "2",
                                    "--starts", "1", "--set", "u_max=1e308", "--out",
                                    "{tmp}/ds"), "box bounds too wide to sample"),
    ("workers-past-memory", ("data", "--problem", "twocar", "--problems", "2", "--starts",
                             "1", "--workers", "100000", "--out", "{tmp}/ds"),
     "--workers 100000 (worker processes of about 150 MB each) needs at least"),
    ("scheduler-no-port", ("data", "--problem", "twocar", "--problems", "2", "--starts", "1",
                           "--scheduler", "notanaddress", "--out", "{tmp}/ds"),
     "'notanaddress' is not a Dask scheduler address"),
    ("scheduler-port-not-a-number", ("run", *TINY, "--scheduler", "tcp://127.0.0.1:abc",
                                     "--out", "{tmp}"), "not a Dask scheduler address"),
    ("scheduler-unknown-scheme", ("run", *TINY, "--scheduler", "ftp://x:1", "--out", "{tmp}"),
     "unknown address scheme 'ftp'"),
    ("dask-local-and-workers", ("run", *TINY, "--dask-local", "1", "--out", "{tmp}"),
     "workers sizes the local process pool"),
    ("data-resume-nothing", ("data", "--problem", "twocar", "--problems", "2", "--starts", "1",
                             "--out", "{tmp}/nothere", "--resume"), "nothing to resume in"),
    ("solve-plot-not-png", ("solve", "--problem", "tabletop", "--set", "horizon=10",
                            "--plot", "{tmp}/solve.txt"), "give a name ending in .png"),
    ("data-info-metadata-file", ("data", "info", "{dataset}/metadata.json"),
     "give its folder"),
    ("check-plugin-setting-unknown", ("check", "uniform", "--set", "foo=1"),
     "invalid settings for generator 'uniform': foo"),
    ("check-problem-setting-in-set", ("check", "uniform", "--problem", "twocar", "--set",
                                      "horizon=20"), "settings go in --problem-set"),
    ("check-problem-set-unknown", ("check", "uniform", "--problem", "twocar", "--problem-set",
                                   "horizonx=20"), "invalid settings for problem 'twocar'"),
    ("run-id-a-path", ("run", *TINY, "--out", "{tmp}/runs", "--run-id", "../escape"),
     "folder name"),
    ("leaderboard-run-not-a-run", ("leaderboard", "--run", "{tmp}", "--out", "{tmp}/lb"),
     "not a benchmark run"),
    # 8. messages
    ("config-a-folder", ("run", "--config", "{corrupt:config-folder}"), "is a folder"),
    ("data-invalid-settings", ("data", "--problem", "twocar", "--refiner-set", "max_iter=0",
                               "--out", "{tmp}/ds"), "max_iter"),
    ("scheduler-unreachable", ("data", "--problem", "twocar", "--problems", "1", "--starts",
                               "1", "--scheduler", "tcp://127.0.0.1:9", "--out", "{tmp}/ds"),
     "scheduler"),
]


@pytest.mark.parametrize(("args", "words"), [case[1:] for case in BAD_INPUT],
                         ids=[case[0] for case in BAD_INPUT])
def test_bad_input_is_one_line_and_exit_2(args: tuple[str, ...], words: str, tmp_path: Path,
                                          corrupt: Callable[[str], Path], dataset: Path,
                                          finished_run: Path) -> None:
    (tmp_path / "seeds.toml").write_text('problem = "tabletop"\nseeds = [0, -2]\n')
    before = set(os.listdir(tmp_path))
    filled = []
    for arg in args:
        for marker, value in (("{tmp}", tmp_path), ("{dataset}", dataset),
                              ("{run}", finished_run), ("{runs}", finished_run.parent)):
            arg = arg.replace(marker, str(value))
        if "{corrupt:" in arg:
            head, rest = arg.split("{corrupt:", 1)
            kind, tail = rest.split("}", 1)
            arg = f"{head}{corrupt(kind)}{tail}"
        filled.append(arg)
    before = set(os.listdir(tmp_path))
    line = one_line_error(run_bench(*filled, env={"COLUMNS": "200"}, timeout=180))
    assert words in line, line
    # refused before anything was written (no half-made dataset or run folder)
    assert set(os.listdir(tmp_path)) == before, line


# ---- two commands writing one folder at once --------------------------------------------------
@contextlib.contextmanager
def _held(folder: Path):
    """``folder``'s lock held as a running trajbench command holds it."""
    import fcntl

    from bench.io import LOCK

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK, "a") as file:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        yield


@pytest.mark.parametrize("command", ["data", "train", "run"])
def test_a_folder_another_command_is_writing_is_refused(command, dataset, tmp_path):
    # found by an outsider: two `bench data --out D` at once both exited 0 with one dataset of
    # mixed seeds, two trainings into one folder overwrote each other's checkpoints
    folder = tmp_path / "busy"
    args = {"data": ("data", "--problem", "tabletop", "--set", "horizon=10", "--problems", "1",
                     "--starts", "1", "--workers", "1", "--out", str(folder)),
            "train": ("train", "--problem", "tabletop", "--generator", "ddpm", "--data",
                      str(dataset), "--device", "cpu", "--train-set", "steps=1", "--train-set",
                      "held_out_problems=0", "--out", str(folder)),
            "run": ("run", "--resume", str(folder))}[command]
    if command == "run":  # a run folder exists before its lock is taken: resume one
        succeeded(run_bench("run", *TINY, "--out", str(tmp_path), "--run-id", "busy"))
    with _held(folder):
        line = one_line_error(run_bench(*args))
    assert "another trajbench command is writing" in line, line
    if command != "run":
        assert [p.name for p in folder.iterdir()] == [".trajbench.lock"]  # nothing written
        succeeded(run_bench(*args))  # the lock went with its holder


def test_a_failed_command_removes_the_folder_it_made(tmp_path):
    from bench.errors import BenchError
    from bench.io import writing_folder

    made = tmp_path / "a" / "b"
    with pytest.raises(BenchError, match="boom"), writing_folder(made, "--out"):
        raise BenchError("boom")
    assert not made.exists() and (tmp_path / "a").is_dir()
    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(BenchError), writing_folder(kept, "--out"):
        raise BenchError("boom")
    assert kept.is_dir()  # it was there before


# ---- --resume over damaged finished work: redone, with a warning ----------------------------
def test_resume_redoes_truncated_candidates_and_parts(finished_run: Path, tmp_path: Path):
    import shutil

    run = tmp_path / "runs" / "r"
    shutil.copytree(finished_run, run)
    (run / "results.parquet").unlink()
    candidates = next(p for p in (run / "candidates").glob("*.npy")
                      if not p.name.endswith("-seconds.npy"))
    candidates.write_bytes(candidates.read_bytes()[:100])
    part = sorted((run / "parts").glob("*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:50])
    stderr = succeeded(run_bench("run", "--resume", str(run), "--no-plots",
                                 env={"COLUMNS": "200"}))
    assert "unreadable candidates" in stderr and "unreadable" in stderr.split(
        "candidates", 1)[1]
    _, table = read_results(run)
    _, original = read_results(finished_run)
    assert table.num_rows == original.num_rows
    assert table.column("x").to_pylist() == original.column("x").to_pylist()


def test_data_resume_solves_a_corrupt_shard_again(tmp_path: Path):
    out = tmp_path / "ds"
    args = ("data", "--problem", "tabletop", "--set", "horizon=10", "--problems", "2",
            "--starts", "1", "--problems-per-shard", "1", "--workers", "1", "--out", str(out))
    succeeded(run_bench(*args))
    shard = sorted(out.glob("shard-*.parquet"))[0]
    whole = shard.read_bytes()
    shard.write_bytes(whole[: len(whole) // 2])
    meta = json.loads((out / "metadata.json").read_text())
    meta["complete"] = False
    (out / "metadata.json").write_text(json.dumps(meta))
    stderr = succeeded(run_bench(*args, "--resume", env={"COLUMNS": "200"}))
    assert "unreadable" in stderr and shard.name in stderr
    import pyarrow.parquet as pq

    assert pq.read_table(shard).num_rows == 1


def test_leaderboard_passes_over_one_corrupt_manifest(finished_run: Path, tmp_path: Path):
    import shutil

    results = tmp_path / "results"
    shutil.copytree(finished_run, results / "good")
    record_commit(results / "good")  # a clean tree's commit, however this checkout is
    shutil.copytree(finished_run, results / "bad")
    (results / "bad" / "manifest.json").write_text("{ not json")
    result = run_bench("leaderboard", "--results", str(results), "--out", str(tmp_path / "lb"))
    stderr = succeeded(result)
    assert "corrupt" in stderr and "passed over" in stderr
    assert (tmp_path / "lb" / "tabletop.md").is_file()


# ---- faulty plugins (tests/plugins) -----------------------------------------------------------
def _run_rows(out: Path, *args: str, env: dict[str, str], timeout: float = 180) -> list[dict]:
    result = run_bench("run", "--problem", "tabletop", "--set", "horizon=10", "--problems", "1",
                       "--per-problem", "2", "--workers", "1", "--no-plots", "--out", str(out),
                       "--run-id", "r", *args, env=env, timeout=timeout)
    (out / "stderr.txt").write_text(succeeded(result))
    _, table = read_results(out / "r")
    return table.to_pylist()


def test_a_refiner_that_cannot_build_is_one_line_naming_it(faults, tmp_path):
    for args in (("run", *TINY[:-5], "--refiner", "fault_build", "--out", str(tmp_path)),
                 ("solve", "--problem", "tabletop", "--refiner", "fault_build")):
        line = one_line_error(run_bench(*args, env=faults))
        assert "fault_build" in line and "cannot build" in line, line
    assert not any(tmp_path.iterdir())


def test_a_nan_x_called_converged_is_an_error_row(faults, tmp_path):
    rows = [r for r in _run_rows(tmp_path, "--generator", "uniform", "--refiner", "fault_nan",
                                 env=faults) if r["refiner"] == "fault_nan"]
    assert len(rows) == 2
    assert {r["status"] for r in rows} == {"error"} and not any(r["success"] for r in rows)
    assert all("non-finite" in r["message"] for r in rows)


def test_a_hang_with_signals_blocked_costs_its_rows_not_the_run(faults, tmp_path):
    """The worker's own alarm cannot fire; the parent kills the worker past the limit plus
    the grace, replaces it, records ``time_limit`` and finishes the run."""
    config = tmp_path / "fast.toml"
    config.write_text("time_limit_grace_s = 0.5\n")
    started = time.monotonic()
    rows = _run_rows(tmp_path, "--generator", "uniform", "--refiner", "fault_hang",
                     "--refiner-set", "fault_hang.time_limit_s=0.5", "--config", str(config),
                     env=faults, timeout=120)
    hung = [r for r in rows if r["refiner"] == "fault_hang"]
    assert [r["status"] for r in hung] == ["time_limit", "time_limit"]
    assert all("stopped and replaced" in r["message"] for r in hung)
    assert len([r for r in rows if r["refiner"] == "none"]) == 2
    assert time.monotonic() - started < 100  # not the hour the plugin sleeps


def test_a_refiner_that_crashes_its_process_is_an_error_row(faults, tmp_path):
    rows = [r for r in _run_rows(tmp_path, "--generator", "uniform", "--refiner", "fault_crash",
                                 "--per-problem", "1", env=faults)
            if r["refiner"] == "fault_crash"]
    assert [r["status"] for r in rows] == ["error"]
    assert "died" in rows[0]["message"] and "SIGSEGV" in rows[0]["message"]


def test_data_keeps_a_row_for_every_refiner_exception(faults, tmp_path):
    out = tmp_path / "ds"
    succeeded(run_bench("data", "--problem", "tabletop", "--set", "horizon=10", "--problems",
                        "2", "--starts", "2", "--refiner", "fault_raise", "--workers", "1",
                        "--out", str(out), env=faults))
    from bench.dataset import read_rows

    table = read_rows(out)
    assert table.num_rows == 4
    assert set(table["status"].to_pylist()) == {"error"}


@pytest.mark.parametrize(("generator", "words"), [("fault_shape", "shape"),
                                                  ("fault_raise", "cannot sample"),
                                                  ("fault_none", "NoneType")])
def test_a_faulty_generator_is_rows_in_run_and_one_line_in_sample_and_solve(
        faults, tmp_path, generator, words):
    rows = _run_rows(tmp_path, "--generator", "uniform", generator, env=faults)
    stderr = (tmp_path / "stderr.txt").read_text()
    assert f"generator '{generator}' (model seed 0) failed on 1 of 1 problems" in stderr, stderr
    assert "RuntimeWarning" not in stderr, stderr  # inf V in the tables is not numpy's warning
    bad = [r for r in rows if r["generator"] == generator]
    assert bad and {r["status"] for r in bad} == {"error"}
    assert all(generator in r["message"] and words in r["message"] for r in bad)
    assert {r["status"] for r in rows if r["generator"] == "uniform"} == {"converged"}
    for args in (("sample", "--problem", "tabletop", "--generator", generator),
                 ("solve", "--problem", "tabletop", "--init", generator, "--refiner", "none")):
        line = one_line_error(run_bench(*args, env=faults))
        assert generator in line and words in line, line


def test_a_generator_returning_a_list_of_the_right_shape_is_taken(faults, tmp_path):
    rows = _run_rows(tmp_path, "--generator", "fault_list", env=faults)
    assert {r["status"] for r in rows} == {"converged"}
    assert all(np.all(np.isfinite(r["x0"])) for r in rows)


def test_a_run_without_generator_skips_broken_ones_with_a_warning(faults, tmp_path):
    result = run_bench("run", "--problem", "tabletop", "--set", "horizon=10", "--refiner",
                       "none", "--problems", "1", "--per-problem", "1", "--workers", "1",
                       "--no-plots", "--out", str(tmp_path), "--run-id", "r", env=faults,
                       timeout=300)
    stderr = succeeded(result)
    manifest = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert {"fault_ready", "fault_exit"} <= set(manifest["skipped_generators"])
    assert "fault_ready" in stderr and "fault_exit" in stderr
    assert "uniform" in manifest["generators"]


def test_a_plugin_that_exits_on_import_is_listed_as_broken(faults):
    result = run_bench("list", "--json", env=faults)
    succeeded(result)
    entries = {(e["kind"], e["name"]): e
               for listed in json.loads(result.stdout).values() for e in listed}
    broken = entries["generator", "fault_exit"]
    assert broken["status"] == "broken" and "SystemExit" in broken["reason"]
    typo = entries["generator", "fault_typo"]  # its own module misspelt: not a dependency
    assert typo["status"] == "broken" and "trajbench_faults.genertors" in typo["reason"]
    needs = entries["generator", "fault_needs"]
    assert needs["status"] == "not installed"
    assert "needs module 'trajbench_no_such_dependency'" in needs["reason"]
    assert entries["generator", "uniform"]["status"] == "ok"
    line = one_line_error(run_bench("sample", "--problem", "tabletop", "--generator",
                                    "fault_exit", env=faults))
    assert "fault_exit" in line and "broken" in line


# ---- 9. kill -9: no worker outlives its parent ------------------------------------------------
def _children(pid: int) -> list[int]:
    import psutil

    try:
        return [p.pid for p in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


@pytest.mark.parametrize("command", ["data", "run"])
def test_kill_9_leaves_no_worker_running(tmp_path, command, faults):
    import psutil

    # a slow refiner keeps both workers busy; the resource tracker starts with the pool
    if command == "data":
        args = ["data", "--problem", "tabletop", "--set", "horizon=10", "--problems", "4",
                "--starts", "1", "--problems-per-shard", "1", "--refiner", "fault_hang",
                "--refiner-set", "time_limit_s=60", "--out", str(tmp_path / "ds")]
    else:
        args = ["run", "--problem", "tabletop", "--set", "horizon=10", "--generator", "uniform",
                "--refiner", "fault_hang", "--refiner-set", "fault_hang.time_limit_s=60",
                "--problems", "4", "--per-problem", "1", "--no-plots", "--out", str(tmp_path)]
    process = subprocess.Popen([sys.executable, "-m", "bench", *args, "--workers", "2"],
                               env={**os.environ, **faults}, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    children: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(_children(process.pid)) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)
        children = _children(process.pid)
        assert len(children) >= 3, "expected two workers and the resource tracker"
        time.sleep(1.0)  # the workers are inside their hang
        process.send_signal(signal.SIGKILL)
        process.wait(10)
        deadline = time.monotonic() + 15
        alive = children
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [pid for pid in children if psutil.pid_exists(pid)
                     and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]
        assert not alive, f"orphaned after kill -9: {alive}"
    finally:
        if process.poll() is None:
            process.kill()
        for pid in children:  # none should be left; if the test failed, clean up
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
