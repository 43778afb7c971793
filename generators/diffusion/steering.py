"""Sampling-time constraint guidance: steer a trained model's reverse process with the gradient
of the problem's own violation, no retraining (universal guidance's forward step, Bansal et
al. 2023; the x_0 form of diffusion posterior sampling, Chung et al. 2023).

At every reverse step with k <= ``k_start``, the model's predicted x_0 (clamped to [-1, 1]) takes
``inner_steps`` steps

    x_0 <- clamp(x_0 - eta_k * grad / rms(grad), -1, 1),
    grad = d V_margin(unnormalise(x_0), y) / d x_0,

where V_margin is V with every relaxed bound tightened by ``margin`` (as in
:mod:`generators.polish`)
and rms(grad) is each candidate's root-mean-square gradient entry, so eta_k is a move in the
model's [-1, 1] units whatever V's scale, and a candidate that already holds is not moved. The
step-size schedule is eta_k = ``step`` ("constant") or ``step * sqrt(alphabar_k)``
("alphabar": small while x_0 is a blurred mean, full near the data). The sampler then continues
from the output that implies the moved x_0, for every sampler and prediction type.
"""

from __future__ import annotations

from collections.abc import Callable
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

    def for_rows(self, y: np.ndarray, normaliser: MinMaxNormaliser,
                 schedule: ScheduleSettings) -> Callable[[torch.Tensor, int], torch.Tensor | None]:
        """The ``steer`` callback of :func:`~generators.diffusion.sampling.reverse_process` for
        candidates of the problem parameters ``y`` (B, k), in the problem's units."""
        y_rows = torch.as_tensor(y, dtype=torch.float32)
        abar = NoiseSchedule(schedule).alphas_cumprod

        def steer(x0: torch.Tensor, t: int) -> torch.Tensor | None:
            if self.step == 0.0 or (self.k_start is not None and t + 1 > self.k_start):
                return None
            eta = self.step * (float(abar[t].sqrt()) if self.schedule == "alphabar" else 1.0)
            return self.move(x0, y_rows.to(x0.device), normaliser, eta)

        return steer

    def move(self, x0: torch.Tensor, y: torch.Tensor, normaliser: MinMaxNormaliser,
             eta: float) -> torch.Tensor:
        """``inner_steps`` normalised gradient steps of size ``eta`` on V_margin from ``x0``."""
        x0 = x0.detach()
        for _ in range(self.inner_steps):
            grad = self.gradient(x0, y, normaliser)
            rms = grad.pow(2).mean(dim=1, keepdim=True).sqrt()
            x0 = (x0 - eta * grad / rms.clamp_min(1e-12)).clamp(-1.0, 1.0)
        return x0

    def gradient(self, x0: torch.Tensor, y: torch.Tensor,
                 normaliser: MinMaxNormaliser) -> torch.Tensor:
        """d V_margin(unnormalise(x0), y) / d x0, per row."""
        with torch.enable_grad():
            x0 = x0.detach().requires_grad_(True)
            x = normaliser.unnormalise_x(x0)
            _, grad_x = value_and_gradient(self.problem, x.detach(), y, self.margin,
                                           self.backend)
            (grad,) = torch.autograd.grad(x, x0, grad_outputs=grad_x)  # chain rule
        return torch.nan_to_num(grad)
