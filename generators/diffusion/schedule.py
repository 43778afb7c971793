"""The noise schedule, the forward process and reverse steps (Li et al., Sec. 3.2).

Indexing: the paper's steps are k = 1..K with x_k ~ q(x_k | x_0); diffusers' timesteps are
t = k - 1 = 0..K-1. Code here uses t and says k where it quotes the paper. alphabar_t below is
the paper's alphabar_k, so x_{k-1} (the sample one step back) has alphabar_{t-1}, with
alphabar_{-1} = 1 (x_0 itself).

The betas come from diffusers' :class:`DDPMScheduler`, and sampling uses its schedulers (DDPM,
DDIM, DPM-Solver++) built on the same betas and the model's prediction type, so a shorter
sampler is only a setting.

What the network predicts (``ScheduleSettings.prediction_type``) is one of three equivalent
parameterisations of the same reverse process, given x_k and alphabar_k:

    epsilon:       eps                                x_0 = (x_k - sqrt(1 - abar) eps) / sqrt(abar)
    sample:        x_0
    v_prediction:  v = sqrt(abar) eps - sqrt(1 - abar) x_0, x_0 = sqrt(abar) x_k - sqrt(1 - abar) v

:meth:`NoiseSchedule.predicted_x0`, :meth:`NoiseSchedule.to_epsilon` and
:meth:`NoiseSchedule.from_epsilon` convert between them.
"""

from __future__ import annotations

import threading
from functools import lru_cache
from typing import Any

import torch

from generators.diffusion.settings import DiffusionSettings, ScheduleSettings


def ddpm_scheduler(settings: ScheduleSettings) -> Any:
    """diffusers' DDPMScheduler for this schedule (its prediction type, x_0 clamped to [-1, 1])."""
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler

    return DDPMScheduler(**_common(settings), variance_type=settings.variance_type,
                         clip_sample=settings.clip_sample, clip_sample_range=1.0)


_reused = threading.local()


def reused_sampling_scheduler(settings: ScheduleSettings, sampling: DiffusionSettings,
                              device: torch.device | str = "cpu") -> Any:
    """:func:`sampling_scheduler`, built once per thread and sampler setting and reset for each
    use by setting its timesteps again (which clears what a DDPM, DDIM or DPM-Solver++ step
    keeps: the step index and DPM-Solver++'s previous outputs), so it steps exactly as a new
    one does. A new one costs 2 ms (diffusers' config machinery), as much as a one-step
    student's whole draw; one per thread, since a scheduler's step changes its state."""
    cache = getattr(_reused, "schedulers", None)
    if cache is None:
        cache = _reused.schedulers = {}
    key = (settings, sampling.sampler, sampling.steps, sampling.timestep_spacing, str(device))
    scheduler = cache.get(key)
    if scheduler is None:
        if len(cache) >= 16:
            cache.clear()
        scheduler = cache[key] = sampling_scheduler(settings, sampling, device)
    else:
        scheduler.set_timesteps(sampling.steps or settings.num_train_timesteps, device=device)
    return scheduler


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
            "beta_schedule": settings.beta_schedule,
            "prediction_type": settings.prediction_type}


@lru_cache(maxsize=16)
def shared_noise_schedule(settings: ScheduleSettings, device: str = "cpu") -> NoiseSchedule:
    """One :class:`NoiseSchedule` per schedule and device, for callers that only read it (the
    reverse process): building one costs 2 ms."""
    return NoiseSchedule(settings, device)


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
        # The posterior mean of q(x_{k-1} | x_k, x_0) (Ho et al. 2020, eq. 7): coefficients of
        # x_0 and x_k. At k = 1 they are 1 and 0: the mean is x_0 itself.
        self.posterior_x0 = previous.sqrt() * self.betas / (1.0 - self.alphas_cumprod)
        self.posterior_xt = self.alphas.sqrt() * (1.0 - previous) / (1.0 - self.alphas_cumprod)
        self.prediction_type = settings.prediction_type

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

        The paper's reverse step for an epsilon model; :meth:`posterior_sample` is the same
        step written for any prediction type (they agree for epsilon, a test checks it).
        """
        beta, alpha = self.betas[t][:, None], self.alphas[t][:, None]
        abar = self.alphas_cumprod[t][:, None]
        mean = (x_t - beta / (1.0 - abar).sqrt() * eps_pred) / alpha.sqrt()
        return mean + self.sigmas[t][:, None] * z

    def target(self, x0: torch.Tensor, eps: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """What the network is trained to output at x_k = q(x_0, k, eps): eps, x_0 or v."""
        if self.prediction_type == "epsilon":
            return eps
        if self.prediction_type == "sample":
            return x0
        abar = self.alphas_cumprod[t][:, None]
        return abar.sqrt() * eps - (1.0 - abar).sqrt() * x0

    def predicted_x0(self, x_t: torch.Tensor, t: torch.Tensor,
                     output: torch.Tensor) -> torch.Tensor:
        """x_0 implied by the network's output at (x_k, k); differentiable, not clamped."""
        if self.prediction_type == "sample":
            return output
        abar = self.alphas_cumprod[t][:, None]
        if self.prediction_type == "epsilon":
            return (x_t - (1.0 - abar).sqrt() * output) / abar.sqrt()
        return abar.sqrt() * x_t - (1.0 - abar).sqrt() * output

    def to_epsilon(self, x_t: torch.Tensor, t: torch.Tensor,
                   output: torch.Tensor) -> torch.Tensor:
        """The noise eps implied by the network's output at (x_k, k)."""
        if self.prediction_type == "epsilon":
            return output
        abar = self.alphas_cumprod[t][:, None]
        if self.prediction_type == "sample":
            return (x_t - abar.sqrt() * output) / (1.0 - abar).sqrt()
        return (1.0 - abar).sqrt() * x_t + abar.sqrt() * output

    def from_epsilon(self, x_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """The network output of this prediction type that implies the noise ``eps``."""
        if self.prediction_type == "epsilon":
            return eps
        abar = self.alphas_cumprod[t][:, None]
        x0 = (x_t - (1.0 - abar).sqrt() * eps) / abar.sqrt()
        if self.prediction_type == "sample":
            return x0
        return abar.sqrt() * eps - (1.0 - abar).sqrt() * x0

    def from_x0(self, x_t: torch.Tensor, t: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """The network output of this prediction type that implies the clean sample ``x0``."""
        if self.prediction_type == "sample":
            return x0
        abar = self.alphas_cumprod[t][:, None]
        eps = (x_t - abar.sqrt() * x0) / (1.0 - abar).sqrt()
        if self.prediction_type == "epsilon":
            return eps
        return abar.sqrt() * eps - (1.0 - abar).sqrt() * x0

    def posterior_sample(self, x_t: torch.Tensor, t: torch.Tensor, x0: torch.Tensor,
                         z: torch.Tensor) -> torch.Tensor:
        """x_{k-1} = mu~(x_k, x_0) + sigma_k z: one reverse step given a predicted x_0.

        Differentiable in ``x0``: the one-step sample of the constraint-aware loss, whatever the
        network predicts.
        """
        mean = self.posterior_x0[t][:, None] * x0 + self.posterior_xt[t][:, None] * x_t
        return mean + self.sigmas[t][:, None] * z
