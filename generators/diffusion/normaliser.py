"""Min-max scaling of x and y from dataset statistics (the authors' normalisation).

x is scaled to [0, 1] and then to [-1, 1], the range the diffusion model works in; y is scaled
to [0, 1], so the null condition (all zeros) is the low corner of the condition box. A column
that is constant in the data gets a tiny span centred on its value, so it maps to 0 and back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    import torch

MIN_SPAN = 1e-6


class MinMaxNormaliser(BaseModel):
    """Per-column (low, high) of x and y; stored in every checkpoint's metadata."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_low: list[float]
    x_high: list[float]
    y_low: list[float]
    y_high: list[float]

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray) -> MinMaxNormaliser:
        """Statistics of the rows x (N, n) and y (N, k)."""
        x_low, x_high = _range(np.asarray(x, dtype=float))
        y_low, y_high = _range(np.asarray(y, dtype=float))
        return cls(x_low=x_low.tolist(), x_high=x_high.tolist(),
                   y_low=y_low.tolist(), y_high=y_high.tolist())

    def _x(self, like: Any) -> tuple[Any, Any]:
        return _as(self.x_low, like), _as(self.x_high, like)

    def normalise_x(self, x: Any) -> Any:
        """x in the problem's units -> [-1, 1] (numpy or torch)."""
        low, high = self._x(x)
        return 2.0 * (x - low) / (high - low) - 1.0

    def unnormalise_x(self, x: Any) -> Any:
        """[-1, 1] -> the problem's units; differentiable for torch input."""
        low, high = self._x(x)
        return low + (x + 1.0) * 0.5 * (high - low)

    def normalise_y(self, y: Any) -> Any:
        """y in the problem's units -> [0, 1]."""
        low, high = _as(self.y_low, y), _as(self.y_high, y)
        return (y - low) / (high - low)


def _range(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    low, high = values.min(axis=0), values.max(axis=0)
    centre, span = 0.5 * (low + high), np.maximum(high - low, MIN_SPAN)
    return centre - 0.5 * span, centre + 0.5 * span


def _as(values: list[float], like: Any) -> Any:
    if isinstance(like, np.ndarray):
        return np.asarray(values, dtype=like.dtype if like.dtype.kind == "f" else float)
    import torch

    tensor: torch.Tensor = like
    return torch.as_tensor(values, dtype=tensor.dtype, device=tensor.device)
