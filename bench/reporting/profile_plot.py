"""The profiles of a run as one figure: performance profiles of solve time and of sampling +
solve time (Dolan and More 2002), and data profiles over iterations (More and Wild 2009).

A generator keeps one colour and a refiner one line style across the panels, so a reader
follows a pair from one panel to the next.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.reporting import profiles
from bench.reporting.png import save_figure
from bench.reporting.tables import Rows

_STYLES = ("-", "--", ":", "-.")


def pairs_of(rows: Rows, generators: Sequence[str],
             refiners: Sequence[str]) -> list[profiles.Pair]:
    """The (generator, refiner) pairs with refined rows, in the run's order."""
    refined = rows.where(~np.asarray(rows.raw, bool))
    present = set(zip(refined.generator.tolist(), refined.refiner.tolist(), strict=True))
    return [(g, r) for g in generators for r in refiners if (g, r) in present]


def _step(ax: Any, profile: profiles.Profile, x_end: float, x_start: float,
          **style: Any) -> None:
    """rho(x) from x_start to x_end, drawn as the step function it is."""
    share = np.arange(1, profile.solved.size + 1) / max(profile.attempts, 1)
    xs = np.clip(np.concatenate([[x_start], profile.solved, [x_end]]), x_start, x_end)
    ys = np.concatenate([[0.0], share, share[-1:] if share.size else [0.0]])
    ax.step(xs, ys, where="post", label=profile.label, **style)


def pair_styles(pairs: Sequence[profiles.Pair]) -> dict[profiles.Pair, dict[str, Any]]:
    import matplotlib.pyplot as plt

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    generators = list(dict.fromkeys(g for g, _ in pairs))
    refiners = list(dict.fromkeys(r for _, r in pairs))
    return {(g, r): {"color": colours[generators.index(g) % len(colours)],
                     "ls": _STYLES[refiners.index(r) % len(_STYLES)], "lw": 1.6}
            for g, r in pairs}


def plot_profiles(rows: Rows, generators: Sequence[str], refiners: Sequence[str],
                  path: Path) -> Path | None:
    """Write the profiles figure as a PNG; None when the run refined nothing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = pairs_of(rows, generators, refiners)
    if not pairs:
        return None
    styles = pair_styles(pairs)
    panels: list[tuple[str, str, list[profiles.Profile]]] = [
        ("performance profile: solve time", "tau (time / best time on the instance)",
         profiles.performance_profiles(rows, pairs))]
    if profiles.has_sampling_times(rows):
        panels.append(("performance profile: sampling + solve time",
                       "tau ((sampling + solve) / best on the instance)",
                       profiles.performance_profiles(rows, pairs, with_sampling=True)))
    panels.append(("data profile: iterations", "iterations k",
                   profiles.data_profiles(rows, pairs)))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.2), squeeze=False)
    for ax, (title, xlabel, shown) in zip(axes[0], panels, strict=True):
        solved = [p.solved for p in shown if p.solved.size]
        top = max((float(s[-1]) for s in solved), default=2.0)
        if title.startswith("data"):
            start, end = 1.0, max(top * 1.5, 10.0)
        else:
            start, end = 1.0, max(top * 1.5, 2.0)
        for profile in shown:
            _step(ax, profile, end, start, **styles[profile.generator, profile.refiner])
        ax.set_xscale("log", base=10 if title.startswith("data") else 2)
        ax.set_xlim(start, end)
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("share of attempts solved")
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.tight_layout()
    return save_figure(fig, path)
