"""The loss's state term (``state_loss_weight`` > 0): a candidate's rollout, each state
component divided by its spread over the training rows' rollouts, so that the term weighs
every component (positions, speeds, angles) alike whatever its unit."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from bench.errors import BenchError
from bench.problem import Problem
from generators.diffusion.normaliser import MinMaxNormaliser


class StateTerm:
    """The scaled rollout of normalised candidates for ``problem`` (:meth:`fit` builds one)."""

    def __init__(self, problem: Problem, normaliser: MinMaxNormaliser,
                 spread: torch.Tensor) -> None:
        self.problem, self.normaliser, self.spread = problem, normaliser, spread

    @classmethod
    def fit(cls, problem: Problem, x: Any, y: Any, normaliser: MinMaxNormaliser,
            device: torch.device) -> StateTerm:
        """The term whose spread is each state component's standard deviation over the nodes
        of the rollouts of the training rows (x, y) (floored)."""
        states = np.asarray(problem.rollout(np.asarray(x, np.float64),
                                            np.asarray(y, np.float64)))
        finite = bool(np.all(np.isfinite(states)))
        if states.ndim != 3 or not finite:
            raise BenchError(f"state_loss_weight needs finite rollouts of shape (B, N+1, nx); "
                             f"{problem.name}'s rollout of the dataset gave {states.shape}"
                             + ("" if finite else " with non-finite states"))
        spread = states.reshape(-1, states.shape[-1]).std(axis=0)
        spread = np.maximum(spread, 1e-6 * max(float(spread.max()), 1.0))
        return cls(problem, normaliser, torch.tensor(spread, dtype=torch.float32, device=device))

    def __call__(self, x: torch.Tensor, y_raw: torch.Tensor) -> torch.Tensor:
        """The rollout of unnormalise(x) for x in [-1, 1], divided by the spread."""
        x_raw = self.normaliser.unnormalise_x(x.float())
        return self.problem.rollout(x_raw, y_raw.float()) / self.spread
