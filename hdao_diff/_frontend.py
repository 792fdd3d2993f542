"""The operator's argument checks and preparation, written once for both front-ends.

`prepare` takes `hdao`'s arguments as the user passed them, in a backend's layout: leading batch
dims `lead` (("B",) for torch, () for JAX) and, where the backend has one (torch), a channel axis
of 1 on Z and the mask. It checks every argument (typed errors naming it), converts the arrays
to the compute dtype and the parameters to 0-d arrays of it, and returns what the kernel takes,
the channel axis dropped.

`pixels` (flat output-pixel indices) is checked here too, so that every kernel of a backend
takes the same checked index array (see `check_pixels`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._checks import check_array, check_bool, image_size, same_size
from ._errors import DTypeError, ParameterError, ShapeError
from ._pattern import check_kernel_scale, recipe


@dataclass
class Prepared:
    """`_kernel.ao_definition`'s arguments: `args` (z, recipe, reject, accept, intensity) and
    `kwargs` (normals, normal_scale, accept_angle, mask, temperature, pixels)."""

    args: tuple
    kwargs: dict[str, Any]


def prepare(ops, lead: tuple[str, ...], channel: bool, z, reject_radius, accept_radius,
            intensity, quality, kernel_scale, normals, normal_scale, accept_angle, mask,
            temperature, pixels=None) -> Prepared:
    k, c = len(lead), (1 if channel else 0)
    check_array("z", z, ops)
    image_size("z", tuple(z.shape), lead, c)
    z = ops.no_nan("z", ops.float_input("z", z))
    h, w = z.shape[-2:]
    t = ops.temperature(temperature, z)
    rec = recipe(quality, check_kernel_scale(kernel_scale, w, h))
    named = {n: ops.scalar(n, v, z) for n, v in (("reject_radius", reject_radius),
                                                ("accept_radius", accept_radius),
                                                ("intensity", intensity))}
    n = None
    if normals is not None:
        check_array("normals", normals, ops)
        image_size("normals", tuple(normals.shape), lead, 3)
        same_size("normals", (*normals.shape[:k], *normals.shape[-2:]), "z",
                  (*z.shape[:k], h, w))
        n = ops.no_nan("normals", ops.float_input("normals", normals, z.dtype), finite=True)
        named["normal_scale"] = ops.scalar("normal_scale", normal_scale, z)
        named["accept_angle"] = ops.scalar("accept_angle", accept_angle, z)
    m = None
    if mask is not None:
        check_array("mask", mask, ops)
        image_size("mask", tuple(mask.shape), lead, c)
        same_size("mask", tuple(mask.shape), "z", tuple(z.shape))
        check_bool("mask", ops.kind(mask), mask.dtype)
        m = ops.on_device(mask[..., 0, :, :] if channel else mask, z)
    p = check_pixels(ops, pixels, h, w)
    zk = z[..., 0, :, :] if channel else z
    c = ops.checked({**named, "temperature": t})  # traced values: one run-time check of all
    par = (c["reject_radius"], c["accept_radius"], c["intensity"])
    return Prepared((zk, rec, *par), dict(normals=n, normal_scale=c.get("normal_scale"),
                                          accept_angle=c.get("accept_angle"), mask=m,
                                          temperature=c["temperature"], pixels=p))


def pixel_rules(xp, p, n: int) -> list:
    """[(fails, message)] of flat pixel indices p (1-D) for an image of n = H * W pixels: in
    range, sorted, unique. `fails` is a boolean scalar of the backend `xp` (traced under jit)."""
    d = p[1:] - p[:-1]
    return [(((p < 0) | (p >= n)).any(),
             f"pixels: expected flat indices row * W + col in [0, {n}) (H * W)"),
            ((d < 0).any(), "pixels: expected indices sorted in increasing order"),
            ((d == 0).any(), "pixels: expected unique indices (no duplicates)")]


def check_pixel_values(p: np.ndarray, n: int) -> None:
    """`pixel_rules` on concrete indices: a ParameterError naming the first fault and where."""
    d = np.diff(p)
    where = (np.flatnonzero((p < 0) | (p >= n)), np.flatnonzero(d < 0) + 1,
             np.flatnonzero(d == 0) + 1)
    for (fails, msg), at in zip(pixel_rules(np, p, n), where, strict=True):
        if fails:
            raise ParameterError(f"{msg}, got {int(p[at[0]])} at position {int(at[0])}")


def check_pixels(ops, pixels, h: int, w: int):
    """None, or `pixels` as the backend's index array: a 1-D array (ShapeError) of one of the
    backend's `PIXEL_DTYPES` (DTypeError) holding flat indices row * W + col, strictly
    increasing, in [0, H * W) (ParameterError: `ops.pixel_index` checks the values, eagerly or,
    under a JAX trace, at run time)."""
    if pixels is None:
        return None
    check_array("pixels", pixels, ops)
    if len(pixels.shape) != 1:
        raise ShapeError("pixels: expected a 1-D array of flat indices row * W + col, got "
                         f"shape {tuple(pixels.shape)}")
    name = ops.dtype_name(pixels)
    if name not in ops.PIXEL_DTYPES:
        raise DTypeError(f"pixels: expected dtype {' or '.join(ops.PIXEL_DTYPES)} (flat indices "
                         f"row * W + col), got {name}")
    return ops.pixel_index(pixels, h * w)
