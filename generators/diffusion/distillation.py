"""Distillation of a diffusion model into a one-step student (beyond the paper; issue 37's
few-step sampler): knowledge distillation (Luhman and Luhman 2021, "Knowledge distillation in
iterative generative models for improved sampling speed").

A deterministic sampler (DPM-Solver++ or DDIM with eta 0) maps each standard normal draw
x_K to one sample: the teacher's x_0 = S(x_K; y). The student is the teacher's network, started
from its weights, trained by least squares to give that x_0 from (x_K, K, y) in one evaluation:

    L = mean over the batch of || f_student(x_K, t_K, y) - S(x_K; y) ||^2 / n,

each step with fresh draws x_K for the batch's rows (from the step's seeded generator, so a
resumed run takes the same steps) and their teacher samples computed there and then
(``teacher_steps`` network evaluations without gradient). With a fixed table of 8 draws per
row instead, the student memorised them: on tabletop its training loss fell to 0.0006 while
the validation rows' stayed at 0.009 after 500 of 4,000 steps. The student predicts x_0
(``prediction_type`` sample), so DDIM with one step from the last timestep (``trailing``)
returns its output clamped to [-1, 1]: the distilled generator's sampler. The student keeps
the teacher's normalisation, network and noise schedule; its checkpoints charge the
teacher's training seconds beside its own.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from bench.errors import BenchError, ConfigError
from generators.diffusion import checkpoint, losses
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.objectives import Batch, TrainingLoss
from generators.diffusion.run_folder import LAST
from generators.diffusion.settings import DiffusionSettings, DistillTrainSettings

if TYPE_CHECKING:
    from generators.diffusion.training import Trainer


def with_teacher_architecture(settings: DistillTrainSettings,
                              given: set[str]) -> DistillTrainSettings:
    """``settings`` with the teacher's network and schedule (predicting x_0); a network or
    schedule the user set (``given``) that differs is one ConfigError."""
    if settings.teacher is None:
        return settings
    meta = checkpoint.read_meta(checkpoint.resolve(settings.teacher))
    schedule = meta.schedule.model_copy(update={"prediction_type": "sample"})
    for key, theirs in (("network", meta.network), ("schedule", schedule)):
        if key in given and getattr(settings, key) != theirs:
            raise ConfigError(f"distilled: the student takes its {key} from the teacher "
                              f"({settings.teacher}); drop the {key} setting")
    return settings.model_copy(update={"network": meta.network, "schedule": schedule})


class DistillationLoss(TrainingLoss):
    """The student's least-squares loss on the teacher's samples (the module docstring)."""

    settings: DistillTrainSettings

    def __init__(self, settings: DistillTrainSettings) -> None:
        super().__init__(settings)
        self.teacher_path: Path | None = None
        self.teacher_meta: checkpoint.CheckpointMeta | None = None
        self.teacher: Any = None  # the teacher's DiffusionModel, after setup
        self.sampling: DiffusionSettings | None = None  # how the teacher samples
        self.timestep = 0  # the student's one timestep: DDIM's with one trailing step

    def prepare(self, trainer: Trainer) -> None:
        s = self.settings
        if s.teacher is None:
            raise BenchError(f"distilled needs a teacher: --train-set teacher=RUN/"
                             f"best.safetensors (a ddpm or constrained checkpoint of "
                             f"{trainer.problem.name})")
        if s.state_loss_weight > 0.0:
            raise BenchError("distilled has no state term: drop state_loss_weight")
        path = checkpoint.resolve(s.teacher)
        meta = checkpoint.read_meta(path)
        reason = checkpoint.mismatch(meta, trainer.problem)
        if reason:
            raise checkpoint.CheckpointError(f"teacher {path} does not fit: {reason}")
        if meta.network != s.network or meta.schedule.model_copy(
                update={"prediction_type": "sample"}) != s.schedule:
            raise BenchError(f"the student's network and schedule must be the teacher's "
                             f"({path}); leave them unset")
        self.teacher_path, self.teacher_meta = path, meta

    def normaliser(self) -> MinMaxNormaliser | None:
        return None if self.teacher_meta is None else self.teacher_meta.normaliser

    def setup(self, trainer: Trainer, resume: bool) -> None:
        """Load the teacher; a run from step 0 starts from its weights and is charged its
        training."""
        from generators.diffusion.model import DiffusionModel
        from generators.diffusion.schedule import sampling_scheduler

        assert self.teacher_path is not None and self.teacher_meta is not None  # prepare
        teacher = DiffusionModel.from_checkpoint(self.teacher_path, trainer.device)
        if not (resume and (trainer.out / LAST).is_file()):
            weights = teacher.network.state_dict()
            trainer.network.load_state_dict(weights)
            trainer.ema.load_state_dict(weights)
            trainer.charge(_training_only(self.teacher_meta.cost))
        one_step = DiffusionSettings(sampler="ddim", steps=1)
        self.timestep = int(sampling_scheduler(trainer.settings.schedule, one_step).timesteps[0])
        self.teacher = teacher
        s = self.settings
        self.sampling = DiffusionSettings(sampler=s.teacher_sampler, steps=s.teacher_steps,
                                          guidance_weight=s.teacher_guidance_weight)

    def loss(self, trainer: Trainer, network: nn.Module, batch: Batch,
             generator: torch.Generator) -> losses.LossTerms:
        from generators.diffusion.sampling import reverse_process

        if self.teacher is None or self.sampling is None:
            raise RuntimeError("DistillationLoss.loss before setup")
        n = trainer.problem.n
        noise = torch.randn((len(batch.rows), n), generator=generator, device=batch.y.device)
        target = reverse_process(self.teacher.network, batch.y, n, self.teacher.schedule,
                                 self.sampling, generator, noise=noise)
        t = torch.full((len(batch.rows),), self.timestep, dtype=torch.long,
                       device=noise.device)
        per_row = ((network(noise, t, batch.y) - target) ** 2).mean(dim=1)
        total = per_row.mean()
        zero = total.detach() * 0.0
        return losses.LossTerms(total=total, diffusion=total.detach(), violation=zero,
                                ratio=zero, per_row=per_row.detach(),
                                x0_error=per_row.detach(), t=t)


def _training_only(cost: checkpoint.TrainingCost | None) -> checkpoint.TrainingCost | None:
    """The teacher's training seconds, without its dataset's (the student's record has its
    own dataset's)."""
    if cost is None:
        return None
    return checkpoint.TrainingCost(wall_s=cost.wall_s, cpu_s=cost.cpu_s, gpu_s=cost.gpu_s,
                                   sessions=cost.sessions, partial=cost.partial)
