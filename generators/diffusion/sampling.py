"""The reverse process: x_K ~ N(0, I), then K (or fewer) guided reverse steps (eq. 6).

Conditional and null predictions come from one forward pass over a batch of 2B rows. The
scheduler (DDPM, DDIM or DPM-Solver++, set up with the model's prediction type) turns each
guided output into the next sample and clamps its predicted x_0 to [-1, 1]; the result is
clamped to [-1, 1] as well.

An optional ``steer`` (sampling-time constraint guidance, :mod:`.steering`) moves the
predicted x_0 of a step before the scheduler uses it; the output handed on is the one that
implies the moved x_0, so every sampler and prediction type is steered the same way. An
optional ``resample`` then returns row indices that redraw the batch (particles of one problem
replacing each other, :mod:`.steering`); the sample and the step's output follow them.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from bench.errors import ConfigError
from generators.diffusion.guidance import guided_prediction
from generators.diffusion.schedule import reused_sampling_scheduler, shared_noise_schedule
from generators.diffusion.settings import DiffusionSettings, ScheduleSettings

# (predicted x_0 in [-1, 1], diffusers timestep t) -> the x_0 to use; None: leave this step
Steer = Callable[[torch.Tensor, int], torch.Tensor | None]
# (x_0 in [-1, 1], t, step index, last step?, generator) -> row indices; None: keep the rows
Resample = Callable[[torch.Tensor, int, int, bool, torch.Generator], torch.Tensor | None]


@torch.no_grad()
def reverse_process(network: nn.Module, y: torch.Tensor, n: int, schedule: ScheduleSettings,
                    sampling: DiffusionSettings, generator: torch.Generator,
                    steer: Steer | None = None,
                    resample: Resample | None = None,
                    noise: torch.Tensor | None = None) -> torch.Tensor:
    """Samples x_0 in [-1, 1], shape (B, n), one per row of the normalised condition y (B, k),
    from the standard normal draws ``noise`` (B, n) when given (a deterministic sampler then
    maps them to the same samples every time: what distillation learns), else from draws of
    ``generator``."""
    scheduler = reused_sampling_scheduler(schedule, sampling, device=y.device)
    noise_schedule = shared_noise_schedule(schedule, str(y.device))
    if noise is None:
        noise = torch.randn((len(y), n), generator=generator, device=y.device)
    x = noise * scheduler.init_noise_sigma
    weight, guided = sampling.guidance_weight, sampling.guidance_weight != 0.0
    conditions = torch.cat([y, torch.zeros_like(y)]) if guided else y
    # DDIM continues along the noise implied by the clamped x_0, as DDPM's posterior does;
    # with the raw guided noise, eta = 0 and strong guidance drive samples into the clamp.
    extra = ({"eta": sampling.eta, "use_clipped_model_output": True}
             if sampling.sampler == "ddim" else {})
    if resample is not None and sampling.sampler == "dpm":
        raise ConfigError("resampling needs a stochastic sampler (ddpm, or ddim with eta > 0); "
                          "DPM-Solver++ is deterministic, so resampled copies would stay equal")
    timesteps = scheduler.timesteps
    for index, t in enumerate(timesteps):
        rows = torch.cat([x, x]) if guided else x
        k = torch.full((len(rows),), int(t), device=y.device, dtype=torch.long)
        output = network(scheduler.scale_model_input(rows, t), k, conditions)
        if guided:
            cond, uncond = output.chunk(2)
            output = guided_prediction(noise_schedule, x, k[:len(x)], cond, uncond, weight,
                                       sampling.guidance_rescale)
        if steer is not None or resample is not None:
            x0 = noise_schedule.predicted_x0(x, k[:len(x)], output).clamp(-1.0, 1.0)
            moved = steer(x0, int(t)) if steer is not None else None
            if moved is not None:
                x0, output = moved, noise_schedule.from_x0(x, k[:len(x)], moved)
            chosen = (resample(x0, int(t), index, index == len(timesteps) - 1, generator)
                      if resample is not None else None)
            if chosen is not None:
                x, output = x[chosen], output[chosen]
        # As (B, 1, n): diffusers' thresholding (DPM-Solver's x_0 clamp) needs a channel axis.
        x = scheduler.step(output[:, None], t, x[:, None], generator=generator,
                           **extra).prev_sample[:, 0]
    return x.clamp(-1.0, 1.0)
