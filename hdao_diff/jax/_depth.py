"""Depth encodings and MSAA resolve for unbatched JAX arrays."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .. import _depth
from .._checks import image_size
from .._errors import ShapeError
from .._params import MSAA_MODES, check_choice
from . import _inputs, _ops


def linearize_depth(depth: Float[ArrayLike, "..."], near: float, far: float, kind: str
                    ) -> Float[Array, "..."]:
    """Camera-space Z from a depth buffer (see `hdao_diff.torch.linearize_depth`)."""
    d = _inputs.float_input("depth", depth)
    _depth.check_not_empty(tuple(d.shape))
    has_nan = jnp.isnan(d).any()
    if not (_inputs.is_traced(has_nan) or _inputs.is_traced(d)):
        _depth.check_depth_values(kind, has_nan, d.min(), d.max(), near, far)
    else:  # under jit: the same checks as run-time errors (eqx.error_if)
        _depth.check_depth_values(kind, False, 1.0, 1.0, near, far)  # kind, near, far only
        d = eqx.error_if(d, has_nan, "depth: expected no NaN values")
        d = eqx.error_if(d, _depth.out_of_range(kind, d).any(),
                         f"depth: {kind} depth out of range (see linearize_depth)")
    return _depth.linearize(_ops, d, near, far, kind)


def resolve_msaa(z_samples: Float[ArrayLike, "S H W"], mode: str = "min") -> Float[Array, "H W"]:
    """One camera Z per pixel from (S, H, W) samples: min (nearest), max (farthest), sample0."""
    check_choice("mode", mode, MSAA_MODES)
    if not hasattr(z_samples, "shape"):
        raise ShapeError(f"z_samples: expected an array, got {type(z_samples).__name__}")
    image_size("z_samples", tuple(z_samples.shape), ("S",), 0)
    if z_samples.shape[0] < 1:
        raise ShapeError(f"z_samples: expected S >= 1 samples, got shape {z_samples.shape}")
    z = _inputs.no_nan("z_samples", _inputs.float_input("z_samples", z_samples))
    if mode == "sample0":
        return z[0]
    # pairwise, spelt out: XLA:CPU reduces a major axis far slower (see _kernel._csum)
    pick = jnp.minimum if mode == "min" else jnp.maximum
    out = z[0]
    for k in range(1, z.shape[0]):
        out = pick(out, z[k])
    return out
