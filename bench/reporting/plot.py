"""Trajectory pictures (the paper's Fig. 1), the ECDF of V per generator, the profiles, and the
figures plugins add (:meth:`bench.generator.Generator.figures`, e.g. the diffusion plugin's mu_GT).

A problem without a :meth:`~bench.problem.Problem.scene` is drawn as its decision vector
(each candidate's x over its index) instead of as paths in the plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.generator import RefinedSolutions
from bench.io import make_folder, save_figure_atomic
from bench.problem import Problem, Scene
from bench.running.columns import to_matrix

if TYPE_CHECKING:
    from bench.reporting.report import RunReport


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_scene(ax: Any, scene: Scene) -> None:
    from matplotlib.patches import Circle

    for cx, cy, r in scene.obstacles:
        ax.add_patch(Circle((cx, cy), r, color="0.6", alpha=0.8))
    for gx, gy, r in scene.goals:
        ax.add_patch(Circle((gx, gy), max(r, 0.05), color="tab:green", alpha=0.6))


def _frame(ax: Any, scene: Scene | None) -> None:
    if scene is None:
        ax.set_xlabel("index in x")
        return
    if scene.limits:
        ax.set_xlim(scene.limits[:2])
        ax.set_ylim(scene.limits[2:])
    ax.set_aspect("equal")


def _paths(ax: Any, problem: Problem, scene: Scene | None, x: np.ndarray, y: np.ndarray,
           **style: Any) -> None:
    """Each candidate of x (B, n): its bodies' paths in the scene, or x itself without one."""
    if scene is None:
        for row in x:
            ax.plot(np.arange(problem.n), row, **style)
        return
    for states in problem.rollout(x, y):
        for ix, iy in scene.bodies:
            ax.plot(states[:, ix], states[:, iy], **style)


def plot_trajectories(problem: Problem, y: np.ndarray, candidates: Sequence[tuple[str, np.ndarray]],
                      path: str | Path, title: str = "") -> Path:
    """Draw the instance y and the rolled-out path of each (label, x); write a PNG atomically."""
    plt = _pyplot()
    scene = problem.scene(y)
    fig, ax = plt.subplots(figsize=(5, 5))
    if scene is not None:
        _draw_scene(ax, scene)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, x) in enumerate(candidates):
        x = np.asarray(x, float)[None]
        colour = colours[i % len(colours)]
        if scene is None:
            ax.plot(np.arange(problem.n), x[0], "-o", ms=2, color=colour, label=label, alpha=0.9)
            continue
        states = problem.rollout(x, np.asarray(y, float))[0]
        for b, (ix, iy) in enumerate(scene.bodies):
            ax.plot(states[:, ix], states[:, iy], "-o", ms=2, color=colour,
                    label=label if b == 0 else None, alpha=0.9)
    _frame(ax, scene)
    ax.set_title(title or problem.name)
    ax.legend(loc="best", fontsize=8)
    return save_figure_atomic(fig, Path(path))


def plot_run(run_dir: Path, report: RunReport | None = None) -> list[Path]:
    """The run's figures, as PNGs in ``run_dir/plots``: trajectories per generator (Fig. 1),
    the ECDF of V per generator, the performance and data profiles
    (:mod:`bench.reporting.profile_plot`), then every registered generator's own figures."""
    from bench.reporting.profile_plot import plot_profiles
    from bench.reporting.report import run_report

    report = report or run_report(run_dir)
    problem, table = report.problem, report.table
    folder = run_dir / "plots"
    make_folder(folder)
    columns = {c: table[c].to_numpy(zero_copy_only=False)
               for c in ("model_seed", "instance", "generator", "refiner", "sample", "v_before",
                         "success")}
    columns["raw"] = report.rows.raw
    x0 = to_matrix(table["x0"], problem.n)
    x = to_matrix(table["x"], problem.n)
    y = to_matrix(table["y"], problem.k)
    first = (columns["model_seed"] == columns["model_seed"][0]) & (columns["instance"] == 0)
    solved = columns["success"] & ~columns["raw"]
    files = [
        _trajectories(problem, report.manifest.generators, columns, first, x0, x, y,
                      folder / "trajectories.png"),
        _violation_ecdf(report.manifest.generators, columns, report.tol,
                        folder / "violation_ecdf.png"),
    ]
    profiles = plot_profiles(report.rows, report.manifest.generators,
                             report.manifest.config.refiners or [], folder / "profiles.png")
    if profiles is not None:
        files.append(profiles)
    for path in _plugin_figures(problem, RefinedSolutions(x=x[solved], y=y[solved]), folder):
        if path not in files:  # a subclass inherits its parent's figures
            files.append(path)
    return files


def _plugin_figures(problem: Problem, solutions: RefinedSolutions, folder: Path) -> list[Path]:
    from bench.errors import BenchError
    from bench.running.registry import names, plugin_class

    out: list[Path] = []
    for name in names("generator"):
        try:
            cls = plugin_class("generator", name)
        except BenchError:  # a broken plugin draws nothing; `bench list` says why
            continue
        out += cls.figures(problem, solutions, folder)
    return out


def _trajectories(problem: Problem, generators: list[str], columns: dict[str, np.ndarray],
                  first: np.ndarray, x0: np.ndarray, x: np.ndarray, y: np.ndarray,
                  path: Path) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(generators), figsize=(4.2 * len(generators), 4.4),
                             squeeze=False)
    for ax, name in zip(axes[0], generators, strict=True):
        raw = first & (columns["generator"] == name) & columns["raw"]
        refined = first & (columns["generator"] == name) & ~columns["raw"]
        rows = np.flatnonzero(raw)
        if rows.size == 0:
            continue
        y0 = y[rows[0]]
        scene = problem.scene(y0)
        if scene is not None:
            _draw_scene(ax, scene)
        _paths(ax, problem, scene, x0[rows[:5]], y0, color="tab:blue", alpha=0.5, lw=1)
        solved = [i for i in np.flatnonzero(refined) if columns["success"][i]][:5]
        if solved:
            _paths(ax, problem, scene, x[solved], y0, color="tab:orange", lw=1.5)
        _frame(ax, scene)
        ax.set_title(f"{name}: samples (blue), refined (orange)", fontsize=9)
    return save_figure_atomic(fig, path)


def _violation_ecdf(generators: list[str], columns: dict[str, np.ndarray], tol: float,
                    path: Path) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    raw = columns["raw"]
    for name in generators:
        v = np.sort(columns["v_before"][raw & (columns["generator"] == name)])
        v = np.clip(v[np.isfinite(v)], 1e-6, None)
        if v.size:
            ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=name)
    ax.axvline(tol, color="k", ls=":", lw=1, label=f"feasible (V < {tol:g})")
    ax.set_xscale("log")
    ax.set_xlabel("violation V before refinement (values below 1e-6 drawn at 1e-6)")
    ax.set_ylabel("fraction of samples")
    ax.legend(fontsize=8)
    return save_figure_atomic(fig, path)
