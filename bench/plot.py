"""Trajectory pictures (the paper's Fig. 1): obstacles, goals and each candidate's path."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.problem import Problem


def plot_trajectories(problem: Problem, y: np.ndarray, candidates: Sequence[tuple[str, np.ndarray]],
                      path: str | Path, title: str = "") -> Path:
    """Draw the instance y and the rolled-out path of each (label, x); write a PNG atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    scene = problem.scene(y)
    fig, ax = plt.subplots(figsize=(5, 5))
    for cx, cy, r in scene.obstacles:
        ax.add_patch(Circle((cx, cy), r, color="0.6", alpha=0.8))
    for gx, gy, r in scene.goals:
        ax.add_patch(Circle((gx, gy), max(r, 0.05), color="tab:green", alpha=0.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, x) in enumerate(candidates):
        states = problem.rollout(np.asarray(x, float)[None], np.asarray(y, float))[0]
        for b, (ix, iy) in enumerate(scene.bodies):
            ax.plot(states[:, ix], states[:, iy], "-o", ms=2, color=colours[i % len(colours)],
                    label=label if b == 0 else None, alpha=0.9)
    if scene.limits:
        ax.set_xlim(scene.limits[:2])
        ax.set_ylim(scene.limits[2:])
    ax.set_aspect("equal")
    ax.set_title(title or problem.name)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, Path(path))


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_run(run_dir: Path) -> list[Path]:
    """The run's figures, as PNGs in ``run_dir/plots``: trajectories per generator (Fig. 1),
    mu_GT against the diffusion step (Fig. 2), and the ECDF of V per generator."""
    from bench.registry import create_problem
    from bench.runner import read_results

    manifest, table = read_results(run_dir)
    problem = create_problem(manifest.config.problem, manifest.config.problem_settings)
    folder = run_dir / "plots"
    folder.mkdir(exist_ok=True)
    columns = {c: table[c].to_numpy(zero_copy_only=False)
               for c in ("model_seed", "instance", "generator", "refiner", "sample", "v_before",
                         "success")}
    x0 = _fixed(table["x0"], problem.n)
    x = _fixed(table["x"], problem.n)
    y = _fixed(table["y"], problem.k)
    first = (columns["model_seed"] == columns["model_seed"][0]) & (columns["instance"] == 0)
    return [
        _trajectories(problem, manifest.generators, columns, first, x0, x, y,
                      folder / "trajectories.png"),
        _violation_ecdf(manifest.generators, columns, problem.settings.feasibility_tol,
                        folder / "violation_ecdf.png"),
        _mu_gt(problem, x[columns["success"] & (columns["refiner"] != "none")],
               y[columns["success"] & (columns["refiner"] != "none")], folder / "mu_gt.png"),
    ]


def _fixed(column: Any, width: int) -> np.ndarray:
    return column.combine_chunks().flatten().to_numpy(zero_copy_only=False).reshape(-1, width)


def _trajectories(problem: Problem, generators: list[str], columns: dict[str, np.ndarray],
                  first: np.ndarray, x0: np.ndarray, x: np.ndarray, y: np.ndarray,
                  path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(1, len(generators), figsize=(4.2 * len(generators), 4.4),
                             squeeze=False)
    for ax, name in zip(axes[0], generators, strict=True):
        raw = first & (columns["generator"] == name) & (columns["refiner"] == "none")
        refined = first & (columns["generator"] == name) & (columns["refiner"] != "none")
        rows = np.flatnonzero(raw)
        if rows.size == 0:
            continue
        y0 = y[rows[0]]
        scene = problem.scene(y0)
        for cx, cy, r in scene.obstacles:
            ax.add_patch(Circle((cx, cy), r, color="0.6", alpha=0.8))
        for gx, gy, r in scene.goals:
            ax.add_patch(Circle((gx, gy), max(r, 0.05), color="tab:green", alpha=0.6))
        samples = problem.rollout(x0[rows[:5]], y0)
        for states in samples:
            for ix, iy in scene.bodies:
                ax.plot(states[:, ix], states[:, iy], color="tab:blue", alpha=0.5, lw=1)
        solved = [i for i in np.flatnonzero(refined) if columns["success"][i]][:5]
        if solved:
            for states in problem.rollout(x[solved], y0):
                for ix, iy in scene.bodies:
                    ax.plot(states[:, ix], states[:, iy], color="tab:orange", lw=1.5)
        if scene.limits:
            ax.set_xlim(scene.limits[:2])
            ax.set_ylim(scene.limits[2:])
        ax.set_aspect("equal")
        ax.set_title(f"{name}: samples (blue), refined (orange)", fontsize=9)
    return _save(fig, path)


def _violation_ecdf(generators: list[str], columns: dict[str, np.ndarray], tol: float,
                    path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    raw = columns["refiner"] == "none"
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
    return _save(fig, path)


def _mu_gt(problem: Problem, solutions: np.ndarray, y: np.ndarray, path: Path,
           steps: int = 500, draws: int = 100, max_solutions: int = 128) -> Path:
    """Fig. 2: mean V of x_{k-1} ~ q(x_{k-1} | x_0) over the diffusion step, 95% band.

    x_0 are the run's successful refined solutions (locally optimal, held-out problems),
    min-max scaled to [-1, 1] by the problem's box bounds, noised with the authors' 500-step
    cosine schedule, clamped to [-1, 1] and unscaled before V, as in the constraint-aware loss.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    fig, ax = plt.subplots(figsize=(5.5, 4))
    if len(solutions):
        rng = np.random.default_rng(0)
        pick = rng.choice(len(solutions), size=min(max_solutions, len(solutions)), replace=False)
        lower, upper = problem.bounds()
        x0 = 2 * (solutions[pick] - lower) / (upper - lower) - 1
        alpha_bar = cosine_alpha_bar(steps)
        ks = np.unique(np.linspace(1, steps, 50).astype(int))
        means, lows, highs = [], [], []
        generator = torch.Generator().manual_seed(0)
        x0t = torch.as_tensor(x0)
        yt = torch.as_tensor(np.repeat(y[pick], draws, axis=0))
        for k in ks:
            a = float(alpha_bar[k - 1])
            noise = torch.randn((len(pick) * draws, problem.n), generator=generator,
                                dtype=torch.float64)
            xk = (np.sqrt(a) * x0t.repeat_interleave(draws, 0) + np.sqrt(1 - a) * noise)
            xk = (xk.clamp(-1, 1) + 1) / 2 * torch.as_tensor(upper - lower) + torch.as_tensor(lower)
            v = problem.violation(xk, yt).reshape(len(pick), draws).mean(1).numpy()
            means.append(v.mean())
            half = 1.96 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
            lows.append(v.mean() - half)
            highs.append(v.mean() + half)
        ax.plot(ks, means, color="tab:red")
        ax.fill_between(ks, lows, highs, color="tab:red", alpha=0.25, label="95% band")
        ax.legend(fontsize=8)
    ax.set_xlabel("diffusion step k")
    ax.set_ylabel("ground-truth violation mu_GT")
    used = min(max_solutions, len(solutions))
    ax.set_title(f"{problem.name}: mu_GT over {used} solutions x {draws} draws", fontsize=9)
    return _save(fig, path)


def cosine_alpha_bar(steps: int, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """alpha-bar of the cosine schedule (Nichol and Dhariwal), betas clipped at 0.999."""
    def f(t: float) -> float:
        return np.cos((t + s) / (1 + s) * np.pi / 2) ** 2

    betas = np.array([min(1 - f((i + 1) / steps) / f(i / steps), max_beta) for i in range(steps)])
    return np.cumprod(1 - betas)
