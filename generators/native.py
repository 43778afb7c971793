"""A CasADi SX function as a C kernel that evaluates it on many rows at once.

CasADi evaluates an SX function one input at a time (``Function.map`` loops over the rows).
This module writes the function's instruction list (the same straight-line algorithm CasADi
interprets and its own code generator prints) as the body of one C loop over the rows, with
every input and output held row-major by component, (nnz, rows), so each load and store is
contiguous and the compiler vectorises the loop (``#pragma omp simd``). The system's C compiler
builds it once into a shared library, cached on disk by the source's hash with a record of
the library's sha256 (an entry that does not match it is built again, with a warning); it is
loaded with ctypes, which releases the GIL while it runs.

The arithmetic is IEEE double, compiled without fast-math, fused multiply-adds or
host-specific instructions, so the values are CasADi's own up to the last bits of the math
library's sin and cos (on the 2-core development machine they were equal bit for bit), and one
cached library runs on any machine of its architecture.

Its speed against CasADi's loop, torch and torch.compile: ``python
benchmarks/violation_speed.py`` (docs/measurements/guided.md#backends).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import BenchError, OutputError
from bench.io import write_atomic

FLAGS = ("-O2", "-ffp-contract=off", "-fopenmp-simd", "-shared", "-fPIC")


class NativeUnavailable(BenchError):
    """This function cannot become a kernel here (no C compiler, an operation the emitter
    does not know, or a compile error); the message says which."""


def compiler() -> str | None:
    """The C compiler: $TRAJBENCH_CC, else cc, gcc or clang on the PATH, else None."""
    chosen = os.environ.get("TRAJBENCH_CC")
    if chosen:
        return shutil.which(chosen)
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


def cache_dir() -> Path:
    """$TRAJBENCH_KERNEL_CACHE, else $XDG_CACHE_HOME/trajbench/kernels (~/.cache by default)."""
    chosen = os.environ.get("TRAJBENCH_KERNEL_CACHE")
    if chosen:
        return Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "trajbench" / "kernels"


# C for each CasADi operation, by the name after OP_; {0} and {1} are the operands.
_BINARY = {
    "ADD": "{0} + {1}", "SUB": "{0} - {1}", "MUL": "{0} * {1}", "DIV": "{0} / {1}",
    "POW": "pow({0}, {1})", "CONSTPOW": "pow({0}, {1})", "ATAN2": "atan2({0}, {1})",
    "FMIN": "fmin({0}, {1})", "FMAX": "fmax({0}, {1})", "FMOD": "fmod({0}, {1})",
    "COPYSIGN": "copysign({0}, {1})", "HYPOT": "hypot({0}, {1})",
    "LT": "(double) ({0} < {1})", "LE": "(double) ({0} <= {1})",
    "EQ": "(double) ({0} == {1})", "NE": "(double) ({0} != {1})",
    "AND": "(double) ({0} && {1})", "OR": "(double) ({0} || {1})",
    "IF_ELSE_ZERO": "({0} ? {1} : 0.0)",
}
_UNARY = {
    "ASSIGN": "{0}", "NEG": "-{0}", "SQ": "{0} * {0}", "TWICE": "2.0 * {0}", "INV": "1.0 / {0}",
    "NOT": "(double) (!{0})", "FABS": "fabs({0})", "SQRT": "sqrt({0})", "EXP": "exp({0})",
    "LOG": "log({0})", "SIN": "sin({0})", "COS": "cos({0})", "TAN": "tan({0})",
    "ASIN": "asin({0})", "ACOS": "acos({0})", "ATAN": "atan({0})", "SINH": "sinh({0})",
    "COSH": "cosh({0})", "TANH": "tanh({0})", "ASINH": "asinh({0})", "ACOSH": "acosh({0})",
    "ATANH": "atanh({0})", "FLOOR": "floor({0})", "CEIL": "ceil({0})", "ERF": "erf({0})",
    "LOG1P": "log1p({0})", "EXPM1": "expm1({0})",
    # CasADi's sign: -1, 1, or the argument itself at 0 (and NaN)
    "SIGN": "({0} < 0.0 ? -1.0 : ({0} > 0.0 ? 1.0 : {0}))",
}


def emit(function: Any, name: str = "kernel") -> str:
    """C source of ``void name(const double* in_0, ..., double* out_0, ..., long rows)``: the
    SX ``function`` on every row, input i held as (nnz_i, rows), output j as (nnz_j, rows)."""
    lines = instructions(function, lambda i, j: f"in_{i}[{j} * rows + r]",
                         lambda i, j: f"out_{i}[{j} * rows + r]")
    work = ", ".join(f"w{i}" for i in range(function.sz_w()))
    arguments = ", ".join([f"const double* restrict in_{i}" for i in range(function.n_in())]
                          + [f"double* restrict out_{j}" for j in range(function.n_out())])
    body = "\n    ".join(lines)
    return (f"/* {function.name()}, written by trajbench's generators.native */\n"
            f"#include <math.h>\n"
            f"void {name}({arguments}, long rows) {{\n"
            f"  #pragma omp simd\n"
            f"  for (long r = 0; r < rows; ++r) {{\n"
            f"    double {work};\n"
            f"    {body}\n"
            f"  }}\n"
            f"}}\n")


def instructions(function: Any, load: Any, store: Any) -> list[str]:
    """The SX ``function``'s algorithm as C statements on work variables w0, w1, ..., where
    ``load(i, j)`` is the C expression of input i's nonzero j and ``store(i, j)`` the place of
    output i's nonzero j."""
    import casadi as ca

    if not function.is_a("SXFunction"):
        raise NativeUnavailable(f"{function.name()} is not an SX function")
    op_names = {getattr(ca, a): a[3:] for a in dir(ca) if a.startswith("OP_")}
    lines = []
    for k in range(function.n_instructions()):
        op = op_names.get(function.instruction_id(k), str(function.instruction_id(k)))
        operands, result = function.instruction_input(k), function.instruction_output(k)
        if op == "CONST":
            value = float(function.instruction_constant(k))
            lines.append(f"w{result[0]} = {_literal(value)};")
        elif op == "INPUT":
            lines.append(f"w{result[0]} = {load(operands[0], operands[1])};")
        elif op == "OUTPUT":
            lines.append(f"{store(result[0], result[1])} = w{operands[0]};")
        elif op in _BINARY:
            lines.append(f"w{result[0]} = "
                         + _BINARY[op].format(*(f"w{i}" for i in operands[:2])) + ";")
        elif op in _UNARY:
            lines.append(f"w{result[0]} = " + _UNARY[op].format(f"w{operands[0]}") + ";")
        else:
            raise NativeUnavailable(f"{function.name()}: operation {op} has no C form here")
    return lines


def _literal(value: float) -> str:
    if np.isnan(value):
        return "NAN"
    if np.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return repr(value)


class Kernel:
    """A compiled SX function: ``kernel(*inputs)`` with input i as (rows, nnz_i) arrays, or
    one row (nnz_i,) broadcast to every row, returns each output as (rows, nnz_j) float64."""

    def __init__(self, function: Any):
        dense = densified(function)
        self.name = function.name()
        self.n_in = [int(dense.nnz_in(i)) for i in range(dense.n_in())]
        self.n_out = [int(dense.nnz_out(j)) for j in range(dense.n_out())]
        self._function = load_library(emit(dense))

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        if len(inputs) != len(self.n_in):
            raise ValueError(f"{self.name} takes {len(self.n_in)} inputs, got {len(inputs)}")
        rows = max((np.asarray(a).shape[0] for a in inputs if np.ndim(a) == 2), default=1)
        columns = []
        for index, (array, nnz) in enumerate(zip(inputs, self.n_in, strict=True)):
            array = np.asarray(array, dtype=np.float64)
            if array.ndim == 1:
                array = np.broadcast_to(array, (rows, array.shape[0]))
            if array.shape != (rows, nnz):
                raise ValueError(f"{self.name}: input {index} has shape {array.shape}, "
                                 f"expected ({rows}, {nnz})")
            columns.append(np.ascontiguousarray(array.T))
        results = [np.zeros((nnz, rows)) for nnz in self.n_out]
        pointers = [a.ctypes.data_as(ctypes.c_void_p) for a in (*columns, *results)]
        self._function(*pointers, ctypes.c_long(rows))
        return [r.T for r in results]


def densified(function: Any) -> Any:
    """``function`` with dense outputs, so output j's nonzero i is its entry i (what
    :class:`Kernel` compiles)."""
    import casadi as ca

    if not function.is_a("SXFunction"):
        raise NativeUnavailable(f"{function.name()} is not an SX function")
    inputs = function.sx_in()
    return ca.Function(function.name(), inputs,
                       [ca.densify(out) for out in function.call(inputs)])


def load_library(source: str) -> Any:
    """The kernel of ``source`` from the disk cache, built there first when absent or when
    the entry does not match its record (one process builds, the others wait on its lock).

    Nothing is loaded into this process unchecked: a library mapped from a truncated file
    kills the process with SIGBUS, so each entry is trial-loaded in a child process once when
    built, and every later load first checks the file against the sha256 recorded then."""
    cc = compiler()
    if cc is None:
        raise NativeUnavailable("no C compiler found (set TRAJBENCH_CC, or install cc)")
    library = library_path(source, cc)
    if _mismatch(library, source) is None:
        return _open(library, cc)
    folder = library.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = open(library.with_suffix(".lock"), "w")
    except OSError as error:
        raise _unwritable(folder, error) from None
    with lock:
        _lock(lock)
        why = _mismatch(library, source)  # again: another process may have built it meanwhile
        if why is not None:
            _build(cc, source, library)
            if why != _ABSENT:
                warn(f"the kernel cache entry {library} {why}; built it again")
    return _open(library, cc)


_ABSENT = "is absent"


def warn(message: str) -> None:
    """One warning line on stderr, as the CLI writes its own."""
    sys.stderr.write(f"warning: {message}\n")
    sys.stderr.flush()


def _record_path(library: Path) -> Path:
    return library.with_suffix(".json")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _mismatch(library: Path, source: str) -> str | None:
    """Why the cache entry at ``library`` may not be loaded for ``source`` (None: it may):
    absent, no record of its hashes, or a library or source other than the recorded ones."""
    try:
        recorded = _record_path(library).read_bytes()
    except OSError:
        return _ABSENT if not library.exists() else "has no record of its sha256"
    try:
        record = json.loads(recorded)
        library_hash, source_hash = record["library_sha256"], record["source_sha256"]
    except (ValueError, TypeError, KeyError):
        return "has a corrupt record"
    if source_hash != _sha256(source.encode()):
        return "records another kernel's source"
    try:
        content = library.read_bytes()
    except OSError:
        return "has a record but no library"
    if library_hash != _sha256(content):
        return "does not match its recorded sha256 (truncated or replaced)"
    return None


def _open(library: Path, cc: str) -> Any:
    try:
        function = ctypes.CDLL(str(library)).kernel
    except (OSError, AttributeError) as error:
        raise NativeUnavailable(f"the kernel built by {cc} does not load: {error}") from None
    function.restype = None
    return function


def _unwritable(folder: Path, error: BaseException) -> NativeUnavailable:
    if folder.exists() and not folder.is_dir():
        why = "is a file, not a folder"
    else:
        why = f"cannot be written ({getattr(error, 'strerror', None) or error})"
    return NativeUnavailable(f"the kernel cache {folder} {why}; set TRAJBENCH_KERNEL_CACHE to "
                             f"a writable folder")


def library_path(source: str, cc: str) -> Path:
    """Where the cache keeps the library of ``source`` built by ``cc``: named by the hash of
    the source, the compiler and its version, the flags and the platform. Beside it,
    ``<name>.json`` records the sha256 of the source and of the library."""
    key = hashlib.sha256("\n".join([source, cc, _version(cc), *FLAGS, platform.machine(),
                                    sys.platform]).encode()).hexdigest()[:32]
    return cache_dir() / f"{key}.so"


def _lock(file: Any) -> None:
    """Hold an exclusive lock on ``file`` until it is closed (POSIX; elsewhere none: two
    processes may then both compile, and the second replace is as atomic as the first)."""
    try:
        import fcntl
    except ImportError:
        return
    fcntl.flock(file, fcntl.LOCK_EX)


def _build(cc: str, source: str, library: Path) -> None:
    """Compile ``source`` in a folder of its own beside ``library``, load it once in a child
    process, and only then move it into place and write its record."""
    try:
        with tempfile.TemporaryDirectory(dir=library.parent) as work:
            c_file, built = Path(work) / "kernel.c", Path(work) / "kernel.so"
            c_file.write_text(source)
            _compile(cc, c_file, built)
            _trial_load(cc, built)
            record = {"source_sha256": _sha256(source.encode()),
                      "library_sha256": _sha256(built.read_bytes()), "compiler": cc,
                      "version": _version(cc), "flags": list(FLAGS)}
            os.replace(built, library)
            write_atomic(_record_path(library), json.dumps(record, indent=1).encode())
    except (OSError, OutputError) as error:
        raise _unwritable(library.parent, error) from None


def _compile(cc: str, c_file: Path, built: Path) -> None:
    try:
        done = subprocess.run([cc, *FLAGS, str(c_file), "-o", str(built), "-lm"],
                              capture_output=True, text=True)
    except OSError as error:
        raise NativeUnavailable(f"the C compiler {cc} does not run: {error}") from None
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise NativeUnavailable(f"the C compiler {cc} failed: {last}")
    if not built.is_file() or built.stat().st_size == 0:
        raise NativeUnavailable(f"the C compiler {cc} exited 0 but wrote no library")


def _trial_load(cc: str, built: Path) -> None:
    """Load ``built`` in a child process, where a crash (SIGBUS, SIGSEGV in a constructor)
    takes down only the child."""
    code = "import ctypes, sys; ctypes.CDLL(sys.argv[1]).kernel"
    try:
        done = subprocess.run([sys.executable, "-I", "-S", "-c", code, str(built)],
                              capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as error:
        raise NativeUnavailable(f"the kernel built by {cc} could not be tried: "
                                f"{error}") from None
    if done.returncode != 0:
        if done.returncode < 0:
            try:
                name = signal.Signals(-done.returncode).name
            except ValueError:  # a signal with no name here
                name = f"signal {-done.returncode}"
            why = f"the loading process died of {name}"
        else:
            why = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise NativeUnavailable(f"the kernel built by {cc} does not load: {why}")


def _version(cc: str) -> str:
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True,
                              timeout=30).stdout.splitlines()[0]
    except (OSError, IndexError, subprocess.SubprocessError):
        return ""
