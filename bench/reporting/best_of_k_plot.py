"""Table 3b as a figure: success and the mean objective gap of the best of the first K refined
samples against K, and the gap against the wall time of sampling + K solves, one line per
(generator, refiner) in the profiles' colours and line styles (:mod:`.profile_plot`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bench.reporting.png import save_figure
from bench.reporting.profile_plot import pair_styles


def plot_best_of_k(curves: list[dict[str, Any]], path: Path) -> Path | None:
    """Write the figure as a PNG; None when no pair was refined
    (:func:`bench.reporting.best_of_k.curves` gives ``curves``)."""
    if not curves:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = pair_styles([(c["generator"], c["refiner"]) for c in curves])
    fig, (success, gap, wall) = plt.subplots(1, 3, figsize=(13.8, 4.2))
    for c in curves:
        style = {**styles[c["generator"], c["refiner"]], "marker": "o", "ms": 3}
        label = f"{c['generator']} + {c['refiner']}"
        success.plot(c["k"], 100 * c["success"], label=label, **style)
        gap.plot(c["k"], 100 * c["gap_mean"], **style)
        wall.plot(c["wall_median"], 100 * c["gap_mean"], **style)
    success.set_ylabel("instances solved by one of the first K (%)")
    gap.set_ylabel("mean objective gap of the best of K (%)")
    wall.set_ylabel("mean objective gap of the best of K (%)")
    for ax in (success, gap):
        ax.set_xlabel("K: samples refined one after another")
        ax.set_xscale("log")
        ks = sorted({int(k) for c in curves for k in c["k"]})
        ax.set_xticks(ks if len(ks) <= 10 else [k for k in ks if k in (1, 2, 5, 10, 20, 50)])
        ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.minorticks_off()
    wall.set_xlabel("median sampling + K solves (s)")
    wall.set_xscale("log")
    finite = [v for c in curves for v in 100 * c["gap_mean"] if np.isfinite(v)]
    for ax in (gap, wall):
        ax.set_ylim(bottom=0, top=max(max(finite, default=1.0) * 1.1, 1.0))
    success.set_ylim(-2, 102)
    for ax, title in ((success, "success against K"), (gap, "objective gap against K"),
                      (wall, "objective gap against wall time")):
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    success.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, path)
