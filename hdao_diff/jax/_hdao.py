"""`hdao`: the HDAO pass on one unbatched (H, W) JAX image; batch with `jax.vmap`."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from .._checks import check_bool, image_size, same_size
from .._params import DEFAULTS, check_temperature
from .._pattern import check_kernel_scale, recipe
from . import _gathers, _native, _ops


def hdao(
    z: Float[ArrayLike, "H W"],
    reject_radius: float | Float[ArrayLike, ""] = DEFAULTS["reject_radius"],
    accept_radius: float | Float[ArrayLike, ""] = DEFAULTS["accept_radius"],
    intensity: float | Float[ArrayLike, ""] = DEFAULTS["intensity"],
    quality: int = 4,
    kernel_scale: tuple[float, float] | None = None,
    normals: Float[ArrayLike, "3 H W"] | None = None,
    normal_scale: float | Float[ArrayLike, ""] = DEFAULTS["normal_scale"],
    accept_angle: float | Float[ArrayLike, ""] = DEFAULTS["accept_angle"],
    mask: Bool[ArrayLike, "H W"] | None = None,
    temperature: float | Float[ArrayLike, ""] | None = None,
    kernel: str | None = None,
) -> Float[Array, "H W"]:
    """HDAO ambient occlusion of one (H, W) camera-Z image; see `hdao_diff.torch.hdao` for the
    meaning of every argument (the same, unbatched: normals (3, H, W), mask (H, W)).

    NaN checks and parameter range checks are Python errors on concrete arrays and
    `eqx.error_if` run-time errors under `jit`. Unlike torch, `temperature` may also be a traced
    scalar, so a temperature schedule (the fit's continuation) reuses one compiled function.
    """
    if not hasattr(z, "shape"):
        raise _ops.ShapeError(f"z: expected a JAX or NumPy array, got {type(z).__name__}")
    image_size("z", tuple(z.shape), (), 0)
    z = _ops.float_input("z", z)
    z = _ops.no_nan("z", z)
    h, w = z.shape
    if _ops.is_traced(temperature):
        t = _ops.positive(jnp.asarray(temperature, dtype=z.dtype), "temperature")
    else:
        t = check_temperature(temperature)
    rec = recipe(quality, check_kernel_scale(kernel_scale, w, h))
    reject = _ops.scalar("reject_radius", reject_radius, z)
    accept = _ops.scalar("accept_radius", accept_radius, z)
    inten = _ops.scalar("intensity", intensity, z)
    n = ns = ang = None
    if normals is not None:
        if not hasattr(normals, "shape"):
            raise _ops.ShapeError(f"normals: expected an array, got {type(normals).__name__}")
        image_size("normals", tuple(normals.shape), (), 3)
        same_size("normals", tuple(normals.shape[1:]), "z", (h, w))
        n = _ops.float_input("normals", normals, z.dtype)
        n = _ops.no_nan("normals", n, finite=True)
        ns = _ops.scalar("normal_scale", normal_scale, z)
        ang = _ops.scalar("accept_angle", accept_angle, z)
    m = None
    if mask is not None:
        if not hasattr(mask, "shape"):
            raise _ops.ShapeError(f"mask: expected an array, got {type(mask).__name__}")
        image_size("mask", tuple(mask.shape), (), 0)
        same_size("mask", tuple(mask.shape), "z", (h, w))
        check_bool("mask", _ops.kind(mask), mask.dtype)
        m = jnp.asarray(mask)
    return _native.hdao_kernel(
        kernel,
        _ops,
        z,
        rec,
        reject,
        accept,
        inten,
        normals=n,
        normal_scale=ns,
        accept_angle=ang,
        mask=m,
        temperature=t,
        gather_loop=_gathers.gather_loop,
    )
