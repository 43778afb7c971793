"""The noise schedule, the forward process and reverse steps (Li et al., Sec. 3.2).

Indexing: the paper's steps are k = 1..K with x_k ~ q(x_k | x_0); diffusers' timesteps are
t = k - 1 = 0..K-1. Code here uses t and says k where it quotes the paper. alphabar_t below is
the paper's alphabar_k, so x_{k-1} (the sample one step back) has alphabar_{t-1}, with
alphabar_{-1} = 1 (x_0 itself).

The betas come from diffusers' :class:`DDPMScheduler`, and sampling uses its schedulers (DDPM,
DDIM, DPM-Solver++) built on the same betas, so a shorter sampler is only a setting.
"""

from __future__ import annotations

from typing import Any

import torch

from generators.diffusion.settings import DiffusionSettings, ScheduleSettings


def ddpm_scheduler(settings: ScheduleSettings) -> Any:
    """diffusers' DDPMScheduler for this schedule (epsilon prediction, x_0 clamped to [-1, 1])."""
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    return DDPMScheduler(**_common(settings), variance_type=settings.variance_type,
                         clip_sample=settings.clip_sample, clip_sample_range=1.0)


def sampling_scheduler(settings: ScheduleSettings, sampling: DiffusionSettings,
                       device: torch.device | str = "cpu") -> Any:
    """The scheduler ``sampling.sampler`` with its timesteps set for ``sampling.steps``."""
    steps = sampling.steps or settings.num_train_timesteps
    if steps > settings.num_train_timesteps:
        from bench.errors import ConfigError

        raise ConfigError(f"steps ({steps}) exceeds the model's {settings.num_train_timesteps} "
                          "diffusion steps")
    common = {**_common(settings), "timestep_spacing": sampling.timestep_spacing}
    if sampling.sampler == "ddpm":
        from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

        scheduler = DDPMScheduler(**common, variance_type=settings.variance_type,
                                  clip_sample=settings.clip_sample, clip_sample_range=1.0)
    elif sampling.sampler == "ddim":
        from diffusers.schedulers.scheduling_ddim import DDIMScheduler

        scheduler = DDIMScheduler(**common, clip_sample=settings.clip_sample,
                                  clip_sample_range=1.0, set_alpha_to_one=True)
    else:
        from diffusers.schedulers.scheduling_dpmsolver_multistep import (
            DPMSolverMultistepScheduler,
        )

        # Dynamic thresholding at ratio 1 with max value 1 is exactly clamping x_0 to [-1, 1].
        scheduler = DPMSolverMultistepScheduler(
            **common, algorithm_type="dpmsolver++", solver_order=2,
            thresholding=settings.clip_sample, dynamic_thresholding_ratio=1.0,
            sample_max_value=1.0)
    scheduler.set_timesteps(steps, device=device)
    return scheduler


def _common(settings: ScheduleSettings) -> dict[str, Any]:
    return {"num_train_timesteps": settings.num_train_timesteps,
            "beta_schedule": settings.beta_schedule, "prediction_type": "epsilon"}


class NoiseSchedule:
    """beta_t, alpha_t = 1 - beta_t and alphabar_t = prod_{s <= t} alpha_s as tensors."""

    def __init__(self, settings: ScheduleSettings, device: torch.device | str = "cpu") -> None:
        scheduler = ddpm_scheduler(settings)
        self.settings = settings
        self.num_steps = settings.num_train_timesteps
        self.betas = scheduler.betas.to(device=device, dtype=torch.float32)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = scheduler.alphas_cumprod.to(device=device, dtype=torch.float32)
        previous = torch.cat([self.alphas_cumprod.new_ones(1), self.alphas_cumprod[:-1]])
        self.alphas_cumprod_prev = previous
        posterior = self.betas * (1.0 - previous) / (1.0 - self.alphas_cumprod)
        variance = posterior if settings.variance_type == "fixed_small" else self.betas.clone()
        variance[0] = 0.0  # no noise on the last reverse step (x_0 is returned as is)
        self.sigmas = variance.sqrt()

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Eq. (3): x_k = sqrt(alphabar_k) x_0 + sqrt(1 - alphabar_k) eps."""
        abar = self.alphas_cumprod[t][:, None]
        return abar.sqrt() * x0 + (1.0 - abar).sqrt() * eps

    def q_sample_previous(self, x0: torch.Tensor, t: torch.Tensor,
                          eps: torch.Tensor) -> torch.Tensor:
        """x_{k-1} ~ q(x_{k-1} | x_0), drawn with alphabar_{k-1} (x_0 itself when k = 1)."""
        abar = self.alphas_cumprod_prev[t][:, None]
        return abar.sqrt() * x0 + (1.0 - abar).sqrt() * eps

    def reverse_step(self, x_t: torch.Tensor, t: torch.Tensor, eps_pred: torch.Tensor,
                     z: torch.Tensor) -> torch.Tensor:
        """Eq. (6): x_{k-1} = (x_k - beta_k / sqrt(1 - alphabar_k) eps) / sqrt(alpha_k) + sigma_k z.

        Differentiable in ``eps_pred``: the one-step sample of the constraint-aware loss.
        """
        beta, alpha = self.betas[t][:, None], self.alphas[t][:, None]
        abar = self.alphas_cumprod[t][:, None]
        mean = (x_t - beta / (1.0 - abar).sqrt() * eps_pred) / alpha.sqrt()
        return mean + self.sigmas[t][:, None] * z
