"""Shared fixtures. Every registered problem gets the generic conformance tests for free."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from bench import registry
from tests import warm_cli

# Results must not depend on how many BLAS threads a machine has (see issue 3 notes).
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    warm_cli.close_servers()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "problem_name" in metafunc.fixturenames:
        metafunc.parametrize("problem_name", registry.names("problem"))


@pytest.fixture
def problem(problem_name: str):
    return registry.create_problem(problem_name)


def write_dist_info(site: Path, name: str, version: str,
                    entry_points: dict[str, dict[str, str]]) -> Path:
    """A dist-info in ``site`` declaring ``entry_points`` ({group: {name: target}}), what pip
    would write: with ``site`` on PYTHONPATH, a subprocess sees the plugins, nothing installed."""
    dist = site / f"{name.replace('-', '_')}-{version}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = []
    for group, entries in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{entry} = {target}" for entry, target in entries.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return dist


@pytest.fixture(scope="session")
def faults(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The environment of a subprocess that sees the fault-injection plugins (tests/plugins):
    their sources on PYTHONPATH beside a dist-info made from their pyproject.toml's entry
    points (what pip would write; no install, nothing downloaded)."""
    import tomllib

    plugins = REPO / "tests" / "plugins"
    project = tomllib.loads((plugins / "pyproject.toml").read_text())["project"]
    site = tmp_path_factory.mktemp("fault-plugins")
    write_dist_info(site, project["name"], project["version"], project["entry-points"])
    return {"PYTHONPATH": os.pathsep.join([str(plugins / "src"), str(site)]),
            "COLUMNS": "200"}


def run_bench(*args: str, env: dict[str, str] | None = None, python: str = sys.executable,
              timeout: float = 120, cwd: str | None = None) -> subprocess.CompletedProcess[str]:
    """The real CLI in a subprocess, as a user would call it (from ``cwd`` if given): forked from
    a warm server where nothing a fork inherits can change the call (tests/warm_cli.py)."""
    full_env = {**os.environ, **(env or {})}
    warm = warm_cli.run(list(args), full_env, python, timeout, cwd)
    if warm is not None:
        return warm
    return subprocess.run([python, "-m", "bench", *args], capture_output=True, text=True,
                          env=full_env, timeout=timeout, check=False, cwd=cwd)


def benchmark_script(name: str):
    """benchmarks/NAME.py imported as a module (the scripts are not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def finished_run(out: Path, run_id: str, *args: str) -> Path:
    """A ``bench run`` with ``args`` made into ``out/run_id``, as a user would (it must
    succeed); its folder."""
    result = run_bench("run", *args, "--out", str(out), "--run-id", run_id)
    assert result.returncode == 0, result.stderr
    return out / run_id


def seeded_instance(problem, seed: int):
    """(y, x0) of one seeded problem instance and one uniform start in the box bounds."""
    import numpy as np

    rng = np.random.default_rng(seed)
    y = problem.sample_params(rng, 1)[0]
    return y, rng.uniform(*problem.bounds())
