"""`bench data`: the same rows whatever runs them, resumable after a kill, honest metadata."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench import seeds
from bench.dataset import load_dataset, read_rows
from bench.errors import BenchError
from bench.io import LOCK
from bench.registry import create_problem
from bench.running import data
from bench.running.execution import ExecutionSettings
from tests.conftest import run_bench

SMALL = {"horizon": 20}


def _spec(problems: int = 6, starts: int = 2, per_shard: int = 2, **extra) -> data.GenerationSpec:
    problem = create_problem("tabletop", SMALL)
    from bench.registry import plugin_class

    # what `bench data --problem tabletop` asks of IPOPT: the default preset's margin
    ipopt = plugin_class("refiner", "ipopt")
    refiner = ipopt({ipopt.margin_setting: problem.presets["default"]["margin"]})
    return data.GenerationSpec(
        problem="tabletop", problem_settings=problem.settings.model_dump(mode="json"),
        refiner="ipopt", refiner_settings=refiner.settings.model_dump(mode="json"), seed=0,
        problems=problems, starts=starts, problems_per_shard=per_shard, **extra)


def _rows(path: Path) -> dict[str, list]:
    table = read_rows(path)
    columns = ("problem_index", "start", "status", "kept", "objective", "x", "y")
    return {c: table[c].to_pylist() for c in columns}


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("one") / "ds"
    data.generate(_spec(), out, ExecutionSettings(workers=1))
    return out


def test_two_workers_make_the_same_dataset(one_worker, tmp_path):
    out = tmp_path / "ds"
    meta = data.generate(_spec(), out, ExecutionSettings(workers=2))
    assert meta.complete and meta.rows == 12
    assert _rows(out) == _rows(one_worker)


def test_dask_local_cluster_makes_the_same_dataset(one_worker, tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "ds"
    data.generate(_spec(), out, ExecutionSettings(dask_local=2))
    assert _rows(out) == _rows(one_worker)


def test_killed_run_resumes_to_the_same_dataset(one_worker, tmp_path):
    out = tmp_path / "ds"
    args = ["data", "--problem", "tabletop", "--set", "horizon=20", "--problems", "6",
            "--starts", "2", "--problems-per-shard", "2", "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "bench", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("shard-*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = len(list(out.glob("shard-*.parquet")))
    assert 1 <= finished < 3, "the kill should land part-way"
    assert not data.read_meta(out).complete
    again = run_bench(*args)
    assert again.returncode == 2 and "--resume" in again.stderr
    resumed = run_bench(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert data.read_meta(out).complete
    assert _rows(out) == _rows(one_worker)
    left = [p for p in out.iterdir() if p.name.startswith(".") and p.name != LOCK]
    assert not left, "temporary files left"
    # a complete dataset resumed again solves nothing and says so (it said "0% succeeded")
    complete = run_bench(*args, "--resume")
    assert complete.returncode == 0, complete.stderr
    assert "nothing left to solve" in complete.stderr and "succeeded" not in complete.stderr


def test_resume_with_other_settings_is_refused(one_worker):
    with pytest.raises(BenchError, match="starts differ"):
        data.generate(_spec(starts=3), one_worker, ExecutionSettings(workers=1), resume=True)
    result = run_bench("data", "--problem", "twocar", "--problems", "2", "--out",
                       str(one_worker), "--resume")
    assert result.returncode == 2 and "problem" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_dataset_from_before_a_new_setting_still_resumes(one_worker, tmp_path):
    """A dataset made before a problem or refiner gained a setting (the two-car's final_time,
    added by the optimal-control API) records no value for it; resuming it under the new
    setting's default is no difference, while a changed value still is."""
    import shutil

    out = tmp_path / "old"
    shutil.copytree(one_worker, out)
    meta = json.loads((out / "metadata.json").read_text())
    del meta["spec"]["problem_settings"]["final_time"], meta["spec"]["refiner_settings"]["max_iter"]
    (out / "metadata.json").write_text(json.dumps(meta))
    again = data.generate(_spec(), out, ExecutionSettings(workers=1), resume=True)
    assert again.complete and _rows(out) == _rows(one_worker)
    with pytest.raises(BenchError, match="problem_settings differ"):
        longer = {**_spec().problem_settings, "horizon": 21}
        data.generate(_spec().model_copy(update={"problem_settings": longer}), out,
                      ExecutionSettings(workers=1), resume=True)


def test_info_reports_what_is_in_the_files(one_worker):
    result = run_bench("data", "info", str(one_worker), "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    rows = _rows(one_worker)
    assert info["rows"] == len(rows["status"]) == 12 and info["problems"] == 6
    assert info["kept"] == sum(rows["kept"])
    assert info["status_counts"] == {s: rows["status"].count(s) for s in set(rows["status"])}
    assert info["complete"] is True
    kept = [o for o, k in zip(rows["objective"], rows["kept"], strict=True) if k]
    assert info["objective"]["mean"] == pytest.approx(np.mean(kept))


def test_loaded_dataset_holds_the_kept_solutions(one_worker):
    problem = create_problem("tabletop", SMALL)
    dataset = load_dataset(one_worker, problem)
    assert dataset.x.shape == (dataset.meta.kept, problem.n)
    assert dataset.y.shape == (dataset.meta.kept, problem.k)
    assert np.all(problem.violation(dataset.x, dataset.y) < 1e-3)
    with pytest.raises(BenchError, match="other 'tabletop' settings"):
        load_dataset(one_worker, create_problem("tabletop"))
    with pytest.raises(BenchError, match="of 'tabletop', not 'twocar'"):
        load_dataset(one_worker, create_problem("twocar"))


def test_final_time_cut_off_drops_slow_solutions(tmp_path):
    out = tmp_path / "ds"
    meta = data.generate(_spec(problems=2, per_shard=2, max_final_time=5.2), out,
                         ExecutionSettings(workers=1))
    table = read_rows(out)
    for t, success, kept in zip([x[0] for x in table["x"].to_pylist()],
                                table["success"].to_pylist(), table["kept"].to_pylist(),
                                strict=True):
        assert kept == (success and t <= 5.2)
    assert meta.kept == sum(table["kept"].to_pylist())


def test_corrupt_or_foreign_directories_are_one_line_errors(tmp_path):
    (tmp_path / "metadata.json").write_text("{not json")
    result = run_bench("data", "info", str(tmp_path))
    assert result.returncode == 2 and "corrupt" in result.stderr
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    result = run_bench("data", "--problem", "tabletop", "--out", str(other))
    assert result.returncode == 2 and "not a trajbench dataset" in result.stderr


def test_training_and_test_streams_are_disjoint():
    for name in ("tabletop", "twocar"):
        problem = create_problem(name)
        train = seeds.training_params(problem, 0, 300)
        test = seeds.held_out_params(problem, 0, 300)
        rows = {tuple(np.round(r, 12)) for r in train}
        assert not any(tuple(np.round(r, 12)) in rows for r in test)
        # an instance does not depend on how many are drawn
        np.testing.assert_array_equal(seeds.training_params(problem, 0, 5), train[:5])


def test_scheduler_address_run_pauses_the_worker_profiler_and_resumes_it():
    """``--scheduler ADDRESS`` (a cluster this run did not start): the workers' statistical
    profiler (about 9% of the solves on 2 cores) is stopped while the run holds the workers and
    running again after, so a shared cluster is left as it was found."""
    distributed = pytest.importorskip("distributed")
    from bench.running.execution import executor

    def profiler_running(dask_worker=None) -> bool:
        worker = dask_worker or distributed.get_worker()
        return worker.periodic_callbacks["profile"].is_running()

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        assert all(client.run(profiler_running).values())
        with executor(ExecutionSettings(scheduler=cluster.scheduler_address)) as ex:
            assert ex.submit(profiler_running).result() is False
        assert all(client.run(profiler_running).values())


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_run_stops_its_workers_and_says_how_to_resume(one_worker, tmp_path,
                                                                      signum):
    """``kill PID`` (SIGTERM) or Ctrl-C (SIGINT, to the whole process group as a terminal sends
    it): exit 130 with one line and no traceback, no worker left running, finished shards kept,
    and ``--resume`` completes the same rows."""
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "ds"
    args = ["data", "--problem", "tabletop", "--set", "horizon=20", "--problems", "6",
            "--starts", "2", "--problems-per-shard", "1", "--workers", "2", "--out", str(out)]
    # SIGINT at its default in the child, as in a terminal: a test run started in the
    # background by a non-interactive shell inherits SIGINT ignored, and Python then keeps it
    # ignored (the run finished and exited 0 in two clean-clone CI runs started that way)
    proc = subprocess.Popen([sys.executable, "-m", "bench", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)
    deadline = time.monotonic() + 120
    while not list(out.glob("shard-*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = psutil.Process(proc.pid).children(recursive=True)
    if signum == signal.SIGINT:
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith(
        "bench: interrupted; finished work is kept")
    assert "--resume" in err
    psutil.wait_procs(workers, timeout=10)
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    assert 1 <= len(list(out.glob("shard-*.parquet"))) < 6, "the signal should land part-way"
    resumed = run_bench(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert _rows(out) == _rows(one_worker)


def test_stopping_a_pool_waits_for_its_manager_thread():
    """stop_pool (the path of Ctrl-C and SIGTERM) ends the pool's manager thread before it
    returns. Left running, the thread races the interpreter's exit hook, which writes to the
    thread's closed wake-up pipe: an 'OSError: Bad file descriptor' traceback after the
    one-line message (a loaded CI run showed it). The wait once looked the thread up after
    shutdown(wait=False), which forgets it, and so never waited."""
    from bench.running import execution

    for _ in range(3):
        pool = execution.new_pool(1)
        future = pool.submit(time.sleep, 30)
        deadline = time.monotonic() + 60
        while not future.running() and time.monotonic() < deadline:
            time.sleep(0.01)
        manager = execution.manager_thread(pool)
        assert manager is not None and manager.is_alive()
        execution.stop_pool(pool)
        assert not manager.is_alive()
