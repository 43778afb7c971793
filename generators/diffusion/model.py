"""A trained model: the network with its normaliser and schedule, ready to sample.

It is what a checkpoint's ``ema.*`` tensors and metadata describe; :meth:`DiffusionModel.sample`
turns problem parameters in the problem's units into candidates in the problem's units.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from generators.diffusion import checkpoint
from generators.diffusion.networks import build_network
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.sampling import reverse_process
from generators.diffusion.settings import DiffusionSettings, NetworkSettings, ScheduleSettings
from generators.threads import threads_for

EMA_PREFIX = "ema."


def resolve_device(name: str) -> torch.device:
    """``auto`` is CUDA when a GPU is visible, else the CPU; ``cuda`` without one is refused."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        from bench.errors import ConfigError

        raise ConfigError("device 'cuda' was asked for but torch sees no GPU (use auto or cpu)")
    return torch.device(name)


def ema_tensors(network: nn.Module, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
    """The weights of ``network`` as a checkpoint's ``ema.*`` tensors."""
    return {EMA_PREFIX + name: t.to(dtype) for name, t in network.state_dict().items()}


def chunk_seed(seed: int, chunk: int) -> int:
    """An independent torch seed for chunk ``chunk`` of a seeded sampling call."""
    state = np.random.SeedSequence([seed, chunk]).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 ^ int(state[1])


@dataclass
class DiffusionModel:
    """eps_theta (the EMA weights) with the statistics and schedule it was trained with."""

    network: nn.Module
    normaliser: MinMaxNormaliser
    network_settings: NetworkSettings
    schedule: ScheduleSettings
    meta: checkpoint.CheckpointMeta | None = None
    path: Path | None = None

    @property
    def device(self) -> torch.device:
        return next(self.network.parameters()).device

    @classmethod
    def from_checkpoint(cls, path: Path, device: torch.device) -> DiffusionModel:
        tensors, meta = checkpoint.read(path)
        network = build_network(meta.network, meta.n, meta.k)
        weights = {name.removeprefix(EMA_PREFIX): t.float() for name, t in tensors.items()
                   if name.startswith(EMA_PREFIX)}
        try:
            network.load_state_dict(weights)
        except RuntimeError as err:
            raise checkpoint.CheckpointError(
                f"checkpoint {path} is corrupt: its weights do not fit its network settings "
                f"({str(err).splitlines()[0]})") from None
        network.to(device).eval().requires_grad_(False)
        return cls(network, meta.normaliser, meta.network, meta.schedule, meta, path)

    def ema_tensors(self, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        return ema_tensors(self.network, dtype)

    def check_sampling(self, sampling: DiffusionSettings) -> None:
        """Refuse sampling settings that contradict the checkpoint (one clear line)."""
        asked, have = sampling.prediction_type, self.schedule.prediction_type
        if asked is not None and asked != have:
            where = f"checkpoint {self.path}" if self.path else "the model"
            raise checkpoint.CheckpointError(
                f"{where} predicts {have}, but prediction_type={asked} was asked for; drop "
                "the setting or use a checkpoint trained with that type")

    def sample(self, y: np.ndarray, per_problem: int, sampling: DiffusionSettings,
               seed: int, steering: Any | None = None) -> np.ndarray:
        """``per_problem`` candidates per row of y (m, k): float64, shape (m, per_problem, n).

        ``steering`` (a :class:`~generators.diffusion.steering.ConstraintSteering`) guides the
        reverse process towards the problem's constraints."""
        self.check_sampling(sampling)
        n = len(self.normaliser.x_low)
        y_norm = self.normaliser.normalise_y(np.asarray(y, dtype=np.float64))
        rows = torch.as_tensor(np.repeat(y_norm, per_problem, axis=0), dtype=torch.float32,
                               device=self.device)
        with threads_for(len(rows), sampling.threads):
            out = []
            for chunk, start in enumerate(range(0, len(rows), sampling.batch_size)):
                generator = torch.Generator(self.device).manual_seed(chunk_seed(seed, chunk))
                part = rows[start:start + sampling.batch_size]
                steer = resample = None
                if steering is not None:
                    raw = np.repeat(np.asarray(y, float), per_problem, axis=0)
                    steer = steering.for_rows(raw[start:start + sampling.batch_size],
                                              self.normaliser, self.schedule)
                    resample = steer.resample if steering.resample_interval else None
                out.append(reverse_process(self.network, part, n, self.schedule, sampling,
                                           generator, steer, resample))
        x = self.normaliser.unnormalise_x(torch.cat(out).double().cpu().numpy())
        return x.reshape(len(y), per_problem, n)
