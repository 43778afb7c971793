"""The training losses: L_diff (eq. 4) and the constraint-aware hybrid loss (eqs. 7-9).

The network predicts eps (the paper), x_0 or v (``ScheduleSettings.prediction_type``); L_diff
is the mean squared error against that target, and the one-step sample x~_{k-1} of the hybrid
loss is the posterior mean given the predicted x_0 plus sigma_k z, which for an epsilon model
is eq. (6) exactly.

Everything random in a loss (k, eps, the dropout mask b, the reverse-step noise z and which
rows V scores) is drawn first into a :class:`Noise`, so a loss is a plain function of the
batch and its noise (tests compare it with a hand computation).

The hybrid loss as implemented, for a batch of B rows with conditions kept on the rows C
(b = 0) and E = {i in C : k_i <= K_max}:

    L = mean_i |f_theta(x_k, k, (1 - b) y) - target_i|^2
        + lambda * (|E| / |C|) * mean_{i in S} V_i / mu_i

with S = E (or a uniform random subset of E of ``violation_rows`` rows), V_i = V(x~_{k-1}, y)
scored at the one-step reverse sample from the conditional prediction (only rows with b = 0
have one; the others would need a second forward pass), clamped to [-1, 1] and unnormalised,
and mu_i = max(mu_GT(x_0, y, k), floor). The factor |E| / |C| makes the term an unbiased
estimate of the authors' batch mean of 1[k <= K_max] V / mu_GT. With ``on="predicted_x0"``
(``violation_on``, the training default, beyond the paper) V_i = V(x^_0,i) at the predicted x_0
clamped to [-1, 1], and mu_i = 1. L_diff is the mean over
entries, as in the authors' code (the paper writes the squared norm); target_i is eps_i, x_0,i
or v_i.

Beyond the paper, either loss may add a state term (``state_loss_weight`` w > 0):

    L += w * mean_{i, j, c} ((s_jc(x^_0,i) - s_jc(x_0,i)) / sigma_c)^2

over every row i, node j = 0..N and state component c, where s is the problem's rollout of
the unnormalised x, x^_0 the predicted x_0 (clamped to [-1, 1]) and sigma_c the spread of
component c over the training rollouts. The controls of x are integrated into the states, so
an error that L_diff weighs as small per entry can move the path by a radius; this term
weighs the prediction error where the constraints read it. For a rollout linear in x it is
a quadratic norm of x^_0 - x_0, minimised by the same posterior mean as L_diff.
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
# states(x in [-1, 1] (B, n)) -> (B, ...) the rollout's states, each component divided by its
# spread (the rows are those of the batch, so the function knows their y).
StateFn = Callable[[torch.Tensor], torch.Tensor]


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
    """The loss and its parts, for the optimiser, the progress bar and validation."""

    total: torch.Tensor
    diffusion: torch.Tensor  # L_diff
    violation: torch.Tensor  # mean V(x~_{k-1}) over the scored rows (L_vio)
    ratio: torch.Tensor  # the weighted mean of V / mu_GT that lambda multiplies
    state: torch.Tensor | None = None  # the state term before its weight, when it is on
    per_row: torch.Tensor | None = None  # (B,) L_diff of each row, detached
    x0_error: torch.Tensor | None = None  # (B,) mean squared error of the predicted x_0
    t: torch.Tensor | None = None  # (B,) the rows' timesteps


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
    """(x_k, f_theta(x_k, k, (1 - b) y + b null)); the null condition is all zeros."""
    x_t = schedule.q_sample(x0, noise.t, noise.eps)
    condition = torch.where(noise.keep[:, None], y, torch.zeros_like(y))
    return x_t, network(x_t, noise.t, condition).float()


def diffusion_loss(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. (4): E |f_theta - target|^2, averaged over entries (target eps in the paper)."""
    return (prediction - target).pow(2).mean()


def one_step_sample(schedule: NoiseSchedule, x_t: torch.Tensor, t: torch.Tensor,
                    prediction: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """x~_{k-1} of Sec. 3.3 from the conditional prediction, clamped to [-1, 1]: the posterior
    mean given the predicted x_0, plus sigma_k z (eq. (6) for an epsilon model)."""
    x0 = schedule.predicted_x0(x_t, t, prediction)
    return schedule.posterior_sample(x_t, t, x0, z).clamp(-1.0, 1.0)


def _diagnostics(schedule: NoiseSchedule, x0: torch.Tensor, x_t: torch.Tensor,
                 prediction: torch.Tensor, target: torch.Tensor,
                 t: torch.Tensor) -> dict[str, torch.Tensor]:
    with torch.no_grad():
        x0_pred = schedule.predicted_x0(x_t, t, prediction).clamp(-1.0, 1.0)
        return {"per_row": (prediction - target).pow(2).mean(dim=1),
                "x0_error": (x0_pred - x0).pow(2).mean(dim=1), "t": t}


def state_loss(schedule: NoiseSchedule, x0: torch.Tensor, x_t: torch.Tensor,
               prediction: torch.Tensor, t: torch.Tensor, states: StateFn) -> torch.Tensor:
    """The state term before its weight: the mean squared difference of the scaled rollouts of
    the predicted x_0 (clamped to [-1, 1]) and of x_0 (module docstring)."""
    predicted = schedule.predicted_x0(x_t, t, prediction).clamp(-1.0, 1.0)
    with torch.no_grad():
        reference = states(x0)
    return (states(predicted) - reference).pow(2).mean()


def _with_state(terms: LossTerms, schedule: NoiseSchedule, x0: torch.Tensor,
                x_t: torch.Tensor, prediction: torch.Tensor, t: torch.Tensor,
                states: StateFn | None, weight: float) -> LossTerms:
    if states is None or weight <= 0.0:
        return terms
    value = state_loss(schedule, x0, x_t, prediction, t, states)
    terms.total = terms.total + weight * value
    terms.state = value.detach()
    return terms


def vanilla_loss(network: nn.Module, schedule: NoiseSchedule, x0: torch.Tensor,
                 y: torch.Tensor, noise: Noise, states: StateFn | None = None,
                 state_weight: float = 0.0) -> LossTerms:
    """L_diff alone (the unconstrained baseline), plus the state term when it is on."""
    x_t, prediction = noisy_prediction(network, schedule, x0, y, noise)
    target = schedule.target(x0, noise.eps, noise.t)
    loss = diffusion_loss(prediction, target)
    zero = loss.new_zeros(())
    terms = LossTerms(total=loss, diffusion=loss.detach(), violation=zero, ratio=zero,
                      **_diagnostics(schedule, x0, x_t, prediction, target, noise.t))
    return _with_state(terms, schedule, x0, x_t, prediction, noise.t, states, state_weight)


def hybrid_loss(network: nn.Module, schedule: NoiseSchedule, x0: torch.Tensor,
                y: torch.Tensor, noise: Noise, violation: ViolationFn, mu_gt: MuGTFn,
                lambda_vio: float, states: StateFn | None = None,
                state_weight: float = 0.0, on: str = "one_step") -> LossTerms:
    """Eq. (9): L_diff + lambda * L_vio / mu_GT, as spelled out in the module docstring (plus
    the state term when it is on). ``on="predicted_x0"`` (beyond the paper) scores V at the
    predicted x_0 (clamped to [-1, 1]) instead of x~_{k-1}, unnormalised: mu_GT describes
    the noised ground truth at k - 1, and the reference of x^_0 is V(x_0), about 0."""
    x_t, prediction = noisy_prediction(network, schedule, x0, y, noise)
    target = schedule.target(x0, noise.eps, noise.t)
    l_diff = diffusion_loss(prediction, target)
    extra = _diagnostics(schedule, x0, x_t, prediction, target, noise.t)
    rows = noise.scored
    if rows is None or noise.z is None:
        raise ValueError("hybrid_loss needs noise drawn with k_max (draw_noise)")
    if len(rows) == 0:
        zero = l_diff.new_zeros(())
        terms = LossTerms(total=l_diff, diffusion=l_diff.detach(), violation=zero, ratio=zero,
                          **extra)
    else:
        t = noise.t[rows]
        if on == "predicted_x0":
            scored = schedule.predicted_x0(x_t[rows], t, prediction[rows]).clamp(-1.0, 1.0)
            values = violation(scored, rows)
            ratio = noise.scored_weight * values.mean()
        else:
            x_prev = one_step_sample(schedule, x_t[rows], t, prediction[rows], noise.z[rows])
            values = violation(x_prev, rows)
            ratio = noise.scored_weight * (values / mu_gt(rows, t)).mean()
        terms = LossTerms(total=l_diff + lambda_vio * ratio, diffusion=l_diff.detach(),
                          violation=values.mean().detach(), ratio=ratio.detach(), **extra)
    return _with_state(terms, schedule, x0, x_t, prediction, noise.t, states, state_weight)
