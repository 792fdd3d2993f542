"""Depth encodings and MSAA resolve for torch tensors."""

from __future__ import annotations

import torch

from .. import _depth
from .._checks import image_size
from .._errors import ShapeError
from .._params import MSAA_MODES, check_choice
from . import _inputs, _ops


def linearize_depth(depth: torch.Tensor, near: float, far: float, kind: str) -> torch.Tensor:
    """Camera-space Z from a depth buffer; the far-plane clear value becomes +inf (sky).

    kind: one of `hdao_diff.DEPTH_KINDS`, the encodings `hdao_diff._depth.linearize` decodes:
    "linear" (the buffer holds camera Z already), or window depth between the `near` and `far`
    planes ("hardware": 0 at near, 1 at far; "reversed": 1 at near, 0 at far). Any shape;
    float64 stays float64, other floats give float32.
    """
    d = _inputs.float_input("depth", depth)
    _depth.check_not_empty(tuple(d.shape))
    if _inputs.eager():
        dd = d.detach()
        _depth.check_depth_values(kind, dd.isnan().any(), dd.min(), dd.max(), near, far)
    return _depth.linearize(_ops, d, near, far, kind)


def resolve_msaa(z_samples: torch.Tensor, mode: str = "min") -> torch.Tensor:
    """One camera Z per pixel from (B, S, H, W) samples: min (nearest), max (farthest), sample0."""
    check_choice("mode", mode, MSAA_MODES)
    if not isinstance(z_samples, torch.Tensor):
        raise ShapeError(f"z_samples: expected a torch.Tensor, got {type(z_samples)}")
    image_size("z_samples", tuple(z_samples.shape), ("B", "S"), 0)
    if z_samples.shape[1] < 1:
        raise ShapeError(
            f"z_samples: expected S >= 1 samples at dim 1, got shape {tuple(z_samples.shape)}"
        )
    z = _inputs.float_input("z_samples", z_samples)
    _inputs.no_nan("z_samples", z)
    if mode == "min":
        return z.amin(dim=1, keepdim=True)
    if mode == "max":
        return z.amax(dim=1, keepdim=True)
    return z[:, :1]
