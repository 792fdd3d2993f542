"""The fitting objective: soft HDAO minus ray-traced AO over the pixels that count.

A `Target` is one view prepared for fitting. Which inputs the op gets follows the scene's
declared effects: depth always; normals, the MSAA resolve and the mask only where declared.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import hdao_diff.jax as hdj
from hdao_diff import NORMAL_PARAMS, Effects, ParameterError, from_unconstrained

#: Parameter order of the fit's unconstrained vector.
BASE_PARAMS = ("reject_radius", "accept_radius", "intensity")

#: The variance floor added to AO.var when weighting by inverse variance: without it, pixels
#: where every ray agreed (var 0) would get infinite weight.
VAR_FLOOR = 1e-4


class Target(eqx.Module):
    """One view to fit: a pytree, so a solve can take it as a traced argument (one compile per
    shape, whatever the data) and scenes with equal shapes can be stacked and `jax.vmap`ped.

    z: (H, W) camera Z the op sees (the MSAA resolve when the scene declares MSAA); +inf is sky.
    ao: ground-truth AO. weight: per-pixel residual weight (0 on sky and masked pixels).
    normals: (3, H, W) or None. mask: bool (H, W), True where HDAO applies, or None.
    effects: the declared effects (static: part of the compiled structure).
    """

    z: Any
    ao: Any
    weight: Any
    normals: Any = None
    mask: Any = None
    effects: Effects = eqx.field(static=True, default=Effects())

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
    sig = lambda g: [(t.shape, t.effects, t.normals is None, t.mask is None) for t in g]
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
        w = w / (np.asarray(gb.ao_var, np.float32) + np.float32(var_floor))
        w = w / max(float(w[counted].mean()), 1e-30) if counted.any() else w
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


def param_names(targets: Sequence[Target]) -> tuple[str, ...]:
    """reject, accept, intensity always; normal scale and accept angle when normals are used."""
    if any(t.effects.normals for t in targets):
        return BASE_PARAMS + NORMAL_PARAMS
    return BASE_PARAMS


def view_ao(
    t: Target,
    params: Mapping[str, Any],
    kernel_scale: tuple[float, float],
    quality: int,
    temperature: Any = None,
) -> jax.Array:
    """HDAO of one target with its declared effects only (JAX, unbatched)."""
    kw: dict[str, Any] = {}
    if t.effects.normals:
        kw.update(
            normals=t.normals,
            normal_scale=params["normal_scale"],
            accept_angle=params["accept_angle"],
        )
    if t.mask is not None:
        kw["mask"] = t.mask
    return hdj.hdao(
        t.z,
        params["reject_radius"],
        params["accept_radius"],
        params["intensity"],
        quality=quality,
        kernel_scale=kernel_scale,
        temperature=temperature,
        **kw,
    )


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
) -> jax.Array:
    """Stacked weighted residuals; their sum of squares is the mean over views of each view's
    weighted MSE, so views of different sizes count equally."""
    p = unpack(u, names)
    out = []
    for t in targets:
        ao = view_ao(t, p, kernel_scale, quality, temperature)
        scale = 1.0 / jnp.sqrt(jnp.sum(t.counted) * len(targets))
        out.append(((ao - t.ao) * jnp.sqrt(t.weight) * scale).reshape(-1))
    return jnp.concatenate(out)


def hard_mse(
    targets: Sequence[Target],
    params: Mapping[str, Any],
    kernel_scale: tuple[float, float],
    quality: int,
) -> list[float]:
    """Plain (unweighted) hard-mode MSE per view over valid, unmasked pixels: what ships."""
    out = []
    for t in targets:
        ao = np.asarray(view_ao(t, params, kernel_scale, quality, None))
        err = (ao - np.asarray(t.ao))[np.asarray(t.counted)]
        out.append(float(np.mean(err.astype(np.float64) ** 2)))
    return out
