"""Sampling-time constraint guidance: steer a trained model's reverse process with the gradient
of the problem's own violation, no retraining (universal guidance's forward step, Bansal et
al. 2023; the x_0 form of diffusion posterior sampling, Chung et al. 2023).

At every reverse step with k <= ``k_start``, the model's predicted x_0 (clamped to [-1, 1]) takes
``inner_steps`` steps

    x_0 <- clamp(x_0 - s_k * grad / rms(grad), -1, 1),
    grad = d V_margin(unnormalise(x_0), y) / d x_0,

where V_margin is V with every relaxed bound tightened by ``margin`` (as in
:mod:`generators.polish`)
and rms(grad) is each candidate's root-mean-square gradient entry, so s_k is a move in the
model's [-1, 1] units whatever V's scale, and a candidate that already holds is not moved. The
step-size schedule is s_k = ``step`` ("constant") or ``step * sqrt(alphabar_k)``
("alphabar": small while x_0 is a blurred mean, full near the data). The sampler then continues
from the output that implies the moved x_0, for every sampler and prediction type.

Optional resampling (Feynman-Kac steering, Singhal et al. 2025, with the immediate potential
exp(-lambda V(x_0))): after every ``resample_interval``-th reverse step but the last, the
candidates of one problem (rows with the same y) are treated as particles. Each is weighted by
exp(-lambda * V) of its predicted x_0 (before this step's move where one steering step already
computed V there, else after it) and the set is redrawn by systematic resampling, so a
particle whose path already clears the constraints replaces one that does not. The number of
network passes is unchanged; the ancestral noise of the later steps makes copies diverge again
(DDPM, and DDIM with eta > 0; the deterministic DPM-Solver++ is refused).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from bench.problem import Problem
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.schedule import NoiseSchedule
from generators.diffusion.settings import ScheduleSettings
from generators.violation_gradient import Backend, value_and_gradient


@dataclass(frozen=True)
class ConstraintSteering:
    """How to steer: step size, its schedule, where it starts and how many inner steps."""

    problem: Problem
    step: float
    k_start: int | None = None  # steer at every k <= k_start; None: every step
    inner_steps: int = 1
    schedule: Literal["constant", "alphabar"] = "constant"
    margin: float = 1e-3
    backend: Backend = "auto"  # who computes grad V (generators.violation_gradient)
    resample_interval: int = 0  # resample after every this many reverse steps; 0: never
    resample_strength: float = 1.0  # lambda of the potential exp(-lambda V), in 1 / V's units

    def for_rows(self, y: np.ndarray, normaliser: MinMaxNormaliser,
                 schedule: ScheduleSettings) -> RowSteering:
        """The ``steer`` callback of :func:`~generators.diffusion.sampling.reverse_process` for
        candidates of the problem parameters ``y`` (B, k), in the problem's units; its
        ``resample`` method is the process's ``resample`` callback."""
        return RowSteering(self, y, normaliser, NoiseSchedule(schedule).alphas_cumprod)

    def move(self, x0: torch.Tensor, y: torch.Tensor, normaliser: MinMaxNormaliser,
             size: float) -> torch.Tensor:
        """``inner_steps`` normalised gradient steps of size ``size`` on V_margin from ``x0``."""
        return self._move(x0, y, normaliser, size)[0]

    def _move(self, x0: torch.Tensor, y: torch.Tensor, normaliser: MinMaxNormaliser,
              size: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(the moved x0, V at the start of the last inner step)."""
        x0 = x0.detach()
        for _ in range(self.inner_steps):
            v, grad = self._value_and_gradient(x0, y, normaliser)
            rms = grad.pow(2).mean(dim=1, keepdim=True).sqrt()
            x0 = (x0 - size * grad / rms.clamp_min(1e-12)).clamp(-1.0, 1.0)
        return x0, v

    def gradient(self, x0: torch.Tensor, y: torch.Tensor,
                 normaliser: MinMaxNormaliser) -> torch.Tensor:
        """d V_margin(unnormalise(x0), y) / d x0, per row."""
        return self._value_and_gradient(x0, y, normaliser)[1]

    def _value_and_gradient(self, x0: torch.Tensor, y: torch.Tensor,
                            normaliser: MinMaxNormaliser) -> tuple[torch.Tensor, torch.Tensor]:
        """(V(unnormalise(x0), y), d V_margin / d x0), per row."""
        with torch.enable_grad():
            x0 = x0.detach().requires_grad_(True)
            x = normaliser.unnormalise_x(x0)
            v, grad_x = value_and_gradient(self.problem, x.detach(), y, self.margin,
                                           self.backend)
            (grad,) = torch.autograd.grad(x, x0, grad_outputs=grad_x)  # chain rule
        return v, torch.nan_to_num(grad)


class RowSteering:
    """Steering (and resampling) bound to one batch of candidates: the callbacks of
    :func:`~generators.diffusion.sampling.reverse_process`."""

    def __init__(self, steering: ConstraintSteering, y: np.ndarray, normaliser: MinMaxNormaliser,
                 alphas_cumprod: torch.Tensor) -> None:
        self.steering, self.normaliser, self.abar = steering, normaliser, alphas_cumprod
        self.y = torch.as_tensor(y, dtype=torch.float32)
        # particles of one problem: rows with the same parameters
        inverse = np.unique(np.asarray(y), axis=0, return_inverse=True)[1].reshape(-1)
        groups = [np.flatnonzero(inverse == g) for g in np.unique(inverse)]
        self.groups = [torch.as_tensor(g) for g in groups if len(g) > 1]
        self._v: tuple[int, torch.Tensor] | None = None  # (t, V of the steered x0's start)

    def __call__(self, x0: torch.Tensor, t: int) -> torch.Tensor | None:
        s = self.steering
        if s.step == 0.0 or (s.k_start is not None and t + 1 > s.k_start):
            return None
        size = s.step * (float(self.abar[t].sqrt()) if s.schedule == "alphabar" else 1.0)
        moved, v = s._move(x0, self.y.to(x0.device), self.normaliser, size)
        self._v = (t, v) if s.inner_steps == 1 else None  # after one step: V of this x0
        return moved

    def resample(self, x0: torch.Tensor, t: int, index: int, last: bool,
                 generator: torch.Generator) -> torch.Tensor | None:
        """Row indices that redraw the particles from their weights exp(-lambda V(x0)) after
        reverse step ``index`` (0-based); None where this step does not resample."""
        s = self.steering
        if s.resample_interval == 0 or last or (index + 1) % s.resample_interval:
            return None
        if self._v is not None and self._v[0] == t:
            v = self._v[1].to(x0.device)
        else:
            x = self.normaliser.unnormalise_x(x0)
            v = s.problem.violation(x.detach(), self.y.to(x0.device))
        v = torch.nan_to_num(torch.as_tensor(v, dtype=torch.float64), nan=torch.inf,
                             posinf=torch.inf)
        rows = torch.arange(len(x0))
        for members in self.groups:
            rows[members] = members[systematic_resample(
                -s.resample_strength * v[members], generator)]
        return rows.to(x0.device)


def systematic_resample(log_weights: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Indices of a systematic resample of m particles with these log weights (m,): each index
    i appears floor(m w_i) or ceil(m w_i) times, with one uniform draw for the set."""
    m = len(log_weights)
    finite = torch.isfinite(log_weights)
    if m <= 1 or not finite.any():
        return torch.arange(m)
    weights = torch.where(finite, (log_weights - log_weights[finite].max()).exp(),
                          torch.zeros_like(log_weights))
    cumulative = torch.cumsum(weights / weights.sum(), 0)
    offset = torch.rand((), generator=generator, device=generator.device).item()
    points = (torch.arange(m, dtype=torch.float64) + offset) / m
    return torch.searchsorted(cumulative.cpu(), points).clamp_max(m - 1)
