"""The training losses: L_diff (eq. 4) and the constraint-aware hybrid loss (eqs. 7-9).

Everything random in a loss (k, eps, the dropout mask b, the reverse-step noise z and which
rows V scores) is drawn first into a :class:`Noise`, so a loss is a plain function of the
batch and its noise (tests compare it with a hand computation).

The hybrid loss as implemented, for a batch of B rows with conditions kept on the rows C
(b = 0) and E = {i in C : k_i <= K_max}:

    L = mean_i |eps_theta(x_k, k, (1 - b) y) - eps|^2
        + lambda * (|E| / |C|) * mean_{i in S} V_i / mu_i

with S = E (or a uniform random subset of E of ``violation_rows`` rows), V_i = V(x~_{k-1}, y)
scored at the one-step reverse sample from the conditional prediction (only rows with b = 0
have one; the others would need a second forward pass), clamped to [-1, 1] and unnormalised,
and mu_i = max(mu_GT(x_0, y, k), floor). The factor |E| / |C| makes the term an unbiased
estimate of the authors' batch mean of 1[k <= K_max] V / mu_GT. L_diff is the mean over
entries, as in the authors' code (the paper writes the squared norm).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from generators.diffusion.schedule import NoiseSchedule

# V(x in [-1, 1], rows) -> (len(rows),): clamps are applied before; unnormalises and scores.
ViolationFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
# mu_GT(rows, t) -> (len(rows),), floored.
MuGTFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class Noise:
    """The random draws of one loss evaluation."""

    t: torch.Tensor  # (B,) diffusers timestep, k = t + 1
    eps: torch.Tensor  # (B, n) the noise of eq. (3)
    keep: torch.Tensor  # (B,) bool, True where the condition is kept (b = 0)
    z: torch.Tensor | None = None  # (B, n) the reverse-step noise of eq. (6)
    scored: torch.Tensor | None = None  # (S,) row indices where V is scored
    scored_weight: float = 0.0  # |E| / |C|


@dataclass
class LossTerms:
    """The loss and its parts, for the optimiser and the progress bar."""

    total: torch.Tensor
    diffusion: torch.Tensor  # L_diff
    violation: torch.Tensor  # mean V(x~_{k-1}) over the scored rows (L_vio)
    ratio: torch.Tensor  # the weighted mean of V / mu_GT that lambda multiplies


def draw_noise(batch: int, n: int, num_steps: int, p_uncond: float,
               generator: torch.Generator, device: torch.device,
               k_max: int | None = None, violation_rows: int | None = None) -> Noise:
    """k ~ U{1..K}, eps, z ~ N(0, I), b ~ Bernoulli(p_uncond); with ``k_max``, the rows to score."""
    t = torch.randint(0, num_steps, (batch,), generator=generator, device=device)
    eps = torch.randn((batch, n), generator=generator, device=device)
    keep = torch.rand((batch,), generator=generator, device=device) >= p_uncond
    noise = Noise(t=t, eps=eps, keep=keep)
    if k_max is None:
        return noise
    noise.z = torch.randn((batch, n), generator=generator, device=device)
    eligible = torch.nonzero(keep & (t + 1 <= k_max)).flatten()
    kept = int(keep.sum())
    noise.scored_weight = len(eligible) / kept if kept else 0.0
    if violation_rows is not None and len(eligible) > violation_rows:
        pick = torch.randperm(len(eligible), generator=generator, device=device)
        eligible = eligible[pick[:violation_rows]]
    noise.scored = eligible
    return noise


def noisy_prediction(network: nn.Module, schedule: NoiseSchedule, x0: torch.Tensor,
                     y: torch.Tensor, noise: Noise) -> tuple[torch.Tensor, torch.Tensor]:
    """(x_k, eps_theta(x_k, k, (1 - b) y + b null)); the null condition is all zeros."""
    x_t = schedule.q_sample(x0, noise.t, noise.eps)
    condition = torch.where(noise.keep[:, None], y, torch.zeros_like(y))
    return x_t, network(x_t, noise.t, condition).float()


def diffusion_loss(eps_pred: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """Eq. (4): E |eps_theta - eps|^2, averaged over entries."""
    return (eps_pred - eps).pow(2).mean()


def one_step_sample(schedule: NoiseSchedule, x_t: torch.Tensor, t: torch.Tensor,
                    eps_pred: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """x~_{k-1} of Sec. 3.3: eq. (6) with the conditional noise, clamped to [-1, 1]."""
    return schedule.reverse_step(x_t, t, eps_pred, z).clamp(-1.0, 1.0)


def vanilla_loss(network: nn.Module, schedule: NoiseSchedule, x0: torch.Tensor,
                 y: torch.Tensor, noise: Noise) -> LossTerms:
    """L_diff alone (the unconstrained baseline)."""
    _, eps_pred = noisy_prediction(network, schedule, x0, y, noise)
    loss = diffusion_loss(eps_pred, noise.eps)
    zero = loss.new_zeros(())
    return LossTerms(total=loss, diffusion=loss.detach(), violation=zero, ratio=zero)


def hybrid_loss(network: nn.Module, schedule: NoiseSchedule, x0: torch.Tensor,
                y: torch.Tensor, noise: Noise, violation: ViolationFn, mu_gt: MuGTFn,
                lambda_vio: float) -> LossTerms:
    """Eq. (9): L_diff + lambda * L_vio / mu_GT, as spelled out in the module docstring."""
    x_t, eps_pred = noisy_prediction(network, schedule, x0, y, noise)
    l_diff = diffusion_loss(eps_pred, noise.eps)
    rows = noise.scored
    if rows is None or noise.z is None:
        raise ValueError("hybrid_loss needs noise drawn with k_max (draw_noise)")
    if len(rows) == 0:
        zero = l_diff.new_zeros(())
        return LossTerms(total=l_diff, diffusion=l_diff.detach(), violation=zero, ratio=zero)
    t = noise.t[rows]
    x_prev = one_step_sample(schedule, x_t[rows], t, eps_pred[rows], noise.z[rows])
    values = violation(x_prev, rows)
    ratio = noise.scored_weight * (values / mu_gt(rows, t)).mean()
    return LossTerms(total=l_diff + lambda_vio * ratio, diffusion=l_diff.detach(),
                     violation=values.mean().detach(), ratio=ratio.detach())
