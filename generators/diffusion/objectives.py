"""The training losses as objects the training loop calls, each with its own settings.

A generator class chooses its loss (:meth:`generators.ddpm.DDPMGenerator.training_loss`) and
:class:`.training.Trainer` calls it through :class:`TrainingLoss` alone, so a new loss is a new
subclass here or in a plugin, with no edit to the trainer:

* :class:`DiffusionLoss`: L_diff (eq. 4), what ``ddpm`` trains with;
* :class:`HybridLoss`: L_diff + lambda L_vio / mu_GT (eq. 9), what ``constrained`` trains with:
  its V (each constraint family weighed, or compiled, or the native kernel) and its mu_GT table
  (eq. 8), cached in the run directory as ``mu_gt.safetensors``.

The trainer draws nothing for a loss: all of a loss's random draws come from the ``generator``
it is passed, in the order :func:`.losses.draw_noise` takes them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from bench.errors import BenchError
from bench.problem import Problem
from generators.diffusion import checkpoint, losses
from generators.diffusion.loop import MU_GT_DRAWS, TrainProgress, seed_of
from generators.diffusion.mu_gt import MuGTTable
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.run_folder import MU_GT
from generators.diffusion.settings import ConstrainedTrainSettings, TrainSettings
from generators.violation_gradient import compiled_violation, native_violation

if TYPE_CHECKING:
    from generators.diffusion.training import Trainer


@dataclass
class Batch:
    """The rows of one loss evaluation as the loss sees them: after the symmetry map of an
    augmented training step, x_0 and y normalised, y also in the problem's units."""

    rows: torch.Tensor  # (B,) indices into the trainer's rows (mu_GT is looked up by them)
    x0: torch.Tensor  # (B, n) in [-1, 1]
    y: torch.Tensor  # (B, k) normalised
    y_raw: torch.Tensor  # (B, k) in the problem's units
    # the state term's arguments of losses.vanilla_loss and losses.hybrid_loss (``states``,
    # ``state_weight``); empty when ``state_loss_weight`` is 0
    state: dict[str, Any] = field(default_factory=dict)


class TrainingLoss:
    """What the trainer needs from a loss: two set-up hooks and the loss of a batch.

    ``prepare`` runs before any work (a setting this loss cannot train with is one clear error
    before the run directory exists); ``setup`` runs once the data, the schedule and the network
    are in place (and may cache tables in the run directory, restored on resume); ``loss``
    returns the :class:`.losses.LossTerms` the optimiser, the progress bar and validation use.
    """

    def __init__(self, settings: TrainSettings) -> None:
        self.settings = settings

    def prepare(self, trainer: Trainer) -> None:
        """Check the settings against the problem, before the run directory is made."""

    def setup(self, trainer: Trainer, resume: bool) -> None:
        """Build what the loss needs beyond the trainer's data, schedule and network."""

    def violation(self, problem: Problem, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """V(x, y) in the problem's units as this loss scores it: the problem's V."""
        return problem.violation(x, y)

    def normaliser(self) -> MinMaxNormaliser | None:
        """The normalisation the run must use (after ``prepare``); None: the trainer fits one
        to the data."""
        return None

    def loss(self, trainer: Trainer, network: nn.Module, batch: Batch,
             generator: torch.Generator) -> losses.LossTerms:
        raise NotImplementedError


class DiffusionLoss(TrainingLoss):
    """L_diff (eq. 4) alone, plus the state term when it is on: the unconstrained baseline."""

    def loss(self, trainer: Trainer, network: nn.Module, batch: Batch,
             generator: torch.Generator) -> losses.LossTerms:
        noise = losses.draw_noise(len(batch.rows), trainer.problem.n,
                                  trainer.schedule.num_steps, self.settings.p_uncond, generator,
                                  trainer.device)
        return losses.vanilla_loss(network, trainer.schedule, batch.x0, batch.y, noise,
                                   **batch.state)


class HybridLoss(TrainingLoss):
    """Eq. (9), :func:`.losses.hybrid_loss`, with V scored as ``settings`` say (family weights,
    ``compile_violation`` or ``native_violation``) and, for V at x~_{k-1}, mu_GT from a table
    computed once per run (eq. 8)."""

    settings: ConstrainedTrainSettings

    def __init__(self, settings: ConstrainedTrainSettings) -> None:
        super().__init__(settings)
        self._family_weights: tuple[torch.Tensor, torch.Tensor] | None = None
        self._compiled_violation: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
        self.mu_gt: MuGTTable | None = None

    def prepare(self, trainer: Trainer) -> None:
        """``violation_weights`` as a weight per row of g and h (None when it names none);
        an unknown family, or weights with a compiled or native V, is one clear error."""
        self._family_weights = None
        weights = self.settings.violation_weights
        if not weights:
            return
        if self.settings.compile_violation or self.settings.native_violation:
            raise BenchError("violation_weights works with the plain batched V only; drop "
                             "compile_violation / native_violation")
        try:
            rows = trainer.problem.family_weights(weights)
        except ValueError as exc:
            raise BenchError(f"violation_weights: {exc}") from None
        self._family_weights = tuple(torch.tensor(w, dtype=torch.float32, device=trainer.device)
                                     for w in rows)

    def setup(self, trainer: Trainer, resume: bool) -> None:
        """Choose who computes V, then compute (or restore) the mu_GT table with it.

        With ``compile_violation``: V through
        :func:`generators.violation_gradient.compiled_violation` (every input here is finite
        and of the right shape; dynamic shapes, so the varying number of scored rows compiles
        once). With ``native_violation``: V and its gradient from
        :func:`generators.violation_gradient.native_violation`."""
        self._compiled_violation = None
        if self.settings.native_violation:
            self._compiled_violation = native_violation(trainer.problem)
        elif self.settings.compile_violation:
            compiled = compiled_violation(trainer.problem)
            self._compiled_violation = lambda x, y: compiled(x, y)[0]
        self.mu_gt = self._mu_gt_table(trainer, resume)

    def violation(self, problem: Problem, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """V(x, y), each family's terms weighted by ``violation_weights`` where it names any."""
        if self._compiled_violation is not None:
            return self._compiled_violation(x, y)
        if self._family_weights is not None:
            _, ineq, eq = problem.evaluate(x, y)
            return problem.violation_of(ineq, eq, weights=self._family_weights)
        return problem.violation(x, y)

    def _mu_gt_table(self, trainer: Trainer, resume: bool) -> MuGTTable:
        s = self.settings
        path = trainer.out / MU_GT
        if resume and path.is_file():
            tensors, meta = checkpoint.read(path)
            if meta.dataset_fingerprint == trainer.fingerprint:
                return MuGTTable(tensors["grid"].to(trainer.device),
                                 tensors["values"].to(trainer.device), s.mu_gt_floor)
        generator = torch.Generator(trainer.device).manual_seed(seed_of(s.seed, MU_GT_DRAWS))
        table = MuGTTable.compute(
            trainer.schedule, trainer.violation, trainer.x0, trainer.y_raw, s.k_max,
            s.mu_gt_grid, s.mu_gt_draws, s.mu_gt_floor, generator,
            on_progress=lambda done, total: trainer.on_progress(
                TrainProgress("mu_gt", step=done, steps=total)))
        checkpoint.save(path, {"grid": table.grid, "values": table.values},
                        trainer.checkpoint_meta("mu_gt"))
        return table

    def loss(self, trainer: Trainer, network: nn.Module, batch: Batch,
             generator: torch.Generator) -> losses.LossTerms:
        s, mu_gt = self.settings, self.mu_gt
        if mu_gt is None:
            raise RuntimeError("HybridLoss.loss before setup")
        noise = losses.draw_noise(len(batch.rows), trainer.problem.n,
                                  trainer.schedule.num_steps, s.p_uncond, generator,
                                  trainer.device, k_max=s.k_max,
                                  violation_rows=s.violation_rows)
        # mu_GT of the row itself: V and the (isotropic) noise are unchanged by a symmetry
        return losses.hybrid_loss(
            network, trainer.schedule, batch.x0, batch.y, noise,
            violation=lambda x, scored: trainer.violation(x, batch.y_raw[scored]),
            mu_gt=lambda scored, t: mu_gt(batch.rows[scored], t), lambda_vio=s.lambda_vio,
            on=s.violation_on, **batch.state)


def loss_for(settings: TrainSettings) -> TrainingLoss:
    """The loss the built-in generators train with under ``settings`` (``constrained``'s for
    :class:`.settings.ConstrainedTrainSettings`, else ``ddpm``'s): the default of a trainer
    made without one."""
    if isinstance(settings, ConstrainedTrainSettings):
        return HybridLoss(settings)
    return DiffusionLoss(settings)
