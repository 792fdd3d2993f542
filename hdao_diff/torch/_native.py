"""The native kernel under torch: custom ops over the library's C entry points (ctypes).

- `hdao_diff::hdao` (z, normals, mask, params, offsets, weights) -> (ao, res) and
  `hdao_diff::hdao_vjp`, which takes the forward's residual res (B, 2, H, W) instead of
  recomputing the forward (res is not differentiable), registered with `torch.library` (fake
  kernels for tracing, reverse mode through `register_autograd`), so
  `torch.compile(fullgraph=True)` sees one opaque op and `torch.library.opcheck` holds;
- in eager, an autograd.Function around the op adds forward mode (`torch.func.jvp`,
  forward_ad) through the JVP kernel, and double backward (create_graph) through the shared
  kernel's plain loop under autograd. Under torch.compile, reverse mode only.

Operands: z (B, H, W), normals (B, 3, H, W) or None, mask (B, H, W) bool or None, params (6,)
shared by the batch or (B, 6) (`PARAM_NAMES`, then the temperature), offsets (G, 2) int32 and
weights (G, 4) float64 (the recipe). CPU tensors only; ctypes releases the GIL during a call and
each call runs on torch.get_num_threads() of the library's threads.
"""

from __future__ import annotations

import ctypes

import torch

from .. import _dispatch, _kernel
from .._native import NPARAM, _check, make_config
from .._pattern import Recipe
from . import _ops


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def _config(z, normals, mask, offsets, weights, total: float, soft: bool):
    return make_config(z.shape[-2], z.shape[-1], offsets.shape[0], _ptr(offsets), _ptr(weights),
                       total, normals=normals is not None, mask=mask is not None, soft=soft,
                       n_threads=torch.get_num_threads())


def _strides(lib, z, normals, mask, params):
    """Batch strides in elements; params (6,) are shared (stride 0)."""
    hw = z.shape[-2] * z.shape[-1]
    return lib.hdao_strides(z=hw, normals=3 * hw if normals is not None else 0,
                            mask=hw if mask is not None else 0,
                            params=NPARAM if params.dim() == 2 else 0)


def _dense(*ts):
    return [None if t is None else t.contiguous() for t in ts]


def _entry(lib, kind: str, dtype: torch.dtype):
    return getattr(lib, f"hdao_{kind}_{'f64' if dtype == torch.float64 else 'f32'}")


def _mask_ptr(mask):
    return None if mask is None else mask.to(torch.uint8).contiguous()


def _forward(z: torch.Tensor, normals: torch.Tensor | None, mask: torch.Tensor | None,
            params: torch.Tensor, offsets: torch.Tensor, weights: torch.Tensor, total: float,
            soft: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """AO (B, H, W) of the prepared operands (see the module docstring) and the residual
    res (B, 2, H, W) the VJP reuses."""
    lib = _dispatch.native_library(required=True)
    z, normals, params, offsets, weights = _dense(z, normals, params, offsets, weights)
    m = _mask_ptr(mask)
    ao, res = _forward_outputs(z)
    cfg = _config(z, normals, m, offsets, weights, total, soft)
    _check(lib, _entry(lib, "forward_res", z.dtype)(
        ctypes.byref(cfg), z.shape[0], _strides(lib, z, normals, m, params), _ptr(z),
        _ptr(normals), _ptr(m), _ptr(params), _ptr(ao), _ptr(res)))
    return ao, res


def _forward_outputs(z):
    b, h, w = z.shape
    return torch.empty_like(z), z.new_empty((b, 2, h, w))


hdao_op = torch.library.custom_op("hdao_diff::hdao", _forward, mutates_args=(),
                                  device_types="cpu")


@hdao_op.register_fake
def _(z, normals, mask, params, offsets, weights, total, soft):
    return _forward_outputs(z)


def _vjp(g: torch.Tensor, z: torch.Tensor, normals: torch.Tensor | None,
           mask: torch.Tensor | None, params: torch.Tensor, offsets: torch.Tensor,
           weights: torch.Tensor, total: float, soft: bool, res: torch.Tensor, need_z: bool,
           need_normals: bool, need_params: bool) -> tuple[torch.Tensor, torch.Tensor,
                                                            torch.Tensor]:
    """(g_z (B, H, W), g_normals (B, 3, H, W), g_params (B, 6)) for the cotangent g (B, H, W),
    reusing the forward's residual res of the same inputs; an output not needed is an empty
    tensor."""
    lib = _dispatch.native_library(required=True)
    g, z, normals, params, offsets, weights, res = _dense(g, z, normals, params, offsets,
                                                          weights, res)
    m = _mask_ptr(mask)
    gz, gn, gp = _vjp_outputs(z, normals, need_z, need_normals, need_params)
    cfg = _config(z, normals, m, offsets, weights, total, soft)
    _check(lib, _entry(lib, "vjp_res", z.dtype)(
        ctypes.byref(cfg), z.shape[0], _strides(lib, z, normals, m, params), _ptr(z),
        _ptr(normals), _ptr(m), _ptr(params), _ptr(res), _ptr(g), _ptr(gz) if need_z else None,
        _ptr(gn) if need_normals and normals is not None else None,
        _ptr(gp) if need_params else None))
    return gz, gn, gp


vjp_op = torch.library.custom_op("hdao_diff::hdao_vjp", _vjp, mutates_args=(),
                                 device_types="cpu")


def _vjp_outputs(z, normals, need_z, need_normals, need_params):
    b, h, w = z.shape  # an output not needed: a distinct empty tensor (outputs never alias)
    return (z.new_empty((b, h, w) if need_z else 0),
            z.new_empty((b, 3, h, w) if need_normals and normals is not None else 0),
            z.new_empty((b, NPARAM) if need_params else 0))


@vjp_op.register_fake
def _(g, z, normals, mask, params, offsets, weights, total, soft, res, need_z, need_normals,
      need_params):
    return _vjp_outputs(z, normals, need_z, need_normals, need_params)


def _grads(g, z, normals, mask, params, res, offsets, weights, total, soft, needs,
           vjp=vjp_op):
    """Gradients of z, normals and params (None where not needed) through the VJP op."""
    nz, nn, np_ = needs
    gz, gn, gp = vjp(g.contiguous(), z, normals, mask, params, offsets, weights, total, soft,
                     res, nz, nn and normals is not None, np_)
    if np_ and params.dim() == 1:  # shared by the batch: the items' gradients add up
        gp = gp.sum(0)
    return (gz if nz else None, gn if nn and normals is not None else None,
            gp if np_ else None)


def _setup(ctx, inputs, output):
    z, normals, mask, params, offsets, weights, total, soft = inputs
    ctx.mark_non_differentiable(output[1])
    ctx.save_for_backward(z, normals, mask, params, output[1], offsets, weights)
    ctx.total, ctx.soft = total, soft


def _backward(ctx, g, _g_res):
    z, normals, mask, params, res, offsets, weights = ctx.saved_tensors
    needs = (ctx.needs_input_grad[0], ctx.needs_input_grad[1], ctx.needs_input_grad[3])
    gz, gn, gp = _grads(g, z, normals, mask, params, res, offsets, weights, ctx.total, ctx.soft,
                        needs)
    return gz, gn, None, gp, None, None, None, None


hdao_op.register_autograd(_backward, setup_context=_setup)


@torch.library.custom_op("hdao_diff::hdao_jvp", mutates_args=(), device_types="cpu")
def jvp_op(z: torch.Tensor, normals: torch.Tensor | None, mask: torch.Tensor | None,
           params: torch.Tensor, offsets: torch.Tensor, weights: torch.Tensor, total: float,
           soft: bool, t_z: torch.Tensor | None, t_normals: torch.Tensor | None,
           t_params: torch.Tensor | None) -> torch.Tensor:
    """The tangent of ao (B, H, W) for one tangent per input laid out like it (None: zero),
    in one native call (an op, so that functorch hands it plain tensors)."""
    lib = _dispatch.native_library(required=True)
    z, normals, params, offsets, weights = _dense(z, normals, params, offsets, weights)
    tz, tn, tp = _dense(t_z, t_normals if normals is not None else None, t_params)
    if tp is None:  # the kernel reads a parameter tangent always: a shared zero one
        tp = z.new_zeros(NPARAM)
    m = _mask_ptr(mask)
    t_ao = torch.empty_like(z)
    hw = z.shape[-2] * z.shape[-1]
    ts = lib.hdao_strides(z=hw if tz is not None and tz.dim() == 3 else 0,
                          normals=3 * hw if tn is not None and tn.dim() == 4 else 0, mask=0,
                          params=NPARAM if tp is not None and tp.dim() == 2 else 0)
    cfg = _config(z, normals, m, offsets, weights, total, soft)
    _check(lib, _entry(lib, "jvp", z.dtype)(
        ctypes.byref(cfg), z.shape[0], _strides(lib, z, normals, m, params), _ptr(z),
        _ptr(normals), _ptr(m), _ptr(params), 1, ts, _ptr(tz), _ptr(tn), _ptr(tp), None,
        _ptr(t_ao)))
    return t_ao


@jvp_op.register_fake
def _(z, normals, mask, params, offsets, weights, total, soft, t_z, t_normals, t_params):
    return torch.empty_like(z)


class _Native(torch.autograd.Function):
    """The op in eager: reverse mode through the VJP op, forward mode through the JVP kernel,
    double backward through the plain loop."""

    @staticmethod
    def forward(z, normals, mask, params, rec, temperature):
        # the op's function itself: in eager the dispatcher adds nothing but, on its first
        # call, the import of torch._dynamo (seconds); torch.func hands forward plain tensors
        return _forward(z, normals, mask, params, *_recipe(rec), temperature is not None)

    @staticmethod
    def setup_context(ctx, inputs, output):
        z, normals, mask, params, rec, temperature = inputs
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(z, normals, mask, params, output[1])
        ctx.save_for_forward(z, normals, mask, params)
        ctx.rec, ctx.temperature = rec, temperature

    @staticmethod
    def backward(ctx, g, _g_res):
        z, normals, mask, params, res = ctx.saved_tensors
        needs = (ctx.needs_input_grad[0], ctx.needs_input_grad[1], ctx.needs_input_grad[3])
        if torch.is_grad_enabled() and any(x is not None and x.requires_grad
                                           for x in (z, normals, params)):
            # create_graph: differentiate the plain loop instead
            return (*_plain_grads(ctx.rec, ctx.temperature, g, z, normals, mask, params, needs),
                    None, None)
        gz, gn, gp = _grads(g, z, normals, mask, params, res, *_recipe(ctx.rec),
                            ctx.temperature is not None, needs, vjp=_vjp)
        return gz, gn, None, gp, None, None

    @staticmethod
    def jvp(ctx, tz, tn, _tm, tp, _rec, _t):
        z, normals, mask, params = ctx.saved_tensors
        return (jvp_op(z, normals, mask, params, *_recipe(ctx.rec),
                       ctx.temperature is not None, tz, tn, tp), None)


def _recipe(rec: Recipe):
    """offsets, weights and total of a recipe as the op's operands."""
    return (torch.tensor(rec.gathers, dtype=torch.int32).reshape(-1, 2),
            torch.as_tensor(rec.weights, dtype=torch.float64), float(rec.total))


def _plain(rec, temperature, z, normals, mask, params):
    """The shared kernel's plain loop on the op's operands (double backward)."""
    p = params.unbind(-1)
    if params.dim() == 2:  # per-item parameters broadcast over (H, W)
        p = [x[:, None, None] for x in p]
    return _kernel.hdao_kernel(
        _ops, z, rec, p[0], p[1], p[2], normals=normals,
        normal_scale=None if normals is None else p[3],
        accept_angle=None if normals is None else p[4],
        mask=mask, temperature=temperature, gather_loop=_kernel.plain_gather_loop)


def _plain_grads(rec, temperature, g, z, normals, mask, params, needs):
    inputs = [x for x, n in zip((z, normals, params), needs, strict=True) if n]
    ao = _plain(rec, temperature, z, normals, mask, params)
    got = iter(torch.autograd.grad(ao, inputs, g, create_graph=True, allow_unused=True,
                                   materialize_grads=True))
    gz, gn, gp = (next(got) if n else None for n in needs)
    return gz, gn, None, gp


def hdao(z, rec: Recipe, reject, accept, intensity, *, normals=None, normal_scale=None,
         accept_angle=None, mask=None, temperature=None):
    """`_kernel.hdao_kernel`'s arguments (after the front-end's checks), on the native kernel."""
    zero = torch.zeros((), dtype=z.dtype)
    extra = (normal_scale, accept_angle) if normals is not None else (zero, zero)
    t = zero if temperature is None else torch.tensor(float(temperature), dtype=z.dtype)
    params = torch.stack([reject, accept, intensity, *extra, t])
    if torch.compiler.is_compiling():  # reverse mode only: the op's registered autograd
        return hdao_op(z, normals, mask, params, *_recipe(rec), temperature is not None)[0]
    return _Native.apply(z, normals, mask, params, rec, temperature)[0]


def hdao_kernel(kernel: str | None, ops, z, rec: Recipe, reject, accept, intensity, *,
                gather_loop=None, **kw):
    """`_kernel.hdao_kernel` on the kernel `_dispatch.choose` picks for z's device: native, or
    the shared kernel with the fast `gather_loop` (compiled) or its plain loop (plain)."""
    which = _dispatch.choose(kernel, z.device.type)
    if which == "native":
        return hdao(z, rec, reject, accept, intensity, **kw)
    return _kernel.hdao_kernel(ops, z, rec, reject, accept, intensity,
                               gather_loop=gather_loop if which == "compiled" else None, **kw)
