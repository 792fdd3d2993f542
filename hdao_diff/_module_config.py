"""The `HDAO` modules' framework-free half, shared by torch's and equinox's: construction (option
checks, the learnable parameters' storage), the forward pass up to the AO, and params.json.

A backend's module subclasses `ModuleBase` and supplies a `Backend` (its array checks, depth
functions and operator, and its leading batch dims: ("B",) for torch, () for JAX) and
`values()`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from ._checks import check_array, check_float, image_size, same_size
from ._errors import ParameterError, ShapeError
from ._params import (
    DEFAULTS,
    DEPTH_KINDS,
    MSAA_MODES,
    PARAM_NAMES,
    check_choice,
    check_near_far,
    check_temperature,
)
from ._params_file import as_written, module_kwargs, rescale_kernel_scale, save_params, to_params
from ._pattern import MSAA_POSITIONS, check_kernel_scale, check_quality
from ._reparam import check_learnable_values, to_unconstrained

DEFAULT_LEARNABLE: tuple[str, ...] = ("reject_radius", "accept_radius", "intensity")


def check_learnable(learnable: str | Iterable[str] | None) -> tuple[str, ...]:
    """Names of the learnable parameters in PARAM_NAMES order; a single str is one name."""
    if learnable is None:
        return ()
    names = (learnable,) if isinstance(learnable, str) else tuple(learnable)
    unknown = [n for n in names if n not in PARAM_NAMES]
    if unknown:
        raise ParameterError(
            f"learnable: unknown parameter name(s) {unknown}; expected some of "
            f"{', '.join(PARAM_NAMES)}"
        )
    return tuple(n for n in PARAM_NAMES if n in names)


@dataclass(frozen=True)
class Setup:
    """A module's checked construction: its options, and its parameters as stored (`u` for the
    learnable ones, unconstrained; `fixed` values for the others)."""

    options: dict[str, Any]
    u: dict[str, float]
    fixed: dict[str, float]


def setup(values: tuple[float, ...], quality, kernel_scale, depth_kind, near, far, msaa_resolve,
          temperature, learnable, resolution=None) -> Setup:
    """Check a module's constructor arguments (`values`: the five parameters, PARAM_NAMES order)."""
    learnable = check_learnable(learnable)
    v = check_learnable_values(dict(zip(PARAM_NAMES, values, strict=True)), learnable)
    ks = None if kernel_scale is None else check_kernel_scale(kernel_scale, 1, 1)
    depth_kind = check_choice("depth_kind", depth_kind, DEPTH_KINDS)
    if depth_kind != "linear":
        if near is None or far is None:
            raise ParameterError(f"near, far: depth_kind={depth_kind!r} needs both planes")
        near, far = check_near_far(near, far)
    else:
        near = far = None  # linear Z needs no planes; the options are ignored
    options = dict(
        learnable=learnable,
        quality=check_quality(quality),
        kernel_scale=ks,
        #: None: kernel_scale applies at every size; (W, H): it was chosen at that size.
        kernel_scale_resolution=resolution,
        depth_kind=depth_kind,
        near=near,
        far=far,
        msaa_resolve=check_choice("msaa_resolve", msaa_resolve, MSAA_MODES),
        temperature=check_temperature(temperature),
    )
    return Setup(options, to_unconstrained(v, learnable),
                 {n: v[n] for n in PARAM_NAMES if n not in learnable})


def constructor(store: Callable[[Any, Setup, Any], None]) -> Callable[..., None]:
    """The modules' one `__init__` (the same signature for both): it checks the arguments
    (`setup`), then `store(self, setup, blur)` keeps them the backend's way.
    `_kernel_scale_resolution` is `from_params`' (the size a params file's scale was fitted at):
    set at construction, since an equinox module is frozen after it."""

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
        learnable: str | Iterable[str] | None = DEFAULT_LEARNABLE,
        blur: bool | int | Mapping[str, Any] | None = None,
        _kernel_scale_resolution: tuple[int, int] | None = None,
    ) -> None:
        st = setup((reject_radius, accept_radius, intensity, normal_scale, accept_angle),
                   quality, kernel_scale, depth_kind, near, far, msaa_resolve, temperature,
                   learnable, _kernel_scale_resolution)
        store(self, st, blur)

    return __init__


def kernel_scale_at(
    kernel_scale: tuple[float, float] | None,
    resolution: tuple[int, int] | None,
    width: int,
    height: int,
) -> tuple[float, float] | None:
    """The scale for an input of (width, height): None (the shader's default), the fixed scale,
    or the scale chosen at `resolution` rescaled to this size."""
    if kernel_scale is None or resolution is None:
        return kernel_scale
    if tuple(resolution) == (width, height):
        return kernel_scale
    return rescale_kernel_scale(kernel_scale, resolution, (width, height))


@dataclass(frozen=True)
class Backend:
    """What the shared forward needs of a backend. `lead`: the leading batch dims of its arrays.
    `channel`: its operator takes Z with a channel axis (torch's (B, 1, H, W)), so depth always
    has a sample axis; without one (JAX's (H, W)) the sample axis is optional."""

    ops: Any  # the backend's `_inputs`: is_array, ARRAY, kind, to_host
    linearize_depth: Callable
    resolve_msaa: Callable
    hdao: Callable
    lead: tuple[str, ...]
    channel: bool


def _check_depth_and_color(be: Backend, depth, color) -> None:
    check_array("depth", depth, be.ops)
    shape, k = tuple(depth.shape), len(be.lead)
    if be.channel or len(shape) != k + 2:
        image_size("depth", shape, (*be.lead, "S"), 0)
        if shape[k] not in MSAA_POSITIONS:
            dims = ", ".join((*be.lead, "S", "H", "W"))
            raise ShapeError(
                f"depth: expected 1 sample or MSAA samples S in 2, 4, 8 at dim {k} ({dims}), "
                f"got {shape}"
            )
    if color is not None:
        check_array("color", color, be.ops)
        image_size("color", tuple(color.shape), (*be.lead, "C"), 0)
        same_size("color", (*color.shape[:k], *color.shape[-2:]), "depth",
                  (*shape[:k], *shape[-2:]))
        check_float("color", be.ops.kind(color), color.dtype)


class ModuleBase:
    """Properties and methods the torch and equinox `HDAO` share (see `hdao_diff.torch.HDAO`).

    A subclass sets `_backend` and defines `values()` (the five current values)."""

    _backend: Backend

    reject_radius = property(lambda self: self.values()["reject_radius"],
                             doc="Current reject_radius.")
    accept_radius = property(lambda self: self.values()["accept_radius"],
                             doc="Current accept_radius.")
    intensity = property(lambda self: self.values()["intensity"], doc="Current intensity.")
    normal_scale = property(lambda self: self.values()["normal_scale"],
                            doc="Current normal_scale.")
    accept_angle = property(lambda self: self.values()["accept_angle"],
                            doc="Current accept_angle.")

    def _ao(self, depth, normals, mask, color, pixels=None):
        """The forward up to the AO: input checks, linearisation, MSAA resolve, the operator
        (at `pixels` only when given, see `hdao`). Returns (camera Z, the current values,
        AO)."""
        be = self._backend
        _check_depth_and_color(be, depth, color)
        # Linearise before resolving, so "min" is the nearest sample in every encoding.
        z = be.linearize_depth(depth, self.near, self.far, self.depth_kind)
        if z.ndim == len(be.lead) + 3 and not (be.channel and z.shape[len(be.lead)] == 1):
            z = be.resolve_msaa(z, self.msaa_resolve)
        h, w = z.shape[-2:]
        v = self.values()
        ao = be.hdao(
            z,
            v["reject_radius"],
            v["accept_radius"],
            v["intensity"],
            quality=self.quality,
            kernel_scale=kernel_scale_at(self.kernel_scale, self.kernel_scale_resolution, w, h),
            normals=normals,
            normal_scale=v["normal_scale"],
            accept_angle=v["accept_angle"],
            mask=mask,
            temperature=self.temperature,
            pixels=pixels,
        )
        return z, v, ao

    @classmethod
    def from_params(cls, source: str | os.PathLike | Mapping[str, Any], **config: Any):
        """A module from `hdao-fit`'s params.json (a path or a dict); `config` takes the keyword
        options except quality and kernel_scale (they come from the file). The fitted kernel
        scale is rescaled per axis whenever the input size differs from the file's resolution."""
        kwargs, resolution = module_kwargs(source, config)
        return cls(**kwargs, _kernel_scale_resolution=resolution)

    def to_params(self, resolution: tuple[int, int] | None = None) -> dict[str, Any]:
        """The params.json dict of the current values (all five parameters, quality, kernel
        scale and the resolution it applies at; `resolution` restates the scale at that size).
        Needs concrete (not traced) values."""
        values = {n: as_written(*self._backend.ops.to_host(x)) for n, x in self.values().items()}
        return to_params(values, self.quality, self.kernel_scale, self.kernel_scale_resolution,
                         resolution)

    def save_params(self, path: str | os.PathLike, resolution: tuple[int, int] | None = None
                    ) -> None:
        """Write `to_params(resolution)` to `path` atomically."""
        save_params(path, self.to_params(resolution))
