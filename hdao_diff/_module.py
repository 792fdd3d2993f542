"""Framework-free parts of the `HDAO` modules (torch and equinox): option checks, the storage of
learnable parameters, blur options and the conversion to and from `params.json`.

Learnable storage: each learnable parameter is stored as an unconstrained real `u` so that no
optimiser step can make it invalid, with the maps of `_params.to_unconstrained`:

    accept_radius = exp(u)                  (reject_radius learnable too)
    reject_radius = accept_radius + exp(u)  (accept learnable or fixed: reject > accept always)
    intensity = exp(u), normal_scale = exp(u), accept_angle = tanh(u)

The core map couples reject to accept. When accept is learnable but reject is fixed, the coupled
map cannot hold (reject has no `u`), so accept is stored as `accept = reject * sigmoid(u)`,
which keeps 0 < accept < reject. Fixed parameters are stored as their plain values and only need
to pass the operator's own checks (accept 0 or intensity 0 are allowed there).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._errors import ParameterError
from ._params import (
    DEPTH_KINDS,
    MSAA_MODES,
    PARAM_NAMES,
    check_choice,
    check_near_far,
    check_param_value,
    check_temperature,
)
from ._params_file import check_pair, load_params, rescale_kernel_scale
from ._pattern import REFERENCE_SIZE, check_kernel_scale, check_quality

DEFAULT_LEARNABLE: tuple[str, ...] = ("reject_radius", "accept_radius", "intensity")
#: Keys `from_params` takes from the file; passing them as config too is ambiguous.
FILE_KEYS: tuple[str, ...] = (*PARAM_NAMES, "quality", "kernel_scale")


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


def check_values(values: Mapping[str, Any], learnable: tuple[str, ...]) -> dict[str, float]:
    """Validate the five values; learnable ones must also lie inside their storage map's range."""
    v = {n: check_param_value(n, values[n]) for n in PARAM_NAMES}
    acc, rej = v["accept_radius"], v["reject_radius"]
    if "accept_radius" in learnable and not 0 < acc < rej:
        raise ParameterError(
            f"accept_radius: a learnable accept radius needs 0 < accept < reject, got "
            f"accept={acc}, reject={rej}"
        )
    if "reject_radius" in learnable and not rej > acc:
        raise ParameterError(
            f"reject_radius: a learnable reject radius needs reject > accept, got "
            f"reject={rej}, accept={acc}"
        )
    for n in ("intensity", "normal_scale"):
        if n in learnable and not v[n] > 0:
            raise ParameterError(f"{n}: a learnable {n} needs a value > 0, got {v[n]}")
    if "accept_angle" in learnable and not -1 < v["accept_angle"] < 1:
        raise ParameterError(
            f"accept_angle: a learnable accept angle needs a value in (-1, 1), got "
            f"{v['accept_angle']}"
        )
    return v


def encode(values: Mapping[str, float], learnable: tuple[str, ...]) -> dict[str, float]:
    """Unconstrained storage of the learnable parameters (values already checked)."""
    acc, rej = values["accept_radius"], values["reject_radius"]
    u: dict[str, float] = {}
    for n in learnable:
        if n == "accept_radius":
            if "reject_radius" in learnable:
                u[n] = math.log(acc)
            else:
                p = acc / rej
                u[n] = math.log(p) - math.log1p(-p)  # logit
        elif n == "reject_radius":
            u[n] = math.log(rej - acc)
        elif n == "accept_angle":
            u[n] = math.atanh(values[n])
        else:
            u[n] = math.log(values[n])
    return u


def decode(raw: Mapping[str, Any], fixed: Mapping[str, Any], xp: Any) -> dict[str, Any]:
    """All five current values from the learnable `raw` (unconstrained) and the `fixed` values,
    differentiable in `xp` (torch or jax.numpy); inverse of `encode`."""
    out: dict[str, Any] = {}
    if "accept_radius" in raw:
        if "reject_radius" in raw:
            out["accept_radius"] = xp.exp(raw["accept_radius"])
        else:
            sig = 0.5 + 0.5 * xp.tanh(0.5 * raw["accept_radius"])  # sigmoid, no overflow
            out["accept_radius"] = fixed["reject_radius"] * sig
    else:
        out["accept_radius"] = fixed["accept_radius"]
    if "reject_radius" in raw:
        out["reject_radius"] = out["accept_radius"] + xp.exp(raw["reject_radius"])
    else:
        out["reject_radius"] = fixed["reject_radius"]
    for n in ("intensity", "normal_scale"):
        out[n] = xp.exp(raw[n]) if n in raw else fixed[n]
    out["accept_angle"] = xp.tanh(raw["accept_angle"]) if "accept_angle" in raw else fixed[
        "accept_angle"
    ]
    return {n: out[n] for n in PARAM_NAMES}


@dataclass(frozen=True)
class Config:
    """The module options that are not parameters, checked once at construction."""

    quality: int
    kernel_scale: tuple[float, float] | None
    depth_kind: str
    near: float | None
    far: float | None
    msaa_resolve: str
    temperature: float | None


def check_config(quality, kernel_scale, depth_kind, near, far, msaa_resolve, temperature
                 ) -> Config:
    ks = None if kernel_scale is None else check_kernel_scale(kernel_scale, 1, 1)
    depth_kind = check_choice("depth_kind", depth_kind, DEPTH_KINDS)
    if depth_kind != "linear":
        if near is None or far is None:
            raise ParameterError(f"near, far: depth_kind={depth_kind!r} needs both planes")
        near, far = check_near_far(near, far)
    else:
        near = far = None  # linear Z needs no planes; the options are ignored
    return Config(
        quality=check_quality(quality),
        kernel_scale=ks,
        depth_kind=depth_kind,
        near=near,
        far=far,
        msaa_resolve=check_choice("msaa_resolve", msaa_resolve, MSAA_MODES),
        temperature=check_temperature(temperature),
    )


def check_resolution(resolution: object) -> tuple[int, int] | None:
    if resolution is None:
        return None
    w, h = check_pair("resolution", resolution, int)
    return (w, h)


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


def as_written(x: object, dtype_name: str) -> float:
    """A stored value as the shortest decimal that reads back to the same float32 (0.07, not
    0.0699999928...); float64 values are written in full."""
    if dtype_name == "float64":
        return float(x)  # type: ignore[arg-type]
    return float(str(np.float32(x)))


def to_params(
    values: Mapping[str, float],
    quality: int,
    kernel_scale: tuple[float, float] | None,
    resolution: tuple[int, int] | None,
    at: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """The `params.json` dict (required keys plus normal_scale and accept_angle, which the modules
    always hold), with the kernel scale stated at `at` (default: the stored resolution)."""
    at = check_resolution(at)
    if kernel_scale is None:
        # The shader's default is (W/1024, H/768) at every size: exactly [1, 1] at 1024x768.
        ks, res = (1.0, 1.0), REFERENCE_SIZE
    elif resolution is None:
        if at is None:
            raise ParameterError(
                f"resolution: kernel_scale {kernel_scale} applies at every input size; pass "
                "resolution=(W, H) to state the size it was chosen for"
            )
        ks, res = kernel_scale, at
    else:
        ks, res = kernel_scale, resolution
    if at is not None and tuple(at) != tuple(res):
        ks, res = rescale_kernel_scale(ks, res, at), at
    out: dict[str, Any] = {n: float(values[n]) for n in PARAM_NAMES[:3]}
    out["quality"] = int(quality)
    out["kernel_scale"] = [float(ks[0]), float(ks[1])]
    out["resolution"] = [int(res[0]), int(res[1])]
    for n in PARAM_NAMES[3:]:
        out[n] = float(values[n])
    return out


def from_params(source, config: Mapping[str, Any]) -> tuple[dict[str, Any], tuple[int, int]]:
    """Constructor keyword arguments from a params file plus `config`, and the fitted resolution.

    Parameters missing from the file (normal_scale, accept_angle when not fitted) keep the
    constructor's defaults.
    """
    clash = [k for k in config if k in FILE_KEYS]
    if clash:
        raise ParameterError(
            f"{', '.join(clash)}: given by the params file; edit the file or construct HDAO "
            "directly to override"
        )
    p = load_params(source)
    kwargs = {n: p[n] for n in PARAM_NAMES if n in p}
    kwargs["quality"] = p["quality"]
    kwargs["kernel_scale"] = tuple(p["kernel_scale"])
    kwargs.update(config)
    return kwargs, tuple(p["resolution"])  # type: ignore[return-value]


@dataclass(frozen=True)
class Blur:
    """Depth-aware blur of the AO: kornia's joint bilateral filter guided by camera Z.

    kernel_size: odd window size in pixels. sigma_color: camera-Z difference scale of the range
    weight; None uses the current reject radius (a depth step larger than it is another surface,
    the same scale the valley test uses), detached so the blur does not train the radius.
    sigma_space: spatial sigma in pixels; None is kernel_size / 4. border_type: kornia's padding;
    "replicate" is HDAO's clamp-to-edge.
    """

    kernel_size: int = 5
    sigma_color: float | None = None
    sigma_space: float | None = None
    border_type: str = "replicate"

    def __post_init__(self) -> None:
        k = self.kernel_size
        if isinstance(k, bool) or not isinstance(k, int) or k < 1 or k % 2 == 0:
            raise ParameterError(f"blur.kernel_size: expected an odd int >= 1, got {k!r}")
        for name in ("sigma_color", "sigma_space"):
            s = getattr(self, name)
            if s is not None:
                ok = isinstance(s, (int, float)) and not isinstance(s, bool)
                if not ok or not (math.isfinite(s) and s > 0):
                    raise ParameterError(f"blur.{name}: expected None or a float > 0, got {s!r}")
        check_choice("blur.border_type", self.border_type,
                     ("constant", "reflect", "replicate", "circular"))

    @property
    def space(self) -> float:
        return self.kernel_size / 4.0 if self.sigma_space is None else float(self.sigma_space)


def check_blur(blur: object) -> Blur | None:
    """None / False: off. True: the defaults. An int: the kernel size. A mapping: Blur's fields."""
    if blur is None or blur is False:
        return None
    if blur is True:
        return Blur()
    if isinstance(blur, Blur):
        return blur
    if isinstance(blur, int):
        return Blur(kernel_size=blur)
    if isinstance(blur, Mapping):
        unknown = sorted(set(blur) - {"kernel_size", "sigma_color", "sigma_space", "border_type"})
        if unknown:
            raise ParameterError(
                f"blur: unknown option(s) {unknown}; expected kernel_size, sigma_color, "
                "sigma_space, border_type"
            )
        return Blur(**blur)
    raise ParameterError(
        f"blur: expected None, True, an odd kernel size or a dict of options, got {blur!r}"
    )
