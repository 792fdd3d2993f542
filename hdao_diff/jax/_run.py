"""`run_kernel`: the kernel `_dispatch.choose` picks for a JAX image, run on checked
arguments (the native primitives, or the shared definition with the scan or plain gather
loop)."""

from __future__ import annotations

import dataclasses

import jax

from .. import _dispatch, _kernel
from .._dispatch import KernelUnavailableError
from .._native import check_image_size
from . import _native


def run_kernel(kernel: str | None, ops, z, rec, reject, accept, intensity, *,
               gather_loop=None, pixels=None, **kw):
    """`_kernel.ao_definition` on the kernel `_dispatch.choose` picks for JAX's default backend:
    native, or the shared kernel with the scan `gather_loop` (compiled) or its plain loop.
    `pixels`: checked flat indices (N,); the AO (N,) at them only."""
    which = _dispatch.choose(kernel, "cpu" if jax.default_backend() == "cpu" else "gpu")
    if which == "native" and not _dispatch.native_status().get("xla_ffi"):
        if _dispatch.requested(kernel)[0] == "native":
            raise KernelUnavailableError("kernel 'native' under JAX: the library was built "
                                         "without its XLA FFI handlers (no jaxlib headers)")
        which = "compiled"
    if which == "native":  # the kernel evaluates the subset only
        # static sizes: the kernel's bounds as the ShapeError the other entry points raise
        check_image_size(*z.shape[-2:])
        return _native.hdao(z, rec, reject, accept, intensity, pixels=pixels, **kw)
    if which == "plain":
        # Python floats are weak types: NumPy float64 weights would promote a float32 image's
        # result to float64 when x64 is on
        rec = dataclasses.replace(rec, weights=rec.weights.tolist())
    ao = _kernel.ao_definition(ops, z, rec, reject, accept, intensity,
                               gather_loop=gather_loop if which == "compiled" else None, **kw)
    # the other kernels' pixel subset: the whole image, then the selection
    return ao if pixels is None else ops.at_pixels(ao, pixels)
