"""``constrained``: the constraint-aware diffusion model (Sec. 3.3).

The same network, schedule and sampler as ``ddpm``; only training differs, with the hybrid loss
L = L_diff + lambda * L_vio / mu_GT of eq. (9) (see :mod:`generators.diffusion.losses`).
"""

from __future__ import annotations

from typing import ClassVar

from generators.ddpm import DDPMGenerator
from generators.diffusion.settings import ConstrainedTrainSettings


class ConstrainedGenerator(DDPMGenerator):
    """Conditional DDPM trained with the violation-aware hybrid loss."""

    name = "constrained"
    description = "Constraint-aware diffusion: L_diff + lambda L_vio / mu_GT (Li et al. Sec. 3.3)"
    TrainSettings: ClassVar[type[ConstrainedTrainSettings]] = ConstrainedTrainSettings
