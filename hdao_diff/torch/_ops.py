"""torch for the shared code: the array primitives `hdao_diff._kernel` is written over (the
input conversions and checks are `_inputs`)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

xp = torch


def pad(x: torch.Tensor, p: int) -> torch.Tensor:
    """Clamp-to-edge padding of the last two dims (replicate accepts any pad size)."""
    if p == 0:
        return x
    lead = x.shape[:-2]
    y = F.pad(x.reshape(-1, 1, *x.shape[-2:]), (p, p, p, p), mode="replicate")
    return y.reshape(*lead, *y.shape[-2:])


def window(x_pad: torch.Tensor, p: int, dx: int, dy: int, h: int, w: int) -> torch.Tensor:
    return x_pad[..., p + dy : p + dy + h, p + dx : p + dx + w]


sigmoid = torch.sigmoid
where = torch.where
isfinite = torch.isfinite
abs = torch.abs  # noqa: A001
sqrt = torch.sqrt
exp = torch.exp


def tiny(x) -> float:
    return torch.finfo(x.dtype).tiny


def clip(x, lo, hi):
    return torch.clamp(x, lo, hi)


def maximum(a, b):
    return torch.maximum(a, b) if isinstance(b, torch.Tensor) else torch.clamp(a, min=b)


def as_float(b: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return b.to(like.dtype)


def at_pixels(ao: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """AO (B, H, W) at flat pixel indices p (N,): (B, N); its gradient reaches every texel the
    selected pixels read through the kernel's own VJP."""
    return ao.flatten(-2).index_select(-1, p.to(ao.device))
