"""The Generator base class: problem parameters y in, candidate solutions x out.

``sample(problem, y (m, k), per_problem, seed) -> x (m, per_problem, n)`` in the problem's own
units. Trainable generators (the diffusion models) add training and checkpoints on top.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from bench.errors import ConfigError, ShapeError
from bench.problem import Problem, validation_message


class GeneratorSettings(BaseModel):
    """Settings every generator has; a generator subclasses this with its own."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Generator(abc.ABC):
    """Maps problem parameters to candidate solutions."""

    name: ClassVar[str]
    description: ClassVar[str]
    Settings: ClassVar[type[GeneratorSettings]] = GeneratorSettings

    def __init__(self, settings: GeneratorSettings | Mapping[str, Any] | None = None) -> None:
        if settings is None:
            settings = self.Settings()
        elif isinstance(settings, Mapping):
            try:
                settings = self.Settings(**settings)
            except ValidationError as err:
                raise ConfigError(
                    f"invalid settings for generator '{self.name}': {validation_message(err)}"
                ) from None
        self.settings = settings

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
