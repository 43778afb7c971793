"""The example third-party plugin (examples/double_integrator) comes in through the same door
as the built-in problems.

A fresh virtual environment that sees the running interpreter's site-packages (so it has the
installed trajbench and its dependencies; nothing is downloaded) gets a real, non-editable
install of the example distribution; ``bench list`` and ``bench describe`` then run in it as
subprocesses.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import write_dist_info

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "double_integrator"
DISTRIBUTION = "trajbench-double-integrator"
PROBLEM = "double_integrator"
PARKING = REPO / "examples" / "parking"  # the second example: fixed T, running cost, y's ends
TIMEOUT_S = 300


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run ``cmd``; on a non-zero exit fail with the command, its stdout and its stderr."""
    __tracebackhide__ = True
    env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    env.pop("PYTHONPATH", None)
    try:
        done = subprocess.run(
            cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
        )
    except subprocess.TimeoutExpired as err:
        pytest.fail(f"timed out after {TIMEOUT_S} s: {' '.join(cmd)}\n"
                    f"--- stdout ---\n{err.stdout}\n--- stderr ---\n{err.stderr}")
    if done.returncode != 0:
        pytest.fail(f"exit code {done.returncode}: {' '.join(cmd)}\n"
                    f"--- stdout ---\n{done.stdout}\n--- stderr ---\n{done.stderr}")
    return done


def _json(done: subprocess.CompletedProcess[str]) -> Any:
    __tracebackhide__ = True
    try:
        return json.loads(done.stdout)
    except json.JSONDecodeError as err:
        pytest.fail(f"not JSON ({err}): {' '.join(done.args)}\n"
                    f"--- stdout ---\n{done.stdout}\n--- stderr ---\n{done.stderr}")


def _can_build_wheels() -> bool:
    """Whether this interpreter's setuptools can build a wheel with no build isolation."""
    if importlib.util.find_spec("wheel") is not None:
        return True
    spec = importlib.util.find_spec("setuptools")  # found, not imported
    locations = (spec.submodule_search_locations or []) if spec is not None else []
    return any((Path(loc) / "command" / "bdist_wheel.py").is_file() for loc in locations)


@pytest.fixture(scope="module")
def venv_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The interpreter of a fresh venv with the example plugin installed into it."""
    for module in ("venv", "pip", "setuptools"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"needs the '{module}' module to build a venv and install into it")
    if not _can_build_wheels():
        pytest.skip("needs setuptools >= 70.1 or the 'wheel' package to build without isolation")
    root = tmp_path_factory.mktemp("example_plugin")
    # Install from a copy: an in-tree build writes build/ and *.egg-info into the source
    # folder, and a stale build/ left there by an earlier install could end up in the wheel.
    sources = [root / "src", root / "parking"]
    for example, source in zip((EXAMPLE, PARKING), sources, strict=True):
        shutil.copytree(example, source, ignore=shutil.ignore_patterns(
            "build", "dist", "*.egg-info", "__pycache__"))
    venv = root / "venv"
    # The new venv sees the running interpreter's site-packages (so trajbench and its
    # dependencies are there, nothing is downloaded), whether that interpreter is the system
    # Python or itself a venv: --system-site-packages alone would only reach the base Python.
    # --without-pip: ensurepip's old setuptools would shadow the parent's and cannot build a
    # wheel without 'wheel'; the parent's pip and setuptools are used instead.
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=root)
    python = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    site_dir = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                    cwd=root).stdout.strip()
    parents = [p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir()]
    (Path(site_dir) / "_parent_site.pth").write_text(
        "import site; " + "; ".join(f"site.addsitedir({p!r})" for p in parents) + "\n"
    )
    _run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
          *map(str, sources)], cwd=root)
    return python


def test_example_plugin_is_listed_next_to_the_builtins(venv_python: Path) -> None:
    done = _run([str(venv_python), "-m", "bench", "list", "--json"], cwd=venv_python.parent)
    problems = {info["name"]: info for info in _json(done)["problem"]}
    assert PROBLEM in problems, f"'{PROBLEM}' not listed; listed: {sorted(problems)}"
    info = problems[PROBLEM]
    assert info["status"] == "ok", f"'{PROBLEM}' is {info['status']}: {info['reason']}"
    assert info["distribution"] == DISTRIBUTION, info
    for builtin in ("tabletop", "twocar"):
        assert builtin in problems, f"built-in '{builtin}' missing; listed: {sorted(problems)}"
        assert problems[builtin]["status"] == "ok", problems[builtin]


def test_example_plugin_is_described(venv_python: Path) -> None:
    done = _run([str(venv_python), "-m", "bench", "describe", PROBLEM, "--json"],
                cwd=venv_python.parent)
    info = _json(done)
    missing = {"name", "n", "k", "x_layout", "integrator", "horizon", "bounds",
               "settings"} - set(info)
    assert not missing, f"describe --json lacks {sorted(missing)}; has {sorted(info)}"
    assert info["name"] == PROBLEM
    assert info["horizon"] == 30 == info["settings"]["horizon"]
    assert info["n"] == 1 + 30 * 2, info["x_layout"]
    assert info["k"] == 9, info.get("params")
    assert info["bounds"]["a_x"] == [-1.0, 1.0] and info["bounds"]["a_y"] == [-1.0, 1.0]


@pytest.mark.parametrize("stop", ["near", "exact"])
def test_example_plugin_passes_bench_check(venv_python: Path, stop: str) -> None:
    """The shipped suite, run by `bench check` inside the venv from outside the repository
    (no tests/ in reach), on the plugin as published and with its terminal equalities."""
    done = _run([str(venv_python), "-m", "bench", "check", PROBLEM, "--set", f"stop={stop}",
                 "--json"], cwd=venv_python.parent)
    [report] = _json(done)
    failed = [(r["check"], r["message"]) for r in report["results"]
              if r["outcome"] not in ("passed", "skipped")]
    assert report["ok"] and not failed, failed
    assert {r["check"] for r in report["results"] if r["outcome"] == "passed"} >= {
        "casadi_matches_torch", "transcriptions", "rollout", "plot", "registered"}


def test_example_plugin_solves_with_exact_stop(venv_python: Path) -> None:
    done = _run([str(venv_python), "-m", "bench", "solve", "--problem", PROBLEM, "--seed", "1",
                 "--set", "stop=exact", "--json"], cwd=venv_python.parent)
    result = _json(done)
    assert result["success"], result["message"]


def test_the_second_example_is_described_with_its_time_step_start_and_dynamics(
        venv_python: Path) -> None:
    info = _json(_run([str(venv_python), "-m", "bench", "describe", "parking", "--json"],
                      cwd=venv_python.parent))
    assert info["n"] == 40 * 2 and info["k"] == 12
    assert "dt = T / N = 8 / 40 = 0.2 s" in info["integrator"], info["integrator"]
    assert info["initial_state"] == ["p_x_0 = start_x", "p_y_0 = start_y",
                                     "heading_0 = start_heading", "speed_0 = 0"]
    assert info["dynamics"][0] == "dp_x/dt = (speed*cos(heading))", info["dynamics"]
    assert info["dynamics"][3] == "dspeed/dt = accel", info["dynamics"]
    text = _run([str(venv_python), "-m", "bench", "describe", "parking"],
                cwd=venv_python.parent).stdout
    assert "0.2 s" in text and "start_heading" in text


def test_the_second_example_passes_bench_check_and_solves_with_every_refiner(
        venv_python: Path) -> None:
    """From seeded uniform starts (the obstacles defeat about half of them, whatever the
    solver): each refiner solves at least one of three instances on which all three solved on
    the development machine, so a CPU whose floats differ does not turn it red."""
    [report] = _json(_run([str(venv_python), "-m", "bench", "check", "parking", "--json"],
                          cwd=venv_python.parent))
    failed = [(r["check"], r["message"]) for r in report["results"]
              if r["outcome"] not in ("passed", "skipped")]
    assert report["ok"] and not failed, failed
    solved = _json(_run([str(venv_python), "-m", "bench", "solve", "--problem", "parking",
                         "--seed", "0", "--json"], cwd=venv_python.parent))
    assert solved["status"] in ("converged", "infeasible", "max_iter")  # a real IPOPT solve
    script = """
import json
from bench import registry, seeds
problem = registry.create_problem("parking")
start = registry.create("generator", "uniform")
out = {}
for name in ("ipopt", "sqp", "snopt"):
    refiner = registry.create("refiner", name)
    if refiner.skip():
        continue
    out[name] = []
    for seed in (0, 7, 14):
        y = seeds.held_out_params(problem, seed, 1)
        x0 = start.sample(problem, y, 1, seed=seed)[0, 0]
        result = refiner.refine(problem, y[0], x0)
        out[name].append([result.status, bool(result.success)])
        if result.success:  # one solve is what is asked; the rest only in case it fails
            break
print(json.dumps(out))
"""
    results = _json(_run([str(venv_python), "-c", script], cwd=venv_python.parent))
    assert {"ipopt", "sqp"} <= set(results), results
    for name, solves in results.items():
        assert any(success for _, success in solves), (name, solves)


def test_the_docs_generator_and_refiner_work_as_written(tmp_path):
    """docs/plugins/index.md#example: its module and pyproject, taken from the page as they
    stand, registered beside trajbench (a dist-info on PYTHONPATH, what pip would write),
    listed, crossed with IPOPT in a real run and checked for conformance."""
    text = (REPO / "docs" / "plugins" / "index.md").read_text()
    example = text.split("<!-- example:plugin -->", 1)[1]
    module = example.split("```python\n", 1)[1].split("```", 1)[0]
    toml = example.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "my_plugins.py").write_text(module)
    import tomllib

    write_dist_info(tmp_path, "my-plugins", "0.1",
                    tomllib.loads(toml)["project"]["entry-points"])
    env = dict(os.environ, PYTHONPATH=str(tmp_path), COLUMNS="200")

    def bench(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "bench", *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=TIMEOUT_S)

    listed = json.loads(bench("list", "--json").stdout)
    status = {(e["kind"], e["name"]): e["status"] for kind in listed.values() for e in kind}
    assert status["generator", "midpoint"] == "ok" and status["refiner", "clip"] == "ok"
    run = bench("run", "--problem", "tabletop", "--set", "horizon=10", "--generator",
                "midpoint", "--refiner", "clip", "ipopt", "--generator-set",
                "midpoint.spread=0.1", "--problems", "2", "--per-problem", "2", "--workers",
                "1", "--no-plots", "--out", str(tmp_path / "runs"), "--run-id", "r")
    assert run.returncode == 0, run.stderr
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "runs" / "r" / "results.parquet").to_pylist()
    assert {r["refiner"] for r in rows} == {"none", "clip", "ipopt"} and len(rows) == 12
    assert any(r["success"] for r in rows if r["refiner"] == "ipopt")
    x0 = np.array([r["x0"] for r in rows])
    assert np.unique(x0, axis=0).shape[0] > 1  # spread=0.1 reached the generator
    assert bench("check", "midpoint").returncode == 0
    clip = bench("check", "clip")
    assert clip.returncode == 1 and "converges" in clip.stdout and "3 of 3" in clip.stdout
