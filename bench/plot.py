"""Trajectory pictures (the paper's Fig. 1): obstacles, goals and each candidate's path."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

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
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path
