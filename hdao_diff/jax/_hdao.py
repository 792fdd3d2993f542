"""`hdao`: the HDAO pass on one unbatched (H, W) JAX image; batch with `jax.vmap`."""

from __future__ import annotations

from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .. import _frontend
from .._errors import ParameterError
from .._params import DEFAULTS
from . import _compiled, _inputs, _ops, _run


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
    pixels: Int[ArrayLike, " N"] | None = None,
    runtime_checks: bool = True,
) -> Float[Array, "H W"] | Float[Array, " N"]:
    """HDAO ambient occlusion of one (H, W) camera-Z image; see `hdao_diff.torch.hdao` for the
    meaning of every argument (the same, unbatched: normals (3, H, W), mask (H, W)).
    `pixels`: (N,) int32 or int64 flat indices `row * W + col`, sorted and unique; the result
    is then (N,), the AO at those pixels.

    NaN checks, parameter range checks and `pixels`' value checks are Python errors on
    concrete arrays and `eqx.error_if` run-time errors under `jit`. Unlike torch, `temperature`
    may also be a traced scalar, so a temperature schedule (the fit's continuation) reuses one
    compiled function.

    `runtime_checks=False` drops the run-time checks of traced values (concrete ones are still
    checked now), for a caller that guarantees them: a solver over an always-valid
    parametrisation. A traced value out of its range then gives unspecified results (NaN on
    the native kernel). A run-time check is a host callback, and JAX's persistent compilation
    cache never stores a function holding one: without them a jitted caller's compile is kept
    between processes.
    """
    if not isinstance(runtime_checks, bool):
        raise ParameterError(f"runtime_checks: expected True or False, got {runtime_checks!r}")
    with _inputs.runtime_checks(runtime_checks):
        a = _frontend.prepare(_inputs, (), False, z, reject_radius, accept_radius, intensity,
                              quality, kernel_scale, normals, normal_scale, accept_angle, mask,
                              temperature, pixels)
    return _run.run_kernel(kernel, _ops, *a.args, gather_loop=_compiled.gather_loop,
                           **a.kwargs)
