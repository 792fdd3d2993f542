"""`run_kernel`: the kernel `_dispatch.choose` picks for a torch image, run on checked
arguments (the native op, or the shared definition with the compiled or plain gather loop)."""

from __future__ import annotations

import torch
from torch._C import _functorch

from .. import _dispatch, _kernel
from .._pattern import Recipe
from . import _native


def run_kernel(kernel: str | None, ops, z, rec: Recipe, reject, accept, intensity, *,
               gather_loop=None, pixels=None, **kw):
    """`_kernel.ao_definition` on the kernel `_dispatch.choose` picks for z's device: native, or
    the shared kernel with the fast `gather_loop` (compiled) or its plain loop (plain).
    `pixels`: checked flat indices (N,); the AO (B, N) at them only."""
    which = _dispatch.choose(kernel, z.device.type)
    # the native kernel evaluates the subset only; indices batched by vmap (a subset per item)
    # take the selection below
    per_item = (pixels is not None and not torch.compiler.is_compiling()
                and _functorch.is_functorch_wrapped_tensor(pixels))
    if which == "native" and not per_item:
        return _native.hdao(z, rec, reject, accept, intensity, pixels=pixels, **kw)
    if which == "native":
        ao = _native.hdao(z, rec, reject, accept, intensity, **kw)
    else:
        ao = _kernel.ao_definition(ops, z, rec, reject, accept, intensity,
                                   gather_loop=gather_loop if which == "compiled" else None, **kw)
    # every kernel's one pixel subset (the native kernel's own above)
    return ao if pixels is None else ops.at_pixels(ao, pixels)
