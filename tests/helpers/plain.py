"""The derivative comparisons' common ground: parameter values, a small scene with every
optional input, and the shared kernel under the framework's plain autodiff.

`plain_hdao` is `hdao_diff._kernel.ao_definition` with its plain gather loop: a Python loop over
the gathers that keeps every intermediate, so torch's or JAX's own autodiff differentiates it.
The fast (compiled) and native paths must give its values and derivatives.
"""

from __future__ import annotations

from tests.helpers import scenes

__all__ = ["PARAM_NAMES", "PARAMS", "grad_scene", "plain_hdao"]

#: Inside every parameter's range, away from the AO clamp on `grad_scene`.
PARAMS = (0.07, 0.00312, 2.14, 0.3, 0.9)
PARAM_NAMES = ("reject_radius", "accept_radius", "intensity", "normal_scale", "accept_angle")


def grad_scene(h: int = 13, w: int = 17, seed: int = 4):
    """(z, normals, mask) float64 / bool: a random field with sky blobs, normals flat on the
    left and rough (one zero vector) on the right, a random mask."""
    z = scenes.add_sky(scenes.random_field(h, w, seed=seed), "blobs")
    n = scenes.flat_and_rough_normals(h, w, seed=seed)
    return z, n, scenes.random_mask(h, w, seed=seed)


def plain_hdao(ops, z, rec, params, *, normals=None, mask=None, temperature=None):
    """The shared kernel with the plain gather loop, in the backend `ops` (`hdao_diff.torch._ops`
    or `hdao_diff.jax._ops`). params: reject, accept, intensity and, with normals, normal_scale
    and accept_angle (a vector or a sequence of scalars); the rest is ignored without normals."""
    from hdao_diff import _kernel

    with_n = normals is not None
    return _kernel.ao_definition(
        ops, z, rec, params[0], params[1], params[2], normals=normals,
        normal_scale=params[3] if with_n else None, accept_angle=params[4] if with_n else None,
        mask=mask, temperature=temperature, gather_loop=_kernel.plain_gather_loop)
