"""`HDAO`: the equinox module around `hdao` (unbatched; batch with `jax.vmap`)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from .. import _module, _params_file
from .._checks import check_float, image_size, same_size
from .._errors import ParameterError, ShapeError
from .._params import DEFAULTS, PARAM_NAMES
from .._pattern import MSAA_POSITIONS
from . import _ops
from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao


def _value(name: str) -> property:
    return property(lambda self: self.values()[name], doc=f"Current {name} (0-d array).")


class HDAO(eqx.Module):
    """The equinox counterpart of `hdao_diff.torch.HDAO`: the same constructor, options and
    storage, unbatched. The learnable parameters are the module's only array leaves (`u`, stored
    unconstrained), so `eqx.filter_grad` / optax see exactly them; everything else is static.

    __call__(depth, normals=None, mask=None, color=None): depth (H, W) or MSAA samples (S, H, W),
    S in 1, 2, 4, 8; normals (3, H, W); mask (H, W) bool; color (C, H, W). Returns AO (H, W), or
    color * AO (C, H, W). `blur` exists for the same signature but must be None: the blur is
    kornia's (torch-only) joint bilateral filter.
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
    blur: None = eqx.field(static=True)

    reject_radius = _value("reject_radius")
    accept_radius = _value("accept_radius")
    intensity = _value("intensity")
    normal_scale = _value("normal_scale")
    accept_angle = _value("accept_angle")

    def __init__(
        self,
        reject_radius: float = DEFAULTS["reject_radius"],
        accept_radius: float = DEFAULTS["accept_radius"],
        intensity: float = DEFAULTS["intensity"],
        normal_scale: float = DEFAULTS["normal_scale"],
        accept_angle: float = DEFAULTS["accept_angle"],
        *,
        quality: int = 4,
        kernel_scale: tuple[float, float] | None = None,
        depth_kind: str = "linear",
        near: float | None = None,
        far: float | None = None,
        msaa_resolve: str = "min",
        temperature: float | None = None,
        learnable: str | Iterable[str] | None = _module.DEFAULT_LEARNABLE,
        blur: None = None,
    ) -> None:
        if _module.check_blur(blur) is not None:
            raise ParameterError(
                "blur: not available in the equinox module (the blur is kornia's joint "
                "bilateral filter, torch-only); apply a blur to the AO yourself"
            )
        self.learnable = _module.check_learnable(learnable)
        given = dict(zip(PARAM_NAMES, (reject_radius, accept_radius, intensity, normal_scale,
                                       accept_angle), strict=True))
        values = _module.check_values(given, self.learnable)
        cfg = _module.check_config(quality, kernel_scale, depth_kind, near, far, msaa_resolve,
                                   temperature)
        self.u = {n: jnp.asarray(v, dtype=float)
                  for n, v in _module.encode(values, self.learnable).items()}
        self.fixed = {n: values[n] for n in PARAM_NAMES if n not in self.learnable}
        self.quality = cfg.quality
        self.kernel_scale = cfg.kernel_scale
        self.kernel_scale_resolution = None
        self.depth_kind, self.near, self.far = cfg.depth_kind, cfg.near, cfg.far
        self.msaa_resolve = cfg.msaa_resolve
        self.temperature = cfg.temperature
        self.blur = None

    def values(self) -> dict[str, Any]:
        """The five current parameter values, differentiable w.r.t. `u`."""
        return _module.decode(self.u, self.fixed, jnp)

    def __call__(
        self,
        depth: Float[ArrayLike, "H W"] | Float[ArrayLike, "S H W"],
        normals: Float[ArrayLike, "3 H W"] | None = None,
        mask: Bool[ArrayLike, "H W"] | None = None,
        color: Float[ArrayLike, "C H W"] | None = None,
    ) -> Float[Array, "H W"] | Float[Array, "C H W"]:
        if not hasattr(depth, "shape"):
            raise ShapeError(f"depth: expected an array, got {type(depth).__name__}")
        shape = tuple(depth.shape)
        if len(shape) != 2:
            image_size("depth", shape, ("S",), 0)
            if shape[0] not in MSAA_POSITIONS:
                raise ShapeError(
                    f"depth: expected (H, W) or MSAA samples (S, H, W) with S in 1, 2, 4, 8, "
                    f"got {shape}"
                )
        if color is not None:
            if not hasattr(color, "shape"):
                raise ShapeError(f"color: expected an array, got {type(color).__name__}")
            image_size("color", tuple(color.shape), ("C",), 0)
            same_size("color", tuple(color.shape[1:]), "depth", shape[-2:])
            check_float("color", _ops.kind(color), color.dtype)
        # Linearise before resolving, so "min" is the nearest sample in every encoding.
        z = linearize_depth(depth, self.near, self.far, self.depth_kind)
        if z.ndim == 3:
            z = resolve_msaa(z, self.msaa_resolve)
        h, w = z.shape
        v = self.values()
        ao = hdao(
            z,
            v["reject_radius"],
            v["accept_radius"],
            v["intensity"],
            quality=self.quality,
            kernel_scale=_module.kernel_scale_at(self.kernel_scale, self.kernel_scale_resolution,
                                                 w, h),
            normals=normals,
            normal_scale=v["normal_scale"],
            accept_angle=v["accept_angle"],
            mask=mask,
            temperature=self.temperature,
        )
        if color is None:
            return ao
        color = jnp.asarray(color)
        return color * ao.astype(color.dtype)[None]

    @classmethod
    def from_params(cls, source: str | os.PathLike | Mapping[str, Any], **config: Any) -> HDAO:
        """See `hdao_diff.torch.HDAO.from_params`."""
        kwargs, resolution = _module.from_params(source, config)
        module = cls(**kwargs)
        # The resolution is not a constructor option (the constructor matches torch's), and
        # equinox modules are frozen after __init__: set the one static field directly.
        object.__setattr__(module, "kernel_scale_resolution", resolution)
        return module

    def to_params(self, resolution: tuple[int, int] | None = None) -> dict[str, Any]:
        """See `hdao_diff.torch.HDAO.to_params` (needs concrete, not traced, values)."""
        values = {n: _module.as_written(float(v), str(jnp.asarray(v).dtype))
                  for n, v in self.values().items()}
        return _module.to_params(values, self.quality, self.kernel_scale,
                                 self.kernel_scale_resolution, resolution)

    def save_params(self, path: str | os.PathLike, resolution: tuple[int, int] | None = None
                    ) -> None:
        _params_file.save_params(path, self.to_params(resolution))
