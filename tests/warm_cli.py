"""A warm `python -m bench` for the tests: every call is still a process of its own, forked
from a server that has imported torch, CasADi, pyarrow and the CLI once.

Each `bench` subprocess of the suite spent 1-3 CPU seconds importing before it did anything
(about 200 of them); forked from a server that imported them, a call starts at once and is
otherwise what `subprocess.run([python, "-m", "bench", ...])` gives: its own pid, argv, cwd,
environment and `sys.path`, stdin from /dev/null, stdout and stderr captured, the exit code (a
signal as -N), atexit handlers run at its end, and a timeout that kills it. What differs is
only what a fork inherits: modules imported before the call. So a call falls back to a plain
subprocess where that could matter:

- an interpreter other than this one (a fresh venv);
- an environment variable read when an interpreter or a library starts (``PYTHON*`` other
  than PYTHONPATH, ``LD_*``, ``MALLOC_*``, thread counts, ...) whose value no server of this
  process started with: a server is started per distinct set of them at its second call, at
  most ``_MAX_SERVERS``;
- ``TRAJBENCH_TEST_FRESH_CLI=1`` in the environment (every call plain, to compare);
- a call made while another thread's call holds the server.

A call ends as the interpreter's exit does (threads joined, atexit handlers run, streams
flushed) but without tearing its modules down (see ``_exit_as_the_interpreter_does``).

Run as a script, this file is the server: it reads one JSON request per line on stdin and
answers one per line on stdout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

# Read when an interpreter, the C library or a numeric library starts: a forked call must
# see the values its server started with.
_STARTUP_PREFIXES = ("PYTHON", "LD_", "MALLOC_", "GLIBC_", "OMP_", "MKL_", "OPENBLAS_",
                     "KMP_", "GOTO", "CUDA", "TORCH", "PYTORCH", "MPL", "HOME", "XDG_", "LANG",
                     "LC_")
_MAX_SERVERS = 3
# Imported by the server before it forks: what most `bench` commands import anyway.
_PRELOAD = ("numpy", "torch", "casadi", "pyarrow", "pyarrow.parquet", "pydantic", "rich",
            "rich.console", "rich.progress", "matplotlib", "bench.cli.main", "bench.registry",
            "bench.running.execution", "problems.tabletop", "problems.twocar",
            "refiners.ipopt", "generators.diffusion.model")


def _startup_env(env: dict[str, str]) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((key, value) for key, value in env.items()
                        if key.startswith(_STARTUP_PREFIXES) and key != "PYTHONPATH"))


class _Server:
    def __init__(self, env: dict[str, str]) -> None:
        self.process = subprocess.Popen(
            [sys.executable, __file__], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            env=env, text=True, cwd=str(Path(__file__).resolve().parents[1]))
        self.lock = threading.Lock()
        self.broken = False

    def call(self, request: dict[str, Any]) -> dict[str, Any] | None:
        try:
            assert self.process.stdin is not None and self.process.stdout is not None
            self.process.stdin.write(json.dumps(request) + "\n")
            self.process.stdin.flush()
            line = self.process.stdout.readline()
        except (BrokenPipeError, OSError):
            line = ""
        if not line:
            self.broken = True
            return None
        return json.loads(line)

    def close(self) -> None:
        try:
            if self.process.stdin is not None:
                self.process.stdin.close()
            self.process.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            self.process.kill()


_servers: dict[tuple[tuple[str, str], ...], _Server] = {}
_calls: dict[tuple[tuple[str, str], ...], int] = {}
_servers_lock = threading.Lock()


def _server_for(full_env: dict[str, str]) -> _Server | None:
    """The server of this start-up environment; None for its first call (a server costs a
    few seconds to start, more than one plain call) or past ``_MAX_SERVERS``."""
    key = _startup_env(full_env)
    with _servers_lock:
        _calls[key] = _calls.get(key, 0) + 1
        if _calls[key] < 2:
            return None
        server = _servers.get(key)
        if server is not None and (server.broken or server.process.poll() is not None):
            del _servers[key]
            server = None
        if server is None:
            if len(_servers) >= _MAX_SERVERS:
                return None
            base = {k: v for k, v in os.environ.items()
                    if not k.startswith(_STARTUP_PREFIXES) or k == "PYTHONPATH"}
            server = _servers[key] = _Server({**base, **dict(key)})
        return server


def close_servers() -> None:
    with _servers_lock:
        for server in _servers.values():
            server.close()
        _servers.clear()


def run(args: list[str], full_env: dict[str, str], python: str, timeout: float,
        cwd: str | None) -> subprocess.CompletedProcess[str] | None:
    """`python -m bench ARGS` forked from a warm server; None where a plain subprocess must
    run it instead (see the module docstring)."""
    if python != sys.executable or full_env.get("TRAJBENCH_TEST_FRESH_CLI") == "1":
        return None
    server = _server_for(full_env)
    if server is None or not server.lock.acquire(blocking=False):
        return None
    try:
        answer = server.call({"args": args, "env": full_env, "timeout": timeout,
                              "cwd": os.path.abspath(cwd or os.getcwd())})
    finally:
        server.lock.release()
    if answer is None:
        return None
    command = [python, "-m", "bench", *args]
    try:
        stdout = Path(answer["stdout"]).read_text(errors="replace")
        stderr = Path(answer["stderr"]).read_text(errors="replace")
    finally:
        for name in ("stdout", "stderr"):
            Path(answer[name]).unlink(missing_ok=True)
    if answer["timed_out"]:
        raise subprocess.TimeoutExpired(command, timeout, output=stdout, stderr=stderr)
    return subprocess.CompletedProcess(command, answer["returncode"], stdout, stderr)


# ---- the server ------------------------------------------------------------------------------

def _serve() -> dict[str, Any]:
    """Answer requests until stdin closes; return (in the forked child only) the request the
    child is to run."""
    import importlib
    import select

    requests, answers = sys.stdin, sys.stdout
    for name in _PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    while True:
        line = requests.readline()
        if not line:
            sys.exit(0)
        request = json.loads(line)
        out_fd, out_path = tempfile.mkstemp(prefix="bench-stdout-")
        err_fd, err_path = tempfile.mkstemp(prefix="bench-stderr-")
        answers.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            request["fds"] = (out_fd, err_fd)
            return request
        os.close(out_fd)
        os.close(err_fd)
        timed_out = False
        pidfd = os.pidfd_open(pid)
        try:
            ready, _, _ = select.select([pidfd], [], [], request["timeout"])
            if not ready:
                timed_out = True
                os.kill(pid, 9)
        finally:
            os.close(pidfd)
        _, status = os.waitpid(pid, 0)
        answers.write(json.dumps({"returncode": os.waitstatus_to_exitcode(status),
                                  "timed_out": timed_out, "stdout": out_path,
                                  "stderr": err_path}) + "\n")
        answers.flush()


def _run_child(request: dict[str, Any]) -> None:
    """In the forked child: become `python -m bench ARGS` in the request's cwd and
    environment, and exit as it would."""
    import importlib
    import runpy
    import traceback

    out_fd, err_fd = request["fds"]
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(out_fd, 1)
    os.dup2(err_fd, 2)
    for fd in (devnull, out_fd, err_fd):
        os.close(fd)
    cwd = request["cwd"]
    os.chdir(cwd)
    old_extra = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    os.environ.clear()
    os.environ.update(request["env"])
    new_extra = [os.path.abspath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                 if p]
    rest = [p for p in sys.path[1:] if p not in {os.path.abspath(q) for q in old_extra}]
    sys.path[:] = [cwd, *new_extra, *rest]
    importlib.invalidate_caches()
    tempfile.tempdir = None  # the server's choice was cached: TMPDIR is read again
    sys.argv = ["bench", *request["args"]]
    code: Any = 0
    try:
        runpy.run_module("bench", run_name="__main__", alter_sys=True)
    except SystemExit as done:
        code = done.code
    except BaseException:  # as the interpreter reports an uncaught exception
        traceback.print_exc()
        code = 1
    _exit_as_the_interpreter_does(code)


def _exit_as_the_interpreter_does(code: Any) -> None:
    """Join the threads, run the atexit handlers, flush, exit with ``code`` (SystemExit's
    meaning). The rest of a normal shutdown, tearing every module down, is skipped: with
    torch loaded it costs about 1.6 s and no command's result depends on it."""
    import atexit
    import threading

    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:
        print(code, file=sys.stderr)
        status = 1
    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is not None:
        shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status & 0xFF)

if __name__ == "__main__":
    _run_child(_serve())
