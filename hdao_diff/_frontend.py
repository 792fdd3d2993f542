"""The operator's argument checks and preparation, written once for both front-ends.

`prepare` takes `hdao`'s arguments as the user passed them, in a backend's layout: leading batch
dims `lead` (("B",) for torch, () for JAX) and, where the backend has one (torch), a channel axis
of 1 on Z and the mask. It checks every argument (typed errors naming it), converts the arrays
to the compute dtype and the parameters to 0-d arrays of it, and returns what the kernel takes,
the channel axis dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ._checks import check_array, check_bool, image_size, same_size
from ._pattern import check_kernel_scale, recipe


@dataclass
class Prepared:
    """`hdao_kernel`'s arguments: `args` (z, recipe, reject, accept, intensity) and `kwargs`
    (normals, normal_scale, accept_angle, mask, temperature)."""

    args: tuple
    kwargs: dict[str, Any]


def prepare(ops, lead: tuple[str, ...], channel: bool, z, reject_radius, accept_radius,
            intensity, quality, kernel_scale, normals, normal_scale, accept_angle, mask,
            temperature) -> Prepared:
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
    zk = z[..., 0, :, :] if channel else z
    c = ops.checked({**named, "temperature": t})  # traced values: one run-time check of all
    par = (c["reject_radius"], c["accept_radius"], c["intensity"])
    return Prepared((zk, rec, *par), dict(normals=n, normal_scale=c.get("normal_scale"),
                                          accept_angle=c.get("accept_angle"), mask=m,
                                          temperature=c["temperature"]))
