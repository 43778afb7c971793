"""The Generator base class: problem parameters y in, candidate solutions x out.

``sample(problem, y (m, k), per_problem, seed) -> x (m, per_problem, n)`` in the problem's own
units. Trainable generators (the diffusion models) add training and checkpoints on top
(:class:`TrainableGenerator`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from bench.errors import ConfigError, ShapeError
from bench.problem import Problem, coerce_settings, validation_message


class GeneratorSettings(BaseModel):
    """Settings every generator has; a generator subclasses this with its own."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Generator(abc.ABC):
    """Maps problem parameters to candidate solutions."""

    name: ClassVar[str]
    description: ClassVar[str]
    Settings: ClassVar[type[GeneratorSettings]] = GeneratorSettings

    def __init__(self, settings: GeneratorSettings | Mapping[str, Any] | None = None) -> None:
        self.settings = coerce_settings(self.Settings, settings, "generator", self.name)

    def ready(self, problem: Problem) -> str | None:
        """Why this generator cannot sample for ``problem`` now (e.g. no checkpoint), or None."""
        return None

    def sample(self, problem: Problem, y: np.ndarray, per_problem: int, seed: int) -> np.ndarray:
        """``per_problem`` candidates for each row of y: shape (m, per_problem, n)."""
        y = np.asarray(y, dtype=float)
        if y.ndim != 2 or y.shape[1] != problem.k:
            raise ShapeError(f"{problem.name}: y must have shape (m, {problem.k}), got {y.shape}")
        if per_problem < 1:
            raise ShapeError(f"per_problem must be at least 1, got {per_problem}")
        x = self._sample(problem, y, per_problem, np.random.default_rng(seed))
        expected = (len(y), per_problem, problem.n)
        if x.shape != expected:
            raise RuntimeError(f"generator '{self.name}' returned {x.shape}, expected {expected}")
        return x

    @abc.abstractmethod
    def _sample(self, problem: Problem, y: np.ndarray, per_problem: int,
                rng: np.random.Generator) -> np.ndarray:
        """The candidates, shape (m, per_problem, n)."""


class TrainableGenerator(Generator):
    """A generator that learns p(x | y) from a dataset and keeps what it learnt in a checkpoint.

    ``TrainSettings`` is the pydantic model of one training run (network, schedule, optimiser,
    loss); the generator's own ``Settings`` say how to sample and which checkpoint to use.
    ``train`` leaves the generator holding the trained model, so ``sample`` works right after;
    ``save`` and ``load`` move a model to and from a checkpoint file.
    """

    TrainSettings: ClassVar[type[BaseModel]]

    @classmethod
    def train_settings(cls, values: Mapping[str, Any] | None = None) -> BaseModel:
        """``TrainSettings`` from plain values, or one clear ConfigError."""
        try:
            return cls.TrainSettings(**(values or {}))
        except ValidationError as err:
            raise ConfigError(
                f"invalid training settings for generator '{cls.name}': "
                f"{validation_message(err)}"
            ) from None

    @abc.abstractmethod
    def train(self, problem: Problem, dataset: Any, settings: BaseModel, out: Path,
              resume: bool = False, on_progress: Callable[[Any], None] | None = None,
              command: str = "") -> Path:
        """Train on ``dataset`` (a :class:`bench.data.Dataset`) and return the checkpoint kept.

        Writes its checkpoints into the directory ``out``; with ``resume`` it continues the run
        found there. ``command`` is recorded in the checkpoint as the command that made it.
        """

    @abc.abstractmethod
    def save(self, problem: Problem, path: Path) -> None:
        """Write the model held for ``problem`` to the checkpoint ``path``."""

    @abc.abstractmethod
    def load(self, path: Path, problem: Problem | None = None) -> None:
        """Read the checkpoint ``path``; refuse one made for another problem than ``problem``."""
