"""Where a number came from: library versions, the machine, the git commit. Recorded in every
dataset's metadata, run manifest and checkpoint, and printed in every leaderboard header."""

from __future__ import annotations

import contextlib
import os
import platform
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

from bench import __version__

# What the core itself computes with; a plugin names its own (``libraries`` on its class).
CORE_LIBRARIES = ("numpy", "torch", "casadi", "pyarrow")


def library_versions(extra: Iterable[str] = (), core: bool = True) -> dict[str, str]:
    """Versions that matter for reproducing a number: Python, trajbench and the core's
    libraries (unless ``core`` is False), then ``extra`` (the libraries the plugins at work
    declare); one not installed is left out."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"trajbench": __version__, "python": platform.python_version()} if core else {}
    for name in dict.fromkeys([*(CORE_LIBRARIES if core else ()), *extra]):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def machine_info() -> dict[str, str]:
    info = {"platform": platform.platform(), "processor": platform.processor() or "",
            "cpus": str(os.cpu_count())}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info["gpu"] = _gpu()
    return info


def _gpu() -> str:
    """The first CUDA device's name, or "none". Through torch where the process has imported
    it (every run with a model on a device has, by the time it records this); else from the
    NVIDIA driver's files, so a process that needs no torch does not import it (2 s) for this."""
    if "torch" in sys.modules:
        try:
            import torch

            return torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
        except Exception:  # torch without a working CUDA runtime
            return "none"
    for info in sorted(Path("/proc/driver/nvidia/gpus").glob("*/information")):
        with contextlib.suppress(OSError):
            for line in info.read_text().splitlines():
                if line.startswith("Model:"):
                    return line.split(":", 1)[1].strip()
    return "none"


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5, check=False)
        dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True,
                               cwd=Path(__file__).resolve().parent, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = out.stdout.strip() or "unknown"
    return commit + ("+dirty" if dirty.stdout.strip() else "")
