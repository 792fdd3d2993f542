"""Depth encodings and MSAA resolve for unbatched JAX arrays."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .. import _depth
from .._checks import image_size
from .._params import MSAA_MODES, check_choice
from . import _ops


def linearize_depth(depth: Float[ArrayLike, "..."], near: float, far: float, kind: str
                    ) -> Float[Array, "..."]:
    """Camera-space Z from a depth buffer (see `hdao_diff.torch.linearize_depth`)."""
    d = _ops.float_input("depth", depth)
    if not _ops.is_traced(d):
        _depth.check_depth_values(kind, jnp.isnan(d).any(), d.min(), d.max(), near, far)
    return _depth.linearize(_ops, d, near, far, kind)


def resolve_msaa(z_samples: Float[ArrayLike, "S H W"], mode: str = "min") -> Float[Array, "H W"]:
    """One camera Z per pixel from (S, H, W) samples: min (nearest), max (farthest), sample0."""
    check_choice("mode", mode, MSAA_MODES)
    if not hasattr(z_samples, "shape"):
        raise _ops.ShapeError(f"z_samples: expected an array, got {type(z_samples).__name__}")
    image_size("z_samples", tuple(z_samples.shape), ("S",), 0)
    z = _ops.float_input("z_samples", z_samples)
    if mode == "min":
        return z.min(axis=0)
    if mode == "max":
        return z.max(axis=0)
    return z[0]
