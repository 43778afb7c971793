"""Figures of the diffusion plugin: what a benchmark run's plots include (``bench plot``,
leaderboards) and what ``bench plot`` draws for a training run.

* Fig. 2 of Li et al.: the ground-truth violation mu_GT of eq. (8) over the diffusion step k,
  for the run's successful refined solutions, with the schedule the models use
  (:class:`generators.diffusion.schedule.NoiseSchedule`).
* A training run's history: validation error of the predicted x_0 per noise level, and the
  held-out check's V and feasible ratio, over the optimiser steps.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bench.io import save_figure_atomic
from bench.problem import Problem

if TYPE_CHECKING:
    from generators.diffusion.checkpoint import CheckpointMeta


def mu_gt_figure(problem: Problem, solutions: np.ndarray, y: np.ndarray, path: Path,
                 draws: int = 100, max_solutions: int = 128) -> Path:
    """Fig. 2: mean V of x_{k-1} ~ q(x_{k-1} | x_0) over the diffusion step, 95% band.

    x_0 are the run's successful refined solutions (locally optimal, held-out problems),
    min-max scaled to [-1, 1] by the problem's box bounds, noised with the models' default
    schedule (the authors' 500-step cosine one), clamped to [-1, 1] and unscaled before V, as
    in the constraint-aware loss.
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
        alpha_bar = default_alphas_cumprod()
        steps = len(alpha_bar)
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
    return save_figure_atomic(fig, path)


def default_alphas_cumprod() -> np.ndarray:
    """alphabar_k of the models' default schedule (``ScheduleSettings()``: diffusers'
    squaredcos_cap_v2 over 500 steps) as diffusers computes it (its betas_for_alpha_bar in
    float32, then torch.cumprod), without importing diffusers: that import costs a plotting
    process 3 s, and mu_GT is drawn for every run. tests/test_diffusion.py checks it equals
    :class:`~generators.diffusion.schedule.NoiseSchedule`'s bit for bit."""
    import math

    import torch

    from generators.diffusion.settings import ScheduleSettings

    settings = ScheduleSettings()
    if settings.beta_schedule != "squaredcos_cap_v2":  # the default changed: ask diffusers
        from generators.diffusion.schedule import NoiseSchedule

        return NoiseSchedule(settings).alphas_cumprod.double().numpy()
    steps = settings.num_train_timesteps

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = torch.tensor([min(1 - alpha_bar((i + 1) / steps) / alpha_bar(i / steps), 0.999)
                          for i in range(steps)], dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0).double().numpy()


def training_figure(meta: CheckpointMeta, path: Path) -> Path:
    """Three panels over the optimiser steps of a run: validation x_0 error per noise bucket,
    the held-out check's V mean and median, its feasible ratio and constraint families."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = meta.history
    steps = [e.step for e in history]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    ax = axes[0]
    if history and history[0].buckets:
        for j, bucket in enumerate(history[0].buckets):
            ax.plot(steps, [e.buckets[j].x0_error for e in history], "-o", ms=3,
                    label=f"k {bucket.k_low}-{bucket.k_high}")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("validation MSE of predicted x_0")
    held = [(e.step, e.held_out) for e in history if e.held_out is not None]
    ax = axes[1]
    if held:
        ax.plot([s for s, _ in held], [h.v_mean for _, h in held], "-o", ms=3, label="V mean")
        ax.plot([s for s, _ in held], [h.v_median for _, h in held], "-o", ms=3,
                label="V median")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("held-out V (validation problems)")
    ax = axes[2]
    if held:
        ax.plot([s for s, _ in held], [h.feasible_permille / 10 for _, h in held], "-o",
                ms=3, color="black", label="feasible (%)")
        for family in held[0][1].satisfied_by_family:
            ax.plot([s for s, _ in held], [100 * h.satisfied_by_family.get(family, np.nan)
                                           for _, h in held], "--", label=f"{family} holds")
        ax.set_ylim(-2, 102)
        ax.legend(fontsize=7)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("share of held-out samples (%)")
    if not held:  # say why the two panels are empty
        for ax in axes[1:]:
            ax.text(0.5, 0.5, "no held-out check in this run\n(held_out_problems=0)",
                    ha="center", va="center", transform=ax.transAxes, fontsize=9,
                    color="0.4")
    fig.suptitle(f"{meta.problem}: {meta.generator} training, "
                 f"{meta.schedule.prediction_type} prediction, best at epoch {meta.best_epoch}",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure_atomic(fig, path)
