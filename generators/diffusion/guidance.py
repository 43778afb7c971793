"""Classifier-free guidance (Ho and Salimans 2022) as the paper writes it, with rescale.

The paper's guided noise (below eq. 6) is

    eps_bar = (w + 1) eps_theta(x_k, k, y) - w eps_theta(x_k, k, null),

so w = 0 is the conditional model. The authors' code writes null + s (cond - null), the same
family with s = w + 1: their s = 5 is w = 4 here. Guidance rescale (Lin et al. 2023, eq. 15-16,
as in the authors' code) pulls the guided noise's per-sample standard deviation back towards
the conditional prediction's: eps = phi * eps_bar * std(cond) / std(eps_bar) + (1 - phi) eps_bar.
"""

from __future__ import annotations

import torch


def guided_noise(cond: torch.Tensor, uncond: torch.Tensor, weight: float,
                 rescale: float) -> torch.Tensor:
    """(w + 1) cond - w uncond, then rescaled by phi = ``rescale``; rows are samples."""
    guided = (weight + 1.0) * cond - weight * uncond
    if rescale > 0.0 and weight != 0.0:
        ratio = cond.std(dim=1, keepdim=True) / guided.std(dim=1, keepdim=True).clamp_min(1e-12)
        guided = rescale * guided * ratio + (1.0 - rescale) * guided
    return guided
