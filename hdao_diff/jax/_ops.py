"""JAX for the shared code: the array primitives `hdao_diff._kernel` is written over (the
input conversions and checks are `_inputs`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

xp = jnp


def pad(x, p: int):
    if p == 0:
        return x
    widths = [(0, 0)] * (x.ndim - 2) + [(p, p), (p, p)]
    return jnp.pad(x, widths, mode="edge")


def window(x_pad, p: int, dx, dy, h: int, w: int):
    if isinstance(dx, int) and isinstance(dy, int):
        return x_pad[..., p + dy : p + dy + h, p + dx : p + dx + w]
    # traced offsets (inside lax.scan): a dynamic slice of the last two dims
    lead = x_pad.ndim - 2
    starts = (0,) * lead + (p + dy, p + dx)
    return jax.lax.dynamic_slice(x_pad, starts, (*x_pad.shape[:lead], h, w))


sigmoid = jax.nn.sigmoid
where = jnp.where
isfinite = jnp.isfinite
abs = jnp.abs  # noqa: A001
sqrt = jnp.sqrt
maximum = jnp.maximum
exp = jnp.exp


def tiny(x) -> float:
    return float(jnp.finfo(x.dtype).tiny)


def clip(x, lo, hi):
    return jnp.clip(x, lo, hi)


def as_float(b, like):
    return b.astype(like.dtype)


def at_pixels(ao, p):
    """AO (..., H, W) at flat pixel indices p (N,): (..., N)."""
    return ao.reshape(*ao.shape[:-2], -1)[..., p]
