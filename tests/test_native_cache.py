"""The native kernel's disk cache (issue 42): nothing it holds may crash or defeat a run.

Each cache entry records the sha256 of its C source and of its library; an entry that does not
match (truncated, replaced by another kernel's library, or by another kernel's library and
record) is built again with a one-line warning, and a library is loaded in this process only
after a child process has loaded it once. Where the cache cannot be written (a read-only
folder, a folder in which the lock cannot be made, a path that is a file) or the compiler
writes nothing, ``violation_backend=auto`` falls back to torch with one warning and an
explicit ``native`` is one clear error (a :class:`~bench.errors.BenchError`: one line, exit
code 2). One pair of tiny kernels is built per module; each test damages a copy of it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch

from bench import seeds
from bench.errors import BenchError
from bench.registry import create_problem
from generators import native
from generators import violation_gradient as vg
from tests.conftest import run_bench
from tests.e2e import PINNED
from tests.test_bad_input import succeeded

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="no C compiler here")
REPO = Path(__file__).resolve().parents[1]
INPUTS = np.array([[0.5, 2.0], [1.0, -1.0], [-2.0, 0.25]])


def product(name: str, unary: object) -> ca.Function:
    """``name``: x -> unary(x0) * x1 (the test kernels: sin_times and cos_times)."""
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [unary(x[0]) * x[1]])


def sin_times() -> ca.Function:
    return product("sin_times", ca.sin)


SIN_TIMES = np.sin(INPUTS[:, :1]) * INPUTS[:, 1:]
# a child process that evaluates sin_times through the cache and prints its values (it builds
# the function itself: importing this module would cost seconds of torch)
CHILD = ("import casadi as ca, numpy as np; from generators import native; "
         "x = ca.SX.sym('x', 2); f = ca.Function('sin_times', [x], [ca.sin(x[0]) * x[1]]); "
         f"print(native.Kernel(f)(np.array({INPUTS.tolist()}))[0].ravel().tolist())")


def entry(function: ca.Function) -> Path:
    """The cache path of ``function``'s library (under the current TRAJBENCH_KERNEL_CACHE)."""
    return native.library_path(native.emit(native.densified(function)), native.compiler())


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache holding sin_times and cos_times, built once for the module."""
    cache = tmp_path_factory.mktemp("kernels")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("TRAJBENCH_KERNEL_CACHE", str(cache))
        native.Kernel(sin_times())
        native.Kernel(product("cos_times", ca.cos))
    return cache


@pytest.fixture
def cache(built: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh copy of the built cache, made the current one (a path this process has not
    loaded a library from: the dynamic loader would hand back a library it already holds)."""
    copy = tmp_path / "kernels"
    shutil.copytree(built, copy)
    monkeypatch.setenv("TRAJBENCH_KERNEL_CACHE", str(copy))
    return copy


def child(cache: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                          cwd=REPO, timeout=120,
                          env={**os.environ, "TRAJBENCH_KERNEL_CACHE": str(cache), **env})


def test_a_truncated_library_is_built_again_not_a_crash(cache):
    """Loaded unchecked, a truncated library killed the process with SIGBUS (exit 135, no
    message), and every later run the same way."""
    library = entry(sin_times())
    library.write_bytes(library.read_bytes()[: library.stat().st_size // 2])
    first = child(cache)
    assert first.returncode == 0, (first.returncode, first.stderr)
    assert first.stderr.splitlines() == [
        f"warning: the kernel cache entry {library} does not match its recorded sha256 "
        f"(truncated or replaced); built it again"]
    np.testing.assert_allclose(eval(first.stdout), SIN_TIMES.ravel(), rtol=1e-15)
    again = child(cache)
    assert (again.returncode, again.stderr) == (0, "")


def test_a_compiler_that_writes_a_library_that_crashes_its_loader_is_refused(cache, tmp_path):
    """A new library is loaded first in a child process: here the compiler writes a truncated
    library, whose loading kills the child with SIGBUS and not this process."""
    good = entry(sin_times()).read_bytes()
    half = tmp_path / "half.so"
    half.write_bytes(good[: len(good) // 2])
    cc = tmp_path / "cc"
    cc.write_text('#!/bin/sh\n[ "$1" = --version ] && { echo "half-cc 1"; exit 0; }\n'
                  f'while [ "$1" != -o ]; do shift; done; cp {half} "$2"\n')
    cc.chmod(0o755)
    done = child(tmp_path / "other-kernels", TRAJBENCH_CC=str(cc))
    assert done.returncode == 1, (done.returncode, done.stderr)  # the error, not a signal
    assert (f"NativeUnavailable: the kernel built by {cc} does not load: the loading process "
            f"died of SIGBUS") in done.stderr


@pytest.mark.parametrize("replaced", ["library", "library and record"])
def test_another_kernels_library_under_the_name_is_not_used(cache, replaced, capsys):
    """A loadable library of other content under the kernel's name (a copy, a hash clash,
    a hand-made cache) is built again, not used: it gave cos(x0) x1 for sin(x0) x1."""
    library, foreign = entry(sin_times()), entry(product("cos_times", ca.cos))
    shutil.copyfile(foreign, library)
    why = "does not match its recorded sha256 (truncated or replaced)"
    if replaced == "library and record":
        shutil.copyfile(foreign.with_suffix(".json"), library.with_suffix(".json"))
        why = "records another kernel's source"
    np.testing.assert_allclose(native.Kernel(sin_times())(INPUTS)[0], SIN_TIMES, rtol=1e-15)
    assert capsys.readouterr().err.splitlines() == [
        f"warning: the kernel cache entry {library} {why}; built it again"]


# where the kernel cannot be built: (the fault's environment, what the one line says)
FAULTS = {
    "compiler-writes-nothing": ({"TRAJBENCH_CC": "true"}, "exited 0 but wrote no library"),
    "cache-read-only": ({"TRAJBENCH_KERNEL_CACHE": "/proc/trajbench-kernels"},
                        "the kernel cache /proc/trajbench-kernels cannot be written"),
    "no-lock-in-cache": ({"TRAJBENCH_KERNEL_CACHE": "/proc"},
                         "the kernel cache /proc cannot be written"),
    "cache-is-a-file": ({"TRAJBENCH_KERNEL_CACHE": "{file}"}, "is a file, not a folder"),
}


@pytest.fixture
def fault(request, tmp_path, monkeypatch) -> Iterator[str]:
    """The environment of one of :data:`FAULTS` set; what its message says."""
    (tmp_path / "file").write_text("not a folder")
    env, says = FAULTS[request.param]
    monkeypatch.setenv("TRAJBENCH_KERNEL_CACHE", str(tmp_path / "kernels"))
    for key, value in env.items():
        monkeypatch.setenv(key, value.format(file=tmp_path / "file"))
    vg._native.cache_clear()
    vg._warn_fallback.cache_clear()
    yield says
    vg._native.cache_clear()
    vg._warn_fallback.cache_clear()


@pytest.mark.parametrize("fault", list(FAULTS), indirect=True)
def test_where_the_kernel_cannot_be_built_auto_uses_torch_and_native_says_why(fault, capsys):
    """These were an OSError (every row of a run an error, exit 0); now auto falls back with
    one warning per problem and an explicit native is one line (exit code 2)."""
    problem = create_problem("tabletop", {"horizon": 7})
    assert vg.choose("auto", 4096, problem) == "torch"
    assert vg.choose("auto", 4096, problem) == "torch"
    (warning,) = capsys.readouterr().err.splitlines()
    assert warning.startswith("warning: violation_backend auto for problem 'tabletop' uses "
                              "torch, not the native kernel: ") and fault in warning
    x = torch.zeros((2, problem.n), dtype=torch.float64)
    y = torch.as_tensor(seeds.held_out_params(problem, 0, 2))
    with pytest.raises(BenchError) as refused:
        vg.value_and_gradient(problem, x, y, 1e-3, "native")
    assert str(refused.value).startswith("backend 'native' for problem 'tabletop': ")
    assert fault in str(refused.value) and "\n" not in str(refused.value)


@pytest.mark.parametrize("fault", ["cache-read-only"], indirect=True)
def test_where_the_kernel_cannot_be_built_fast_is_autos_choice_with_one_warning(fault, capsys):
    problem = create_problem("tabletop", {"horizon": 7})
    assert [vg.choose("fast", rows, problem) for rows in (20, 4096, 20)] == [
        "casadi", "torch", "casadi"]
    (warning,) = capsys.readouterr().err.splitlines()  # once, not once per choice
    assert warning.startswith("warning: violation_backend fast for problem 'tabletop' uses "
                              "auto's choice, not the native kernel: ") and fault in warning


def test_fast_is_the_native_kernel_at_any_size_where_it_builds(tmp_path, monkeypatch):
    monkeypatch.setenv("TRAJBENCH_KERNEL_CACHE", str(tmp_path / "kernels"))
    vg._native.cache_clear()
    try:
        problem = create_problem("tabletop", {"horizon": 7})
        assert vg.choose("fast", 20, problem) == "native"
        assert vg.choose("auto", 20, problem) == "casadi"  # auto waits on no compiler here
    finally:
        vg._native.cache_clear()


def test_bench_sample_above_512_rows_with_an_unwritable_cache_uses_torch():
    """A read-only home on a cluster: bench sample with auto above 512 rows exited 2 on the
    lock file; it samples, with torch, and says so once."""
    done = run_bench("sample", "--problem", "tabletop", "--generator", "guided",
                     "--set", "horizon=10", "--problems", "1", "--per-problem", "513",
                     "--generator-set", "base=ddpm", "--generator-set", f"checkpoint={PINNED}",
                     "--sampler", "ddim", "--steps", "2", "--generator-set", "polish_steps=1",
                     env={"TRAJBENCH_KERNEL_CACHE": "/proc", "OMP_NUM_THREADS": "1"})
    assert succeeded(done).splitlines() == [
        "warning: violation_backend auto for problem 'tabletop' uses torch, not the native "
        "kernel: the kernel cache /proc cannot be written (No such file or directory); set "
        "TRAJBENCH_KERNEL_CACHE to a writable folder"]
    assert "513 samples" in done.stdout
