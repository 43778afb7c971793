"""One held-out instance of a run, drawn whole: for each generator, every sample it drew
for that y and what each refiner made of each sample (solid when the refinement succeeded,
dotted when it failed), so a reader sees where the warm starts lay and where they ended."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.columns import to_matrix
from bench.reporting.plot import (
    frame,
    is_ocp,
    paths,
    pyplot,
    time_grid,
    time_series,
)
from bench.reporting.png import save_figure
from bench.reporting.report import RunReport

_COLUMNS = 3  # panels per row: a page's width holds three legibly


@dataclass(frozen=True)
class Instance:
    """Which held-out instance (every model seed of a run sees the same ones): its index in
    the held-out stream and its parameters y."""

    instance: int
    y: np.ndarray

    @property
    def label(self) -> str:
        values = ", ".join(f"{v:.3g}" for v in self.y)
        return f"instance {self.instance}: y = ({values})"


def instances(report: RunReport) -> list[Instance]:
    """The run's instances in order, with their parameters."""
    index = np.asarray(report.table["instance"].to_numpy())
    y = to_matrix(report.table["y"], report.problem.k)
    return [Instance(int(i), y[int(np.flatnonzero(index == i)[0])]) for i in np.unique(index)]


def plot_instance(report: RunReport, chosen: Instance, path: Path) -> Path:
    """Every generator's samples for ``chosen`` and their refinements, one panel each."""
    plt = pyplot()
    problem, table, rows = report.problem, report.table, report.rows
    here = np.flatnonzero(rows.instance == chosen.instance)
    x0 = to_matrix(table["x0"].take(here), problem.n)
    x = to_matrix(table["x"].take(here), problem.n)
    generator, refiner = rows.generator[here], rows.refiner[here]
    success, sample = rows.success[here], rows.sample[here]
    model_seed, raw = rows.model_seed[here], np.asarray(rows.raw, bool)[here]
    several_seeds = len(np.unique(model_seed)) > 1
    refiners = [r for r in report.manifest.config.refiners or [] if r in set(refiner[~raw])]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = report.manifest.generators
    scene = problem.scene(chosen.y)
    if scene is None and is_ocp(problem):
        return _against_time(report, chosen, path, here, refiners)
    columns = min(len(names), _COLUMNS)
    rows_of_panels = -(-len(names) // columns)
    fig, axes = plt.subplots(rows_of_panels, columns, figsize=(4.2 * columns,
                                                               4.4 * rows_of_panels + 0.3),
                             squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, names, strict=False):
        if scene is not None:
            scene.draw(ax)
        # one model per panel (the first seed a generator ran with), and every row of a
        # sample starts from the same candidate: each sample drawn once
        seeds = model_seed[generator == name]
        seed = int(seeds.min()) if seeds.size else 0
        mine_all = np.flatnonzero((generator == name) & (model_seed == seed))
        samples = mine_all[np.unique(sample[mine_all], return_index=True)[1]]
        paths(ax, problem, scene, x0[samples], chosen.y, color="0.45", alpha=0.6, lw=0.8)
        for j, name_r in enumerate(refiners):
            mine = (generator == name) & (refiner == name_r) & (model_seed == seed)
            colour = colours[(j + 1) % len(colours)]
            if (mine & success).any():
                paths(ax, problem, scene, x[mine & success], chosen.y, color=colour, lw=1.5)
            if (mine & ~success).any():
                paths(ax, problem, scene, x[mine & ~success], chosen.y, color=colour, lw=1.0,
                       ls=":")
            ax.plot([], [], color=colour, lw=1.5, label=f"{name_r}: {int((mine & success).sum())}"
                    f"/{int(mine.sum())} solved")
        ax.plot([], [], color="0.45", lw=0.8, label=f"samples ({samples.size})")
        frame(ax, scene)
        ax.set_title(f"{name} (model seed {seed})" if several_seeds else name, fontsize=10)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(chosen.label, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def _against_time(report: RunReport, chosen: Instance, path: Path, here: np.ndarray,
                  refiners: list[str]) -> Path:
    """The view for an optimal-control problem without a planar scene: one column per
    generator, one row per state and control against time; its samples in grey, each
    refiner's results in its colour (solid: solved, dotted: failed)."""
    plt = pyplot()
    problem, table, rows = report.problem, report.table, report.rows
    x0 = to_matrix(table["x0"].take(here), problem.n)
    x = to_matrix(table["x"].take(here), problem.n)
    generator, refiner = rows.generator[here], rows.refiner[here]
    success, sample, model_seed = rows.success[here], rows.sample[here], rows.model_seed[here]
    several_seeds = len(np.unique(model_seed)) > 1
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = report.manifest.generators
    fig, columns = time_grid(problem, len(names), sharex="col", extra=0.8)
    for name, axes in zip(names, columns, strict=True):
        seeds = model_seed[generator == name]
        seed = int(seeds.min()) if seeds.size else 0
        mine_all = np.flatnonzero((generator == name) & (model_seed == seed))
        samples = mine_all[np.unique(sample[mine_all], return_index=True)[1]]
        finite = [i for i in samples if np.all(np.isfinite(x0[i]))]
        if finite:
            time_series(axes, problem, x0[finite], chosen.y, color="0.45", alpha=0.6, lw=0.8,
                         label=f"samples ({len(finite)})")
        for j, name_r in enumerate(refiners):
            mine = (generator == name) & (refiner == name_r) & (model_seed == seed)
            colour = colours[(j + 1) % len(colours)]
            solved = f"{name_r}: {int((mine & success).sum())}/{int(mine.sum())} solved"
            for where, style in ((mine & success, {"lw": 1.5}),
                                 (mine & ~success, {"lw": 1.0, "ls": ":"})):
                drawn = [i for i in np.flatnonzero(where) if np.all(np.isfinite(x[i]))]
                if drawn:
                    time_series(axes, problem, x[drawn], chosen.y, color=colour,
                                 label=solved, **style)
                    solved = None
        axes[0].set_title(f"{name} (model seed {seed})" if several_seeds else name, fontsize=9)
        axes[0].legend(fontsize=6, loc="best")
    fig.suptitle(chosen.label, fontsize=9)
    return save_figure(fig, path)
