"""mu_GT, the ground-truth violation of eq. (8), precomputed per training row over a k grid.

    mu_GT(x_0, y, k) = E_eps V(clamp(x_{k-1}(x_0, eps)), y),  x_{k-1} ~ q(x_{k-1} | x_0)

estimated with N draws (clamped to [-1, 1] and unnormalised like the model's samples). It does
not depend on the network, so it is computed once, without gradients and batched, at a grid of
k in [1, K_max] that is denser at small k (where mu_GT grows fastest from V(x_0) ~ 0), and
interpolated linearly in k during training. The table is cached in the run directory.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from generators.diffusion.schedule import NoiseSchedule

# V of rows in [-1, 1] (already clamped) against their conditions in the problem's units.
ScoreFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def k_grid(k_max: int, points: int) -> torch.Tensor:
    """Diffusers timesteps t = k - 1 in [0, K_max - 1], quadratically spaced, unique."""
    fractions = np.linspace(0.0, 1.0, points) ** 2
    grid = np.unique(np.round(fractions * (k_max - 1)).astype(np.int64))
    return torch.as_tensor(grid)


@torch.no_grad()
def estimate(schedule: NoiseSchedule, score: ScoreFn, x0: torch.Tensor, y: torch.Tensor,
             t: torch.Tensor, draws: int, generator: torch.Generator,
             max_rows: int = 16384) -> torch.Tensor:
    """Eq. (8) by Monte Carlo: the mean V over ``draws`` samples of x_{k-1}, shape (R,)."""
    out = torch.empty(len(x0), device=x0.device)
    step = max(1, max_rows // draws)
    for start in range(0, len(x0), step):
        rows = slice(start, start + step)
        count = len(x0[rows])
        x_rep = x0[rows].repeat_interleave(draws, dim=0)
        eps = torch.randn(x_rep.shape, generator=generator, device=x0.device)
        t_rep = t[rows].repeat_interleave(draws)
        x_prev = schedule.q_sample_previous(x_rep, t_rep, eps).clamp(-1.0, 1.0)
        values = score(x_prev, y[rows].repeat_interleave(draws, dim=0))
        out[rows] = values.reshape(count, draws).mean(dim=1)
    return out


class MuGTTable:
    """mu_GT for every row of a dataset at the grid timesteps, with linear interpolation in k."""

    def __init__(self, grid: torch.Tensor, values: torch.Tensor, floor: float) -> None:
        self.grid = grid.to(values.device)
        self.values = values  # (rows, len(grid))
        self.floor = floor

    @classmethod
    def compute(cls, schedule: NoiseSchedule, score: ScoreFn, x0: torch.Tensor,
                y: torch.Tensor, k_max: int, points: int, draws: int, floor: float,
                generator: torch.Generator,
                on_progress: Callable[[int, int], None] | None = None) -> MuGTTable:
        grid = k_grid(k_max, points).to(x0.device)
        values = torch.empty((len(x0), len(grid)), device=x0.device)
        for j, t in enumerate(grid):
            steps = torch.full((len(x0),), int(t), device=x0.device, dtype=torch.long)
            values[:, j] = estimate(schedule, score, x0, y, steps, draws, generator)
            if on_progress:
                on_progress(j + 1, len(grid))
        return cls(grid, values, floor)

    def __call__(self, rows: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """max(mu_GT(row, t), floor), linear in t between grid points (constant beyond)."""
        grid = self.grid
        j = (torch.searchsorted(grid, t, right=True) - 1).clamp(0, max(len(grid) - 2, 0))
        if len(grid) == 1:
            value = self.values[rows, 0]
        else:
            low, high = grid[j], grid[j + 1]
            w = ((t - low).float() / (high - low).float()).clamp(0.0, 1.0)
            value = (1.0 - w) * self.values[rows, j] + w * self.values[rows, j + 1]
        return value.clamp_min(self.floor)
