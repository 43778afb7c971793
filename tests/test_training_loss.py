"""The training loop takes its loss from the generator class: a loss defined outside the
trainer (here, in this file) trains a real tiny run, and the trainer's code names no loss."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from bench.dataset import load_dataset
from bench.registry import create_problem, plugin_class
from generators.ddpm import DDPMGenerator
from generators.diffusion import checkpoint, loop, training
from generators.diffusion.objectives import Batch, DiffusionLoss, HybridLoss, TrainingLoss
from generators.diffusion.settings import ConstrainedTrainSettings, TrainSettings
from tests.test_generators import SMALL, TINY_NET, tiny_dataset_dir

RUN = {"network": TINY_NET, "steps": 3, "batch_size": 8, "held_out_problems": 0,
       "device": "cpu", "augment": False}


class DoubledLoss(DiffusionLoss):
    """L_diff times 2, noting each hook the trainer calls and the size of each batch."""

    def __init__(self, settings: TrainSettings) -> None:
        super().__init__(settings)
        self.calls: list[str | int] = []

    def prepare(self, trainer: training.Trainer) -> None:
        self.calls.append("prepare")

    def setup(self, trainer: training.Trainer, resume: bool) -> None:
        self.calls.append("setup")

    def loss(self, trainer, network, batch: Batch, generator):
        terms = super().loss(trainer, network, batch, generator)
        terms.total = 2.0 * terms.total
        self.calls.append(len(batch.rows))
        return terms


class DoubledDDPM(DDPMGenerator):
    """``ddpm`` with another loss: the only training code it has is the choice (each loss it
    made kept in ``made``)."""

    made: list[DoubledLoss] = []

    @classmethod
    def training_loss(cls, settings):
        cls.made.append(DoubledLoss(settings))
        return cls.made[-1]


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", SMALL)


@pytest.fixture(scope="module")
def dataset(problem, tmp_path_factory):
    return load_dataset(tiny_dataset_dir(tmp_path_factory), problem)


def test_the_generator_classes_choose_their_losses():
    settings = ConstrainedTrainSettings()
    assert type(plugin_class("generator", "ddpm").training_loss(TrainSettings())) is DiffusionLoss
    chosen = plugin_class("generator", "constrained").training_loss(settings)
    assert isinstance(chosen, HybridLoss) and chosen.settings is settings


def test_a_loss_defined_outside_the_trainer_trains_a_real_run(problem, dataset, tmp_path):
    generator = DoubledDDPM({"sampler": "ddim", "steps": 5, "device": "cpu"})
    summary = generator.train(problem, dataset, generator.train_settings(RUN), tmp_path / "run")
    (loss,) = DoubledDDPM.made
    train_rows, val_rows = loop.split(len(dataset.x), loss.settings.val_fraction,
                                      loss.settings.seed)
    per_epoch = [len(rows) for rows in torch.arange(len(train_rows)).split(8)]
    # set-up, the 3 training steps, then validation's one batch
    assert loss.calls == ["prepare", "setup", *(per_epoch * 3)[:3], len(val_rows)]
    meta = checkpoint.read_meta(summary.checkpoint)
    assert meta.steps_done == 3 and meta.training == loss.settings.model_dump(mode="json")
    assert summary.validation_loss == pytest.approx(meta.history[-1].val_loss)
    assert generator.sample(problem, dataset.y[:1], 2, seed=0).shape == (1, 2, problem.n)


def test_the_trainer_calls_the_loss_it_is_given(problem, dataset, tmp_path):
    """The hooks in order, every training and validation batch through the loss, and the loss
    the optimiser and validation see is the given one's (twice L_diff, exactly)."""
    settings = TrainSettings(**RUN)
    results = {}
    for name, loss in (("plain", DiffusionLoss(settings)), ("doubled", DoubledLoss(settings))):
        trainer = training.Trainer(problem, dataset, settings, tmp_path / name, "ddpm", loss=loss)
        trainer.setup()
        val = trainer.validation_loss()
        step = trainer.train_step(trainer.train_rows[:8], torch.Generator().manual_seed(0), 0)
        results[name] = (val, float(step.total.detach()), float(step.diffusion), trainer)
    plain, doubled = results["plain"], results["doubled"]
    assert doubled[0] == 2.0 * plain[0] and doubled[1] == 2.0 * plain[1]
    assert doubled[2] == plain[2]  # L_diff as logged is the loss's own part
    loss = doubled[3].loss
    batches = -(-len(doubled[3].val_rows) // settings.batch_size)
    assert loss.calls[:2] == ["prepare", "setup"] and len(loss.calls) == 2 + batches + 1
    with pytest.raises(ValueError, match="other training settings"):
        training.Trainer(problem, dataset, settings, tmp_path / "other", "ddpm",
                         loss=DiffusionLoss(TrainSettings(**{**RUN, "steps": 4})))


def test_the_trainer_names_no_loss():
    """The loop knows losses through TrainingLoss alone: no branch on the settings' type, no
    cast, no word of the constraint-aware loss."""
    source = Path(training.__file__).read_text()
    assert "isinstance(" not in source
    assert not re.search("hybrid", source, re.IGNORECASE)
    assert "type: ignore" not in source
    assert "ConstrainedTrainSettings" not in source
    assert issubclass(DiffusionLoss, TrainingLoss) and issubclass(HybridLoss, TrainingLoss)
