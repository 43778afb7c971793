"""Training rows mapped by the problem's symmetries (``train.augment``), in the model's units.

A symmetry g (:mod:`bench.symmetry`) is a signed permutation plus an offset in the problem's
units; composed with the min-max normaliser it is still one gather, one scale and one shift per
entry, so a batch is mapped on the device without leaving normalised units. The normaliser is
fitted on the images of the data under every element (:func:`fit_normaliser`); it is then
itself symmetric, g acts on normalised x as a signed permutation, and the noise of the
diffusion (isotropic there) and mu_GT's expected V are unchanged by it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from bench.symmetry import Symmetry
from generators.diffusion.normaliser import MinMaxNormaliser


def fit_normaliser(x: np.ndarray, y: np.ndarray,
                   elements: Sequence[Symmetry]) -> MinMaxNormaliser:
    """Min-max statistics of the rows and of their images under every element."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ends_x, ends_y = [], []
    for g in elements:
        gx, gy = g.apply_x(x), g.apply_y(y)
        ends_x += [gx.min(0), gx.max(0)]
        ends_y += [gy.min(0), gy.max(0)]
    return MinMaxNormaliser.fit(np.stack(ends_x), np.stack(ends_y))


class Augmenter:
    """Maps normalised rows (x in [-1, 1], y in [0, 1]) and raw y by a random element each."""

    def __init__(self, elements: Sequence[Symmetry], normaliser: MinMaxNormaliser,
                 device: torch.device) -> None:
        self.size = len(elements)
        x_low, x_span = _ends(normaliser.x_low, normaliser.x_high)
        y_low, y_span = _ends(normaliser.y_low, normaliser.y_high)
        x_centre = x_low + 0.5 * x_span
        parts: dict[str, list[np.ndarray]] = {key: [] for key in (
            "xi", "xa", "xb", "yi", "ya", "yb", "ys", "yo")}
        for g in elements:
            i, s, o = g.x_index, g.x_sign, g.x_offset
            parts["xi"].append(i)
            parts["xa"].append(s * x_span[i] / x_span)
            parts["xb"].append(2.0 * (s * x_centre[i] + o - x_centre) / x_span)
            i, s, o = g.y_index, g.y_sign, g.y_offset
            parts["yi"].append(i)
            parts["ya"].append(s * y_span[i] / y_span)
            parts["yb"].append((s * y_low[i] + o - y_low) / y_span)
            parts["ys"].append(s)
            parts["yo"].append(o)

        def stack(key: str, dtype: torch.dtype) -> torch.Tensor:
            return torch.as_tensor(np.stack(parts[key]), dtype=dtype, device=device)

        self.x_index, self.y_index = stack("xi", torch.long), stack("yi", torch.long)
        self.x_scale, self.x_shift = stack("xa", torch.float32), stack("xb", torch.float32)
        self.y_scale, self.y_shift = stack("ya", torch.float32), stack("yb", torch.float32)
        self.y_sign, self.y_offset = stack("ys", torch.float32), stack("yo", torch.float32)

    def draw(self, rows: int, generator: torch.Generator) -> torch.Tensor:
        """One element per row, uniformly."""
        return torch.randint(self.size, (rows,), generator=generator,
                             device=self.x_index.device)

    def __call__(self, which: torch.Tensor, x: torch.Tensor, y: torch.Tensor,
                 y_raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(g(x), g(y), g(y_raw)) row by row, g = element ``which[row]``."""
        def gather(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
            return values.gather(1, index[which])

        return (gather(x, self.x_index) * self.x_scale[which] + self.x_shift[which],
                gather(y, self.y_index) * self.y_scale[which] + self.y_shift[which],
                gather(y_raw, self.y_index) * self.y_sign[which] + self.y_offset[which])


def _ends(low: Sequence[float], high: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    low_a = np.asarray(low, np.float64)
    return low_a, np.asarray(high, np.float64) - low_a
