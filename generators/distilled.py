"""``distilled``: a one-step student of a trained diffusion model (beyond the paper; issue 37's
few-step sampler).

``bench train --generator distilled --train-set teacher=RUN/best.safetensors`` trains the
teacher's network, from its weights, to give in one evaluation the sample that the teacher's
deterministic sampler (DPM-Solver++ with 5 steps by default, the screened pool's) draws from
the same noise (:mod:`generators.diffusion.distillation`). It samples like ``ddpm`` with DDIM
and one step, from the last timestep: one network evaluation per candidate, without
classifier-free guidance (the teacher's guidance is in what it learnt). There is no shipped
checkpoint: ``checkpoint`` names the run. Its offline cost is the teacher's training and its
own, with the dataset's solves.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from pydantic import BaseModel, Field, model_validator

from bench.generator import TrainSummary
from bench.problem import Problem
from bench.settings import OPTION
from generators.ddpm import DDPMGenerator
from generators.diffusion.settings import DiffusionSettings, DistillTrainSettings

if TYPE_CHECKING:
    from generators.diffusion.objectives import TrainingLoss


class DistilledSettings(DiffusionSettings):
    """How a one-step student samples: DDIM, one step, no guidance (the only way it was
    trained to be sampled)."""

    sampler: Literal["ddpm", "ddim", "dpm"] = Field(
        "ddim", json_schema_extra=OPTION, description="DDIM: with one step from the last "
        "timestep it returns the student's x_0.")
    steps: int | None = Field(1, ge=1, le=100_000, json_schema_extra=OPTION,
                              description="One: the student was trained for one step.")

    @model_validator(mode="after")
    def _one_step(self) -> DistilledSettings:
        if (self.sampler, self.steps, self.timestep_spacing) != ("ddim", 1, "trailing") \
                or self.guidance_weight != 0.0:
            raise ValueError("a distilled student samples in one step: sampler ddim, steps 1, "
                             "timestep_spacing trailing, guidance_weight 0")
        return self


class DistilledGenerator(DDPMGenerator):
    """A diffusion model's deterministic sampler, distilled into one network evaluation."""

    name = "distilled"
    description = ("One-step student of a diffusion model: the teacher's DPM-Solver++ sample "
                   "from the same noise in one network evaluation")
    Settings = DistilledSettings
    TrainSettings: ClassVar[type[DistillTrainSettings]] = DistillTrainSettings
    train_presets: ClassVar[dict[str, dict[str, Any]]] = {}
    settings: DistilledSettings

    def _train_hint(self, problem: Problem) -> str:
        return (f"run bench train --problem {problem.name} --generator distilled --data PATH "
                "--train-set teacher=RUN/best.safetensors and pass "
                "checkpoint=OUT/best.safetensors")

    def sampling_note(self) -> str:
        return "one step (DDIM from the last timestep)"

    @classmethod
    def train_settings(cls, values: Mapping[str, Any] | None = None) -> BaseModel:
        """As ``ddpm``'s, with the network and the noise schedule the teacher's."""
        from generators.diffusion.distillation import with_teacher_architecture

        settings = super().train_settings(values)
        assert isinstance(settings, DistillTrainSettings)
        return with_teacher_architecture(settings, set(values or {}))

    @classmethod
    def training_loss(cls, settings: Any) -> TrainingLoss:
        from generators.diffusion.distillation import DistillationLoss

        return DistillationLoss(settings)

    @classmethod
    def describe_training(cls, settings: Any) -> str:
        return (f"one-step student of {settings.teacher} ({settings.teacher_sampler}-"
                f"{settings.teacher_steps}), {settings.steps} steps, batch "
                f"{settings.batch_size}, lr {settings.lr:g}")

    def train(self, problem: Problem, dataset: Any, settings: Any, out: Path,
              resume: bool = False, on_progress: Callable[[Any], None] | None = None,
              command: str = "") -> TrainSummary:
        if not isinstance(settings, DistillTrainSettings):
            settings = self.train_settings(settings if isinstance(settings, dict) else None)
        return super().train(problem, dataset, settings, out, resume, on_progress, command)
