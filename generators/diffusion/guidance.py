"""Classifier-free guidance (Ho and Salimans 2022) as the paper writes it, with rescale.

The paper's guided noise (below eq. 6) is

    eps_bar = (w + 1) eps_theta(x_k, k, y) - w eps_theta(x_k, k, null),

so w = 0 is the conditional model. The authors' code writes null + s (cond - null), the same
family with s = w + 1: their s = 5 is w = 4 here. Guidance rescale (Lin et al. 2023, eq. 15-16,
as in the authors' code) pulls the guided noise's per-sample standard deviation back towards
the conditional prediction's: eps = phi * eps_bar * std(cond) / std(eps_bar) + (1 - phi) eps_bar.

Whatever the network predicts (eps, x_0 or v), guidance and its rescale are applied to the
noise its outputs imply (:func:`guided_prediction`), so a weight means the same for every
prediction type, and an epsilon model's samples are the authors' exactly. Without rescale the
choice does not matter: the three outputs are affine in each other at fixed (x_k, k).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from generators.diffusion.schedule import NoiseSchedule


def guided_noise(cond: torch.Tensor, uncond: torch.Tensor, weight: float,
                 rescale: float) -> torch.Tensor:
    """(w + 1) cond - w uncond, then rescaled by phi = ``rescale``; rows are samples."""
    guided = (weight + 1.0) * cond - weight * uncond
    if rescale > 0.0 and weight != 0.0:
        ratio = cond.std(dim=1, keepdim=True) / guided.std(dim=1, keepdim=True).clamp_min(1e-12)
        guided = rescale * guided * ratio + (1.0 - rescale) * guided
    return guided


def guided_prediction(schedule: NoiseSchedule, x_t: torch.Tensor, t: torch.Tensor,
                      cond: torch.Tensor, uncond: torch.Tensor, weight: float,
                      rescale: float) -> torch.Tensor:
    """Guided network output of the schedule's prediction type, guided in noise space."""
    if schedule.prediction_type == "epsilon":
        return guided_noise(cond, uncond, weight, rescale)
    eps = guided_noise(schedule.to_epsilon(x_t, t, cond), schedule.to_epsilon(x_t, t, uncond),
                       weight, rescale)
    return schedule.from_epsilon(x_t, t, eps)
