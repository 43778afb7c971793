"""What a training run measures at each checkpoint, so a user can see whether the model learns
its condition before any benchmark is run.

* Validation per noise level: L_diff and the error of the predicted x_0 in equal ranges of k.
  An epsilon model's L_diff says little at high k, where its target is nearly the input; the
  x_0 error is comparable across prediction types and shows where the condition is learnt.
* A held-out check: candidates for fixed problems of a validation stream (disjoint from the
  training and test streams, so model selection never sees a test problem), scored by the
  problem's V, in total and per constraint family.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from bench import seeds
from bench.problem import Problem
from generators.diffusion.checkpoint import HeldOutCheck, NoiseBucket
from generators.diffusion.settings import DiffusionSettings

VALIDATION_STREAM = seeds.VALIDATION  # the held-out checks' problems: never the test ones


def bucket_edges(num_steps: int, buckets: int) -> list[tuple[int, int]]:
    """(k_low, k_high) of ``buckets`` equal ranges of k = 1..K, inclusive."""
    edges = np.linspace(0, num_steps, buckets + 1).round().astype(int)
    return [(int(a) + 1, int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def noise_buckets(t: torch.Tensor, loss: torch.Tensor, x0_error: torch.Tensor,
                  num_steps: int, buckets: int) -> list[NoiseBucket]:
    """Mean per-row ``loss`` and ``x0_error`` of the rows whose k = t + 1 falls in each bucket."""
    k = (t + 1).cpu()
    loss, x0_error = loss.cpu(), x0_error.cpu()
    out = []
    for low, high in bucket_edges(num_steps, buckets):
        rows = (k >= low) & (k <= high)
        count = int(rows.sum())
        out.append(NoiseBucket(
            k_low=low, k_high=high, rows=count,
            loss=float(loss[rows].mean()) if count else math.nan,
            x0_error=float(x0_error[rows].mean()) if count else math.nan))
    return out


class HeldOutSet:
    """``problems`` fixed validation-stream problems and ``samples`` candidates for each."""

    def __init__(self, problem: Problem, problems: int, samples: int) -> None:
        self.problem, self.samples = problem, samples
        self.y = seeds.params(problem, VALIDATION_STREAM, 0, range(problems))

    def check(self, model: Any, sampling: DiffusionSettings, seed: int = 0) -> HeldOutCheck:
        """Sample ``model`` (a :class:`~generators.diffusion.model.DiffusionModel`) and score."""
        problem = self.problem
        x = problem.clip(model.sample(self.y, self.samples, sampling, seed))
        flat_x = x.reshape(-1, problem.n)
        flat_y = np.repeat(self.y, self.samples, axis=0)
        v = np.asarray(problem.violation(flat_x, flat_y), float)
        tol = problem.settings.feasibility_tol
        families = problem.violation_by_family(flat_x, flat_y)
        return HeldOutCheck(
            problems=len(self.y), samples=self.samples,
            v_mean=float(np.mean(v)), v_median=float(np.median(v)),
            feasible_permille=1e3 * float(np.mean(v < tol)),
            v_by_family={name: float(np.mean(g)) for name, g in families.items()},
            satisfied_by_family={name: float(np.mean(g < tol)) for name, g in families.items()})
