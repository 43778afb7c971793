"""Figures of the diffusion plugin that a run's plots include (``bench plot``, leaderboards).

Fig. 2 of Li et al.: the ground-truth violation mu_GT of eq. (8) over the diffusion step k,
for the run's successful refined solutions, with the schedule the models use
(:class:`generators.diffusion.schedule.NoiseSchedule`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.io import save_figure_atomic
from bench.problem import Problem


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

    from generators.diffusion.schedule import NoiseSchedule
    from generators.diffusion.settings import ScheduleSettings

    fig, ax = plt.subplots(figsize=(5.5, 4))
    if len(solutions):
        rng = np.random.default_rng(0)
        pick = rng.choice(len(solutions), size=min(max_solutions, len(solutions)), replace=False)
        lower, upper = problem.bounds()
        x0 = 2 * (solutions[pick] - lower) / (upper - lower) - 1
        schedule = NoiseSchedule(ScheduleSettings())
        steps = schedule.num_steps
        alpha_bar = schedule.alphas_cumprod.double().numpy()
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
