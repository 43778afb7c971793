"""The stateless pieces of the training loop: the progress event, the seeded random streams,
the rows a run trains on and their validation split, the learning-rate and EMA schedules, and
mixed precision.

Every random draw of a run comes from a stream seeded by (seed, word[, epoch]), one word per
use (:data:`INIT` ... :data:`SPLIT`), so a new draw in one use leaves the others unchanged and
a resumed run takes the same steps as one that was never interrupted.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from bench.errors import BenchError
from generators.diffusion.model import chunk_seed
from generators.diffusion.settings import TrainSettings

# the words of seed_of: the network's initial weights, an epoch's draws, validation's noise,
# the mu_GT table's draws, the validation split
INIT, EPOCH, VALIDATION, MU_GT_DRAWS, SPLIT = range(5)


@dataclass
class TrainProgress:
    """What the progress bar shows; ``phase`` is "mu_gt", "step" or "epoch"."""

    phase: Literal["mu_gt", "step", "epoch"]
    epoch: int = 0
    epochs: int = 0
    step: int = 0
    steps: int = 0
    l_diff: float = math.nan
    l_vio: float = math.nan
    ratio: float = math.nan
    val_loss: float = math.nan
    best_val_loss: float = math.nan  # the kept checkpoint's validation loss
    held_out_v: float = math.nan
    held_out_feasible: float = math.nan
    step_total: int = 0  # optimiser steps done in the run
    steps_total: int = 0  # optimiser steps planned


def seed_of(seed: int, *words: int) -> int:
    """The torch seed of the stream ``words`` of a run seeded ``seed``."""
    return chunk_seed(seed, int(np.random.SeedSequence(list(words)).generate_state(1)[0]))


def best_per_problem(dataset: Any) -> Any:
    """``dataset`` with only the lowest-objective kept solution of each problem (ties: the
    first start), in the dataset's order (``train.solutions=best``)."""
    order = np.lexsort((dataset.objective, dataset.problem_index))
    first = np.ones(len(order), bool)
    first[1:] = dataset.problem_index[order][1:] != dataset.problem_index[order][:-1]
    keep = np.sort(order[first])
    return dataclasses.replace(dataset, x=dataset.x[keep], y=dataset.y[keep],
                               problem_index=dataset.problem_index[keep],
                               objective=dataset.objective[keep],
                               solve_time_s=dataset.solve_time_s[keep])


def split(rows: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) row indices: a seeded random split by rows, as the authors did."""
    if rows < 2:
        raise BenchError(f"the dataset has {rows} kept row(s); training needs at least 2")
    order = np.random.default_rng(seed_of(seed, SPLIT)).permutation(rows)
    n_val = min(max(1, round(val_fraction * rows)), rows - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


class Autocast(nn.Module):
    """The network under CUDA autocast, returning float32."""

    def __init__(self, network: nn.Module, dtype: torch.dtype) -> None:
        super().__init__()
        self.network, self.dtype = network, dtype

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cuda", dtype=self.dtype):
            return self.network(*args).float()


@torch.no_grad()
def ema_update(ema: nn.Module, network: nn.Module, decay: float) -> None:
    """theta_ema <- decay theta_ema + (1 - decay) theta."""
    for averaged, current in zip(ema.parameters(), network.parameters(), strict=True):
        averaged.lerp_(current, 1.0 - decay)


def ema_decay_at(step: int, decay: float) -> float:
    """The EMA decay after ``step`` updates, warmed up as (1 + step) / (10 + step)."""
    return min(decay, (1.0 + step) / (10.0 + step))


def lr_at(step: int, total: int, settings: TrainSettings) -> float:
    """The learning rate of step ``step`` (0-based) of ``total``: linear warm-up, then constant
    or a cosine decay to 0 at the last step."""
    warmup = settings.warmup_steps
    if step < warmup:
        return settings.lr * (step + 1) / warmup
    if settings.lr_schedule == "constant":
        return settings.lr
    span = max(total - warmup, 1)
    return settings.lr * 0.5 * (1.0 + math.cos(math.pi * min(step - warmup, span) / span))


def planned_steps(settings: TrainSettings, steps_per_epoch: int) -> tuple[int, int]:
    """(optimiser steps, epochs) of a run: ``steps`` if set, else ``epochs`` full epochs."""
    if settings.steps is not None:
        return settings.steps, -(-settings.steps // steps_per_epoch)
    return settings.epochs * steps_per_epoch, settings.epochs
