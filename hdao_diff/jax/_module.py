"""`HDAO`: the equinox module around `hdao` (unbatched; batch with `jax.vmap`)."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .. import _module_config
from .._errors import ParameterError
from .._reparam import from_unconstrained
from . import _inputs, _ops
from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao


class HDAO(_module_config.ModuleBase, eqx.Module):
    """The equinox counterpart of `hdao_diff.torch.HDAO`: the same constructor, options and
    storage, unbatched. The learnable parameters are the module's only array leaves (`u`, stored
    unconstrained), so `eqx.filter_grad` / optax see exactly them; everything else is static.

    __call__(depth, normals=None, mask=None, color=None, pixels=None): depth (H, W) or MSAA
    samples (S, H, W), S in 1, 2, 4, 8; normals (3, H, W); mask (H, W) bool; color (C, H, W).
    Returns AO (H, W), or color * AO (C, H, W); with `pixels` ((N,) int32/int64 flat indices,
    see `hdao_diff.jax.hdao`) AO (N,) at those pixels, or color * AO there (C, N). The
    constructor's `blur` exists for the same signature but must be None: the blur is kornia's
    (torch-only) joint bilateral filter.
    """

    u: dict[str, Array]
    fixed: dict[str, float] = eqx.field(static=True)
    learnable: tuple[str, ...] = eqx.field(static=True)
    quality: int = eqx.field(static=True)
    kernel_scale: tuple[float, float] | None = eqx.field(static=True)
    #: None: kernel_scale applies at every size; (W, H): it was chosen at that size.
    kernel_scale_resolution: tuple[int, int] | None = eqx.field(static=True)
    depth_kind: str = eqx.field(static=True)
    near: float | None = eqx.field(static=True)
    far: float | None = eqx.field(static=True)
    msaa_resolve: str = eqx.field(static=True)
    temperature: float | None = eqx.field(static=True)

    _backend = _module_config.Backend(_inputs, linearize_depth, resolve_msaa, hdao, (), False)

    def _store(self, st: _module_config.Setup, blur) -> None:
        if blur is not None and blur is not False:
            raise ParameterError(
                "blur: not available in the equinox module (the blur is kornia's joint "
                "bilateral filter, torch-only); apply a blur to the AO yourself"
            )
        for k, v in st.options.items():
            setattr(self, k, v)
        self.u = {n: jnp.asarray(v, dtype=float) for n, v in st.u.items()}
        self.fixed = st.fixed

    __init__ = _module_config.constructor(_store)

    def values(self) -> dict[str, Any]:
        """The five current parameter values, differentiable w.r.t. `u`."""
        return from_unconstrained(self.u, jnp, self.fixed)

    def __call__(
        self,
        depth: Float[ArrayLike, "H W"] | Float[ArrayLike, "S H W"],
        normals: Float[ArrayLike, "3 H W"] | None = None,
        mask: Bool[ArrayLike, "H W"] | None = None,
        color: Float[ArrayLike, "C H W"] | None = None,
        pixels: Int[ArrayLike, " N"] | None = None,
    ) -> Float[Array, "H W"] | Float[Array, "C H W"] | Float[Array, "..."]:
        _, _, ao = self._ao(depth, normals, mask, color, pixels)
        if color is None:
            return ao
        color = jnp.asarray(color)
        if pixels is not None:
            color = _ops.at_pixels(color, jnp.asarray(pixels))
        return color * ao.astype(color.dtype)[None]
