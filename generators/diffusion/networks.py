"""Noise predictors eps_theta(x_k, k, y) (Li et al., Sec. 3.2 and 4).

Both networks share the authors' conditioning: a sinusoidal embedding of k through a two-layer
MLP, a condition encoder Linear(k, 256) -> GELU -> Linear(256, 512), and ResNet blocks whose
first normalisation is modulated by FiLM, h * (1 + scale) + shift, from the two embeddings.

* :class:`MLPUNet`: x as a vector; residual MLP blocks down (n -> d_1 -> ... -> d_L), a middle
  block, and up again with skip connections. Fast on a CPU; the default.
* :class:`UNet1D`: x as a 1-channel sequence of n values, the authors' 1-D convolutional U-Net
  (base 128 channels, multipliers (4, 4, 8): 512/512/1024; two ResNet blocks of Conv1d k3 +
  GroupNorm + SiLU per level). The authors' linear and full attention layers are left out:
  on sequences of ~160 values they cost more than they are likely to add here. The sequence is
  zero-padded to a multiple of 2^(levels - 1) so it halves evenly, and cropped back.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from generators.diffusion.settings import NetworkSettings


class SinusoidalEmbedding(nn.Module):
    """k -> (sin(k w_i), cos(k w_i)), w_i = 10000^(-i / (d/2 - 1)) (Vaswani et al.)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        exponent = -math.log(10000.0) / max(half - 1, 1)
        self.register_buffer("frequencies", torch.exp(exponent * torch.arange(half)),
                             persistent=False)

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        angles = k.float()[:, None] * self.frequencies[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conditioning(nn.Module):
    """The embedding e(k, y) = [MLP(sinusoidal(k)), Enc(y)] that every block's FiLM reads."""

    def __init__(self, k_dim: int, settings: NetworkSettings) -> None:
        super().__init__()
        self.time = nn.Sequential(
            SinusoidalEmbedding(settings.time_dim),
            nn.Linear(settings.time_dim, settings.time_emb_dim), nn.GELU(),
            nn.Linear(settings.time_emb_dim, settings.time_emb_dim))
        self.condition = nn.Sequential(
            nn.Linear(k_dim, settings.cond_hidden), nn.GELU(),
            nn.Linear(settings.cond_hidden, settings.cond_emb_dim))
        self.dim = settings.time_emb_dim + settings.cond_emb_dim

    def forward(self, k: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.time(k), self.condition(y)], dim=-1)


class ResBlock(nn.Module):
    """h -> R(h) + B_2(B_1(h, FiLM(e))): the ResNet block of lucidrains' U-Net.

    B(h) = SiLU(GroupNorm(W h)), with FiLM applied after the first GroupNorm. ``W`` is a Linear
    layer on (B, C) features or a Conv1d (kernel 3) on (B, C, L) sequences.
    """

    def __init__(self, d_in: int, d_out: int, emb_dim: int, groups: int, conv: bool) -> None:
        super().__init__()
        self.conv = conv
        self.layer1 = _layer(d_in, d_out, conv)
        self.norm1 = nn.GroupNorm(groups, d_out)
        self.layer2 = _layer(d_out, d_out, conv)
        self.norm2 = nn.GroupNorm(groups, d_out)
        self.film = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * d_out))
        self.act = nn.SiLU()
        self.residual = (nn.Identity() if d_in == d_out else
                         nn.Conv1d(d_in, d_out, 1) if conv else nn.Linear(d_in, d_out))

    def forward(self, h: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(emb).chunk(2, dim=-1)
        if self.conv:
            scale, shift = scale[..., None], shift[..., None]
        out = self.norm1(self.layer1(h)) * (1 + scale) + shift
        out = self.act(self.norm2(self.layer2(self.act(out))))
        return out + self.residual(h)


def _layer(d_in: int, d_out: int, conv: bool) -> nn.Module:
    return nn.Conv1d(d_in, d_out, 3, padding=1) if conv else nn.Linear(d_in, d_out)


class MLPUNet(nn.Module):
    """eps_theta(x_k, k, y) for x as a vector: n -> d_1 .. d_L -> mid -> d_L .. d_1 -> n."""

    def __init__(self, n: int, k_dim: int, settings: NetworkSettings) -> None:
        super().__init__()
        dims = settings.mlp_dims
        self.conditioning = Conditioning(k_dim, settings)
        emb, groups = self.conditioning.dim, settings.groups
        self.condition_at_input = settings.condition_at_input
        self.inp = nn.Linear(n + (k_dim if self.condition_at_input else 0), dims[0])
        pairs = list(zip((dims[0], *dims[:-1]), dims, strict=True))
        self.down = nn.ModuleList(ResBlock(a, b, emb, groups, False) for a, b in pairs)
        self.mid = ResBlock(dims[-1], dims[-1], emb, groups, False)
        self.up = nn.ModuleList(ResBlock(2 * b, a, emb, groups, False)
                                for a, b in reversed(pairs))
        self.out = nn.Linear(dims[0], n)

    def forward(self, x: torch.Tensor, k: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        emb = self.conditioning(k, y)
        h = self.inp(torch.cat([x, y], dim=-1) if self.condition_at_input else x)
        skips = []
        for block in self.down:
            h = block(h, emb)
            skips.append(h)
        h = self.mid(h, emb)
        for block in self.up:
            h = block(torch.cat([h, skips.pop()], dim=-1), emb)
        return self.out(h)


class UNet1D(nn.Module):
    """eps_theta(x_k, k, y) for x as a 1-channel sequence: the authors' 1-D U-Net."""

    def __init__(self, n: int, k_dim: int, settings: NetworkSettings) -> None:
        super().__init__()
        dim = settings.unet_dim
        dims = [dim, *(dim * m for m in settings.unet_mults)]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        self.n = n
        self.multiple = 2 ** (len(pairs) - 1)
        self.conditioning = Conditioning(k_dim, settings)
        emb, g = self.conditioning.dim, settings.groups
        self.inp = nn.Conv1d(1, dim, 7, padding=3)
        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                ResBlock(a, a, emb, g, True), ResBlock(a, a, emb, g, True),
                nn.Conv1d(a, b, 3, padding=1) if last else nn.Conv1d(a, b, 4, 2, 1)]))
        self.mid = nn.ModuleList([ResBlock(dims[-1], dims[-1], emb, g, True),
                                  ResBlock(dims[-1], dims[-1], emb, g, True)])
        self.up = nn.ModuleList()
        for i, (a, b) in enumerate(reversed(pairs)):
            last = i == len(pairs) - 1
            self.up.append(nn.ModuleList([
                ResBlock(b + a, b, emb, g, True), ResBlock(b + a, b, emb, g, True),
                nn.Conv1d(b, a, 3, padding=1) if last else
                nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"),
                              nn.Conv1d(b, a, 3, padding=1))]))
        self.final = ResBlock(2 * dim, dim, emb, g, True)
        self.out = nn.Conv1d(dim, 1, 1)

    def forward(self, x: torch.Tensor, k: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        emb = self.conditioning(k, y)
        length = -(-self.n // self.multiple) * self.multiple
        h = self.inp(nn.functional.pad(x, (0, length - self.n))[:, None, :])
        first = h
        skips = []
        for block1, block2, downsample in self.down:
            h = block1(h, emb)
            skips.append(h)
            h = block2(h, emb)
            skips.append(h)
            h = downsample(h)
        for block in self.mid:
            h = block(h, emb)
        for block1, block2, upsample in self.up:
            h = block1(torch.cat([h, skips.pop()], dim=1), emb)
            h = block2(torch.cat([h, skips.pop()], dim=1), emb)
            h = upsample(h)
        h = self.final(torch.cat([h, first], dim=1), emb)
        return self.out(h)[:, 0, : self.n]


def build_network(settings: NetworkSettings, n: int, k_dim: int) -> nn.Module:
    """The network ``settings.kind`` for x in R^n and y in R^k."""
    if settings.kind == "mlp":
        return MLPUNet(n, k_dim, settings)
    return UNet1D(n, k_dim, settings)


def parameter_count(network: nn.Module) -> int:
    return sum(p.numel() for p in network.parameters())
