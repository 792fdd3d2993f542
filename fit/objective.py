"""The fitting objective: soft HDAO minus ray-traced AO over the pixels that count.

A `Target` is one view prepared for fitting. Which inputs the op gets follows the scene's
declared effects: depth always; normals, the MSAA resolve and the mask only where declared.
The loss compares AO linearly or after the sRGB transfer (`LOSSES`); the soft objective's
accept test is never sharper than the depth's own noise (`accept_temperature_floor`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import hdao_diff.jax as hdj
from hdao_diff import (
    ACCEPT_FLOOR,
    NORMAL_PARAMS,
    QUALITIES,
    Effects,
    ParameterError,
    from_unconstrained,
)

from ._options import LOSSES

#: Parameter order of the fit's unconstrained vector.
BASE_PARAMS = ("reject_radius", "accept_radius", "intensity")

#: The variance floor added to AO.var when weighting by inverse variance: without it, pixels
#: where every ray agreed (var 0) would get infinite weight.
VAR_FLOOR = 1e-4


#: The soft accept test's temperature is kept at or above this many depth-noise standard
#: deviations: a sharper test than the data's own noise would fit the noise.
NOISE_SIGMAS = 3.0
#: `depth_noise`'s quantile of |second difference| and that quantile of |N(0, 1)|.
NOISE_QUANTILE, NOISE_QUANTILE_Z = 0.25, 0.3186
#: The most depth noise can be, relative to the depth (float32 rounding is about 3e-8).
NOISE_CAP = 1e-5


def check_loss(loss: str) -> str:
    if loss not in LOSSES:
        raise ParameterError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    return loss


def srgb(x, xp: Any = jnp):
    """The sRGB transfer function (linear -> encoded) of values in [0, 1]."""
    lo = 12.92 * x
    hi = 1.055 * xp.maximum(x, 0.0031308) ** (1.0 / 2.4) - 0.055
    return xp.where(x <= 0.0031308, lo, hi)


def encode(x, loss: str, xp: Any = jnp):
    """AO as the loss compares it: one transfer per entry of LOSSES (a loss without one is an
    error here, not a silent linear comparison)."""
    if loss == "linear":
        return x
    if loss == "srgb":
        return srgb(x, xp)
    raise ParameterError(f"loss: no transfer defined for {loss!r} (LOSSES: {', '.join(LOSSES)})")


class Target(eqx.Module):
    """One view to fit: a pytree, so a solve can take it as a traced argument (one compile per
    shape, whatever the data) and scenes with equal shapes can be stacked and `jax.vmap`ped.

    z: (H, W) camera Z the op sees (the MSAA resolve when the scene declares MSAA); +inf is sky.
    ao: ground-truth AO. weight: per-pixel residual weight (0 on sky and masked pixels).
    normals: (3, H, W) or None. mask: bool (H, W), True where HDAO applies, or None.
    effects: the declared effects (static: part of the compiled structure).
    pixels: None (ao and weight are (H, W) images), or a pixel budget's sample
    (`sample_target`): (N,) int32 flat indices ``row * W + col``, ao and weight then (N,) at
    those pixels; z, normals and mask stay whole (each pixel gathers its neighbours), and every
    evaluation of the op returns the AO at the sample only.
    """

    z: Any
    ao: Any
    weight: Any
    normals: Any = None
    mask: Any = None
    effects: Effects = eqx.field(static=True, default=Effects())
    pixels: Any = None

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.z.shape[-2:])  # type: ignore[return-value]

    @property
    def counted(self):
        """Pixels the error is measured on: valid (not sky) and unmasked."""
        return self.weight > 0


def stack_targets(groups: Sequence[Sequence[Target]]) -> list[Target]:
    """Per-view stacks over problems: [[a0, a1], [b0, b1]] -> [stack(a0, b0), stack(a1, b1)].
    Shapes and effects must agree (`stackable`)."""
    return [
        jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *views)
        for views in zip(*groups, strict=True)
    ]


def stackable(groups: Sequence[Sequence[Target]]) -> bool:
    """True when every problem has the same views' shapes and effects (so one vmap serves)."""
    sig = lambda g: [(t.shape, t.effects, t.normals is None, t.mask is None,
                      None if t.pixels is None else len(t.pixels)) for t in g]
    return len({repr(sig(g)) for g in groups}) == 1


def target_from_gbuffer(
    gb: Any,
    effects: Effects,
    name: str,
    *,
    msaa_resolve: str = "min",
    weighting: str = "uniform",
    var_floor: float = VAR_FLOOR,
) -> Target:
    """Build a `Target` from a ground-truth G-buffer (`fit.groundtruth.GBuffer`)."""
    if weighting not in ("uniform", "inverse_variance"):
        raise ParameterError(f"weighting: expected uniform or inverse_variance, got {weighting!r}")
    z = np.asarray(gb.z, np.float32)
    if effects.msaa:
        if gb.msaa is None:
            raise ParameterError(f"{name}: the scene declares MSAA but the G-buffer has none")
        z = np.asarray(hdj.resolve_msaa(gb.msaa, msaa_resolve), np.float32)
    counted = np.asarray(gb.valid, bool) & np.isfinite(z)
    mask = None
    if effects.mask:
        if gb.mask is None:
            raise ParameterError(f"{name}: the scene declares a mask but the G-buffer has none")
        mask = np.asarray(gb.mask) > 0.5
        counted &= mask
    normals = None
    if effects.normals:
        if gb.normals is None:
            raise ParameterError(f"{name}: the scene declares normals but the G-buffer has none")
        normals = np.ascontiguousarray(gb.normals, np.float32)
    w = counted.astype(np.float32)
    if weighting == "inverse_variance":
        # AO traced at a pixel sample only (NaN elsewhere): weighted there, normalised over
        # the traced pixels; the others keep weight 1 (counted, never fitted)
        var = np.asarray(gb.ao_var, np.float32)
        traced = counted & np.isfinite(var)
        w = np.where(traced, w / (np.where(traced, var, 0) + np.float32(var_floor)), w)
        w = np.where(traced, w / max(float(w[traced].mean()), 1e-30), w) if traced.any() else w
    if not counted.any():
        raise ParameterError(f"{name}: no valid, unmasked pixel to fit")
    return Target(
        z=z,
        ao=np.asarray(gb.ao, np.float32),
        weight=w.astype(np.float32),
        normals=normals,
        mask=mask,
        effects=effects,
    )


def counted_pixels(t: Target) -> np.ndarray:
    """(H, W) bool: the pixels a whole-image target's error is measured on (and a pixel budget
    may draw)."""
    return np.asarray(t.weight) > 0


def sample_target(t: Target, pixels: Any) -> Target:
    """The target on a pixel sample: ao and weight at the (N,) sorted flat indices `pixels`
    (all counted), the depth, normals and mask whole; see `Target`."""
    idx = np.asarray(pixels, np.int64)
    take = lambda a: np.ascontiguousarray(np.asarray(a).reshape(-1)[idx])
    return Target(z=t.z, ao=take(t.ao), weight=take(t.weight), normals=t.normals, mask=t.mask,
                  effects=t.effects, pixels=idx.astype(np.int32))


def param_names(targets: Sequence[Target]) -> tuple[str, ...]:
    """reject, accept, intensity always; normal scale and accept angle when normals are used."""
    if any(t.effects.normals for t in targets):
        return BASE_PARAMS + NORMAL_PARAMS
    return BASE_PARAMS


def depth_noise(targets: Sequence[Target]) -> float:
    """A robust estimate of the depth's noise standard deviation, in depth units.

    1/z of a plane is affine in screen coordinates, so the second difference of 1/z is zero on
    planes and the noise there shows alone; a low quantile keeps edges and curvature out
    (calibrated for Gaussian noise: the second difference of white noise has 6 times its
    variance). Scaled back to z by z^2 (d(1/z) = -dz / z^2); at least float32's rounding of
    the median depth (exactly planar data shows none), and at most `NOISE_CAP` of it: anything
    rougher is the surface itself, which the accept test must resolve.
    """
    out, depth = [], []
    for t in targets:
        z = np.asarray(t.z, np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = 1.0 / z
        for d, zc in ((w[:, :-2] - 2 * w[:, 1:-1] + w[:, 2:], z[:, 1:-1]),
                      (w[:-2] - 2 * w[1:-1] + w[2:], z[1:-1])):
            ok = np.isfinite(d) & np.isfinite(zc)
            out.append(np.abs(d[ok]) * zc[ok] ** 2)
        depth.append(z[np.isfinite(z)])
    a = np.concatenate(out)
    if not a.size:
        return 0.0
    sigma = float(np.quantile(a, NOISE_QUANTILE) / (NOISE_QUANTILE_Z * np.sqrt(6.0)))
    z_med = float(np.median(np.concatenate(depth)))
    rounding = z_med * float(np.finfo(np.float32).eps) / np.sqrt(12.0)
    return float(np.clip(sigma, rounding, NOISE_CAP * z_med))


def accept_temperature_floor(temperature: Any, params: Mapping[str, Any], noise: Any):
    """The temperature the op gets so that its accept test's temperature,
    T * max(accept, ACCEPT_FLOOR * reject), is at least `NOISE_SIGMAS` noise deviations.
    A schedule, not part of the model: no derivative flows through it."""
    scale = jnp.maximum(params["accept_radius"], ACCEPT_FLOOR * params["reject_radius"])
    return jax.lax.stop_gradient(jnp.maximum(temperature, NOISE_SIGMAS * noise / scale))


def view_ao(
    t: Target,
    params: Mapping[str, Any],
    kernel_scale: tuple[float, float],
    quality: int,
    temperature: Any = None,
    kernel: str | None = None,
) -> jax.Array:
    """HDAO of one target with its declared effects only (JAX, unbatched): (H, W), or (N,) at
    a sampled target's pixels; `kernel` as `hdao_diff.jax.hdao` takes it (None: its own
    choice).

    Traced values are taken as given (`runtime_checks=False`): a target's arrays are checked
    once, eagerly (`check_targets`), and the parameters come from an always-valid
    parametrisation (`unpack`) or the fit's own tables. The fit's compiled solves and scorers
    then hold no host callback, so JAX's persistent compilation cache keeps them between runs.
    """
    kw: dict[str, Any] = {}
    if t.effects.normals:
        kw.update(
            normals=t.normals,
            normal_scale=params["normal_scale"],
            accept_angle=params["accept_angle"],
        )
    if t.mask is not None:
        kw["mask"] = t.mask
    if kernel is not None:
        kw["kernel"] = kernel
    if t.pixels is not None:
        kw["pixels"] = t.pixels
    return hdj.hdao(
        t.z,
        params["reject_radius"],
        params["accept_radius"],
        params["intensity"],
        quality=quality,
        kernel_scale=kernel_scale,
        temperature=temperature,
        runtime_checks=False,
        **kw,
    )


def check_targets(targets: Sequence[Target]) -> None:
    """The operator's checks of each target's depth, normals, mask and pixel sample, made now
    (one eager evaluation each, at the lowest quality): compiled calls of `view_ao` do not
    check them again."""
    for t in targets:
        kw = {} if t.normals is None else {"normals": t.normals}
        hdj.hdao(t.z, quality=min(QUALITIES), mask=t.mask, pixels=t.pixels, **kw)


def unpack(u: jax.Array, names: Sequence[str]) -> dict[str, jax.Array]:
    """Unconstrained vector -> always-valid parameters."""
    return from_unconstrained({n: u[i] for i, n in enumerate(names)}, jnp)


def residuals(
    u: jax.Array,
    targets: Sequence[Target],
    names: Sequence[str],
    kernel_scale: tuple[float, float],
    quality: int,
    temperature: Any,
    loss: str = "linear",
    noise: Any = 0.0,
) -> jax.Array:
    """Stacked weighted residuals; their sum of squares is the mean over views of each view's
    weighted MSE, so views of different sizes count equally. `noise`: the depth noise
    (`depth_noise`) that floors the accept test's temperature."""
    p = unpack(u, names)
    temp = accept_temperature_floor(temperature, p, noise)
    out = []
    for t in targets:
        ao = view_ao(t, p, kernel_scale, quality, temp)
        scale = 1.0 / jnp.sqrt(jnp.sum(t.counted) * len(targets))
        err = encode(ao, loss) - encode(t.ao, loss)
        out.append((err * jnp.sqrt(t.weight) * scale).reshape(-1))
    return jnp.concatenate(out)


def sample_errors(t: Target, params: Mapping[str, Any], kernel_scale: tuple[float, float],
                  quality: int, loss: str = "linear") -> np.ndarray:
    """Hard-mode squared errors in `loss` at a sampled target's pixels, (N,) float64 (what
    `fit.pixel_sample.estimate_mean` turns into a full-image MSE and its standard error)."""
    ao = np.asarray(view_ao(t, params, kernel_scale, quality, None), np.float64)
    return (encode(ao, loss, np) - encode(np.asarray(t.ao, np.float64), loss, np)) ** 2


def hard_mse(
    targets: Sequence[Target],
    params: Mapping[str, Any],
    kernel_scale: tuple[float, float],
    quality: int,
    loss: str = "linear",
) -> list[float]:
    """Plain (unweighted) hard-mode MSE per view over valid, unmasked pixels: what ships."""
    out = []
    for t in targets:
        ao = np.asarray(view_ao(t, params, kernel_scale, quality, None), np.float64)
        gt = np.asarray(t.ao, np.float64)
        err = (encode(ao, loss, np) - encode(gt, loss, np))[np.asarray(t.counted)]
        out.append(float(np.mean(err.astype(np.float64) ** 2)))
    return out
