"""The native kernel under torch: custom ops over the library's C entry points (ctypes).

- `hdao_diff::hdao` (z, normals, mask, params, offsets, weights) -> (ao, res) and
  `hdao_diff::hdao_vjp`, which takes the forward's residual res (B, 2, H, W) instead of
  recomputing the forward (res is not differentiable), registered with `torch.library` (fake
  kernels for tracing, reverse mode through `register_autograd`), so
  `torch.compile(fullgraph=True)` sees one opaque op and `torch.library.opcheck` holds;
- in eager, an autograd.Function around the op adds forward mode (`torch.func.jvp`,
  forward_ad) through the JVP kernel; second derivatives (create_graph, grad of grad, hessian,
  grad of jvp) differentiate the shared kernel's plain loop with torch.func (`_NativeVJP`,
  `_NativeJVP`: their values still come from the kernel). Under torch.compile, reverse mode
  only;
- torch.func.vmap: each op's vmap rule folds the vmapped dim into the kernel's batch dim.

Operands: z (B, H, W), normals (B, 3, H, W) or None, mask (B, H, W) bool or None, params (6,)
shared by the batch or (B, 6) (`PARAM_NAMES`, then the temperature), offsets (G, 2) int32 and
weights (G, 4) float64 (the recipe), and pixels: None, or (N,) int64 flat indices, the only
output pixels the kernel evaluates (ao, res, the cotangent and the tangent then (B, N),
(B, 2, N)). CPU tensors only; ctypes releases the GIL during a call and each call runs on
torch.get_num_threads() of the library's threads.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import torch

from .. import _dispatch, _kernel
from .._errors import ShapeError
from .._native import NPARAM, _check, make_config
from .._pattern import Recipe
from . import _inputs, _ops

# Loaded (or its absence recorded) at import: torch.compile cannot trace the load (ctypes
# defines classes), and a first call inside a compiled region would.
_dispatch.native_library()


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def _config(z, normals, mask, offsets, weights, total: float, soft: bool, pixels=None):
    """The call's hdao_config; pixels (N,) int64 contiguous, kept alive by the caller."""
    cfg = make_config(z.shape[-2], z.shape[-1], offsets.shape[0], _ptr(offsets), _ptr(weights),
                      total, normals=normals is not None, mask=mask is not None, soft=soft,
                      n_threads=torch.get_num_threads())
    if pixels is not None:
        cfg.has_pixels, cfg.n_pixels, cfg.pixels = 1, pixels.shape[0], _ptr(pixels)
    return cfg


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
            soft: bool, pixels: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """AO (B, H, W) of the prepared operands (see the module docstring) and the residual
    res (B, 2, H, W) the VJP reuses; (B, N) and (B, 2, N) at pixels."""
    ao, res = _forward_outputs(z, pixels)
    if z.shape[0] == 0:  # an empty batch: nothing to compute
        return ao, res
    lib = _dispatch.native_library(required=True)
    z, normals, params, offsets, weights, pixels = _dense(z, normals, params, offsets, weights,
                                                          pixels)
    m = _mask_ptr(mask)
    cfg = _config(z, normals, m, offsets, weights, total, soft, pixels)
    _check(lib, _entry(lib, "forward_res", z.dtype)(
        ctypes.byref(cfg), z.shape[0], _strides(lib, z, normals, m, params), _ptr(z),
        _ptr(normals), _ptr(m), _ptr(params), _ptr(ao), _ptr(res)))
    return ao, res


def _plane(z, pixels):
    """The shape of one per-pixel plane: (H, W), or (N,) at pixels."""
    return tuple(z.shape[-2:]) if pixels is None else (pixels.shape[0],)


def _forward_outputs(z, pixels=None):
    b, plane = z.shape[0], _plane(z, pixels)
    return z.new_empty((b, *plane)), z.new_empty((b, 2, *plane))


hdao_op = torch.library.custom_op("hdao_diff::hdao", _forward, mutates_args=(),
                                  device_types="cpu")


@hdao_op.register_fake
def _(z, normals, mask, params, offsets, weights, total, soft, pixels=None):
    return _forward_outputs(z, pixels)


def _vjp(g: torch.Tensor, z: torch.Tensor, normals: torch.Tensor | None,
           mask: torch.Tensor | None, params: torch.Tensor, offsets: torch.Tensor,
           weights: torch.Tensor, total: float, soft: bool, res: torch.Tensor, need_z: bool,
           need_normals: bool, need_params: bool, pixels: torch.Tensor | None = None
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(g_z (B, H, W), g_normals (B, 3, H, W), g_params (B, 6)) for the cotangent g (B, H, W),
    reusing the forward's residual res of the same inputs; an output not needed is an empty
    tensor. At pixels, g (B, N) and res (B, 2, N)."""
    gz, gn, gp = _vjp_outputs(z, normals, need_z, need_normals, need_params)
    if z.shape[0] == 0:
        return gz, gn, gp
    lib = _dispatch.native_library(required=True)
    g, z, normals, params, offsets, weights, res, pixels = _dense(g, z, normals, params, offsets,
                                                                  weights, res, pixels)
    m = _mask_ptr(mask)
    cfg = _config(z, normals, m, offsets, weights, total, soft, pixels)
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
      need_params, pixels=None):
    return _vjp_outputs(z, normals, need_z, need_normals, need_params)


def _grads(g, z, normals, mask, params, res, offsets, weights, total, soft, needs,
           vjp=vjp_op, pixels=None):
    """Gradients of z, normals and params (None where not needed) through the VJP op."""
    nz, nn, np_ = needs
    gz, gn, gp = vjp(g.contiguous(), z, normals, mask, params, offsets, weights, total, soft,
                     res, nz, nn and normals is not None, np_, pixels)
    if np_ and params.dim() == 1:  # shared by the batch: the items' gradients add up
        gp = gp.sum(0)
    return (gz if nz else None, gn if nn and normals is not None else None,
            gp if np_ else None)


def _setup(ctx, inputs, output):
    z, normals, mask, params, offsets, weights, total, soft, pixels = inputs
    ctx.mark_non_differentiable(output[1])
    ctx.save_for_backward(z, normals, mask, params, output[1], offsets, weights, pixels)
    ctx.total, ctx.soft = total, soft


def _backward(ctx, g, _g_res):
    z, normals, mask, params, res, offsets, weights, pixels = ctx.saved_tensors
    needs = (ctx.needs_input_grad[0], ctx.needs_input_grad[1], ctx.needs_input_grad[3])
    gz, gn, gp = _grads(g, z, normals, mask, params, res, offsets, weights, ctx.total, ctx.soft,
                        needs, pixels=pixels)
    return gz, gn, None, gp, None, None, None, None, None


hdao_op.register_autograd(_backward, setup_context=_setup)


@torch.library.custom_op("hdao_diff::hdao_jvp", mutates_args=(), device_types="cpu")
def jvp_op(z: torch.Tensor, normals: torch.Tensor | None, mask: torch.Tensor | None,
           params: torch.Tensor, offsets: torch.Tensor, weights: torch.Tensor, total: float,
           soft: bool, t_z: torch.Tensor | None, t_normals: torch.Tensor | None,
           t_params: torch.Tensor | None, pixels: torch.Tensor | None = None) -> torch.Tensor:
    """The tangent of ao (B, H, W) ((B, N) at pixels) for one tangent per input laid out like
    it (None: zero), in one native call (an op, so that functorch hands it plain tensors)."""
    t_ao = z.new_empty((z.shape[0], *_plane(z, pixels)))
    if z.shape[0] == 0:
        return t_ao
    lib = _dispatch.native_library(required=True)
    z, normals, params, offsets, weights, pixels = _dense(z, normals, params, offsets, weights,
                                                          pixels)
    tz, tn, tp = _dense(t_z, t_normals if normals is not None else None, t_params)
    if tp is None:  # the kernel reads a parameter tangent always: a shared zero one
        tp = z.new_zeros(NPARAM)
    m = _mask_ptr(mask)
    hw = z.shape[-2] * z.shape[-1]
    ts = lib.hdao_strides(z=hw if tz is not None and tz.dim() == 3 else 0,
                          normals=3 * hw if tn is not None and tn.dim() == 4 else 0, mask=0,
                          params=NPARAM if tp is not None and tp.dim() == 2 else 0)
    cfg = _config(z, normals, m, offsets, weights, total, soft, pixels)
    _check(lib, _entry(lib, "jvp", z.dtype)(
        ctypes.byref(cfg), z.shape[0], _strides(lib, z, normals, m, params), _ptr(z),
        _ptr(normals), _ptr(m), _ptr(params), 1, ts, _ptr(tz), _ptr(tn), _ptr(tp), None,
        _ptr(t_ao)))
    return t_ao


@jvp_op.register_fake
def _(z, normals, mask, params, offsets, weights, total, soft, t_z, t_normals, t_params,
      pixels=None):
    return z.new_empty((z.shape[0], *_plane(z, pixels)))


# --- torch.func.vmap of the ops: the vmapped dim joins the kernel's own batch dim ------------


def _items(x, d, v):
    """x laid out (B, ...) per vmapped item, with its vmapped dim d (None: shared by the V items)
    folded into the batch: (V * B, ...)."""
    if x is None:
        return None
    x = x.expand(v, *x.shape) if d is None else x.movedim(d, 0)
    return x.reshape(v * x.shape[1], *x.shape[2:])


def _param_items(p, d, v, b):
    """Parameters (6,) or (B, 6) per vmapped item as (V * B, 6): one row per batch item."""
    if p is None:
        return None
    p = p.expand(v, *p.shape) if d is None else p.movedim(d, 0)
    if p.dim() == 2:  # shared by the batch
        p = p[:, None].expand(v, b, NPARAM)
    return p.reshape(v * b, NPARAM)


def _batch(z, d):
    """B, the kernel's batch size of each vmapped item."""
    return z.shape[1 if d == 0 else 0] if d is not None else z.shape[0]


def _recipe_unbatched(in_dims):
    if any(d is not None for d in in_dims):
        raise ShapeError("hdao_diff native ops: the recipe (offsets, weights) and the pixels "
                         "cannot be vmapped")


def _dim(in_dims, i):
    """The vmapped dim of operand i: None when it was left at its default (pixels)."""
    return in_dims[i] if i < len(in_dims) else None


def _unfold(x, v, b):
    return x.reshape(v, b, *x.shape[1:])


@hdao_op.register_vmap
def _(info, in_dims, z, normals, mask, params, offsets, weights, total, soft, pixels=None):
    dz, dn, dm, dp, do, dw = in_dims[:6]
    _recipe_unbatched((do, dw, _dim(in_dims, 8)))
    v, b = info.batch_size, _batch(z, dz)
    ao, res = hdao_op(_items(z, dz, v), _items(normals, dn, v), _items(mask, dm, v),
                      _param_items(params, dp, v, b), offsets, weights, total, soft, pixels)
    return (_unfold(ao, v, b), _unfold(res, v, b)), (0, 0)


@vjp_op.register_vmap
def _(info, in_dims, g, z, normals, mask, params, offsets, weights, total, soft, res, need_z,
      need_normals, need_params, pixels=None):
    dg, dz, dn, dm, dp, do, dw = in_dims[:7]
    _recipe_unbatched((do, dw, _dim(in_dims, 13)))
    v, b = info.batch_size, _batch(z, dz)
    gz, gn, gp = vjp_op(_items(g, dg, v), _items(z, dz, v), _items(normals, dn, v),
                        _items(mask, dm, v), _param_items(params, dp, v, b), offsets, weights,
                        total, soft, _items(res, in_dims[9], v), need_z, need_normals,
                        need_params, pixels)
    # an output not needed is a 1-D empty tensor, shared by the items
    outs = [(_unfold(x, v, b), 0) if x.dim() > 1 else (x, None) for x in (gz, gn, gp)]
    return tuple(o for o, _ in outs), tuple(d for _, d in outs)


@jvp_op.register_vmap
def _(info, in_dims, z, normals, mask, params, offsets, weights, total, soft, t_z, t_normals,
      t_params, pixels=None):
    dz, dn, dm, dp, do, dw = in_dims[:6]
    _recipe_unbatched((do, dw, _dim(in_dims, 11)))
    v, b = info.batch_size, _batch(z, dz)
    t_ao = jvp_op(_items(z, dz, v), _items(normals, dn, v), _items(mask, dm, v),
                  _param_items(params, dp, v, b), offsets, weights, total, soft,
                  _items(t_z, in_dims[8], v), _items(t_normals, in_dims[9], v),
                  _param_items(t_params, in_dims[10], v, b), pixels)
    return _unfold(t_ao, v, b), 0


# --- eager: reverse and forward mode, and what differentiates them again ----------------------


class _Native(torch.autograd.Function):
    """The op in eager: reverse mode through the VJP kernel (`_NativeVJP`), forward mode through
    the JVP kernel. Under torch.func the ops run instead of their functions (their vmap rules
    batch them; generate_vmap_rule vmaps these staticmethods)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(z, normals, mask, params, rec, temperature, pixels):
        # in plain eager the op's function itself: the dispatcher adds nothing but, on its
        # first call, the import of torch._dynamo, which plain eager use need not pay
        fwd = hdao_op if _inputs.transformed(z, normals, params, pixels) else _forward
        return fwd(z, normals, mask, params, *_recipe(rec), temperature is not None, pixels)

    @staticmethod
    def setup_context(ctx, inputs, output):
        z, normals, mask, params, rec, temperature, pixels = inputs
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(z, normals, mask, params, output[1])
        ctx.save_for_forward(z, normals, mask, params)
        ctx.rec, ctx.temperature, ctx.pixels = rec, temperature, pixels

    @staticmethod
    def backward(ctx, g, _g_res):
        z, normals, mask, params, res = ctx.saved_tensors
        n = ctx.needs_input_grad
        needs = (n[0], n[1] and normals is not None, n[3])
        if not any(needs):
            return None, None, None, None, None, None, None
        if torch.is_grad_enabled():
            # create_graph=True, or a torch.func reverse transform: gradients that can be
            # differentiated again
            got = iter(_NativeVJP.apply(g, z, normals, mask, params, res,
                                        _Static(ctx.rec, ctx.temperature, needs, ctx.pixels)))
            gz, gn, gp = (next(got) if k else None for k in needs)
        else:
            gz, gn, gp = _grads(g, z, normals, mask, params, res, *_recipe(ctx.rec),
                                ctx.temperature is not None, needs, vjp=_vjp, pixels=ctx.pixels)
        return gz, gn, None, gp, None, None, None

    @staticmethod
    def jvp(ctx, tz, tn, _tm, tp, _rec, _t, _px):
        _inputs.forward_over_forward("native")
        z, normals, mask, params = ctx.saved_tensors
        st = _Static(ctx.rec, ctx.temperature, (tz is not None, tn is not None, tp is not None),
                     ctx.pixels)
        given = [t for t in (tz, tn, tp) if t is not None]
        return _NativeJVP.apply(z, normals, mask, params, st, *given), None


@dataclass(frozen=True)
class _Static:
    """`_NativeVJP`'s constant operands, as one object: torch.func's vmap of a jvp rule takes
    every argument for a single pytree leaf."""

    rec: Recipe
    temperature: float | None
    needs: tuple[bool, bool, bool]  # gradients of z, normals, params
    pixels: torch.Tensor | None = None  # the output pixels (N,), or None: the whole image


class _NativeVJP(torch.autograd.Function):
    """The gradients the VJP kernel gives (of z, normals, params, as `needs` says) as a
    differentiable function of (g, z, normals, params). The kernel has first derivatives only:
    this function's own derivatives (second derivatives of the operator) are those of the
    plain loop's VJP, taken by torch.func."""

    generate_vmap_rule = True

    @staticmethod
    def forward(g, z, normals, mask, params, res, st):
        vjp = vjp_op if _inputs.transformed(g, z, normals, params, st.pixels) else _vjp
        got = _grads(g, z, normals, mask, params, res, *_recipe(st.rec),
                     st.temperature is not None, st.needs, vjp=vjp, pixels=st.pixels)
        return tuple(x for x in got if x is not None)

    @staticmethod
    def setup_context(ctx, inputs, output):
        g, z, normals, mask, params, _res, st = inputs
        ctx.save_for_backward(g, z, normals, mask, params)
        ctx.save_for_forward(g, z, normals, mask, params)
        ctx.st, ctx.has_normals = st, normals is not None

    @staticmethod
    def backward(ctx, *cotangents):
        f, primals = _plain_vjp(ctx)
        cots = tuple(torch.zeros_like(x) if c is None else c
                     for c, x in zip(cotangents, f(*primals), strict=True))
        return _scatter(ctx, torch.func.vjp(f, *primals)[1](cots))

    @staticmethod
    def jvp(ctx, tg, tz, tn, _tm, tp, *_rest):
        f, primals = _plain_vjp(ctx)
        given = (tg, tz, tn, tp) if ctx.has_normals else (tg, tz, tp)
        tangents = tuple(torch.zeros_like(x) if t is None else t
                         for t, x in zip(given, primals, strict=True))
        return torch.func.jvp(f, primals, tangents)[1]


class _NativeJVP(torch.autograd.Function):
    """The JVP kernel's tangent of the AO for the given tangents (`needs`: which of z, normals,
    params have one) as a differentiable function of the primals and tangents (reverse mode
    over forward mode): its derivatives are those of the plain loop's JVP, taken by
    torch.func."""

    generate_vmap_rule = True

    @staticmethod
    def forward(z, normals, mask, params, st, *given):
        t = iter(given)
        tz, tn, tp = (next(t) if k else None for k in st.needs)
        return jvp_op(z, normals, mask, params, *_recipe(st.rec), st.temperature is not None,
                      tz, tn, tp, st.pixels)

    @staticmethod
    def setup_context(ctx, inputs, output):
        z, normals, mask, params, st, *given = inputs
        ctx.save_for_backward(z, normals, mask, params, *given)
        ctx.st = st

    @staticmethod
    def backward(ctx, g):
        z, normals, mask, params, *given = ctx.saved_tensors
        rec, t, needs, px = ctx.st.rec, ctx.st.temperature, ctx.st.needs, ctx.st.pixels
        has_n = normals is not None
        primals = (z, *((normals,) if has_n else ()), params)

        def f(*x):
            x, tans = x[: len(primals)], iter(x[len(primals):])
            tg = [next(tans) if k else torch.zeros_like(p) for k, p in
                  zip((needs[0], *((needs[1],) if has_n else ()), needs[2]), x, strict=True)]
            return torch.func.jvp(lambda *y: _plain(rec, t, y[0], y[1] if has_n else None,
                                                   mask, y[-1], px), x, tuple(tg))[1]

        grads = list(torch.func.vjp(f, *primals, *given)[1](g))
        gz, gp = grads[0], grads[len(primals) - 1]
        gn = grads[1] if has_n else None
        return gz, gn, None, gp, None, *grads[len(primals):]

    @staticmethod
    def jvp(ctx, *_tangents):
        _inputs.forward_over_forward("native")
        raise AssertionError("unreachable: forward over forward mode is refused above")


def _plain_vjp(ctx):
    """(f, primals): f(g, z, [normals,] params) = the needed gradients by the plain loop's VJP,
    at the saved primals (normals only when given)."""
    g, z, normals, mask, params = ctx.saved_tensors
    rec, t, needs = ctx.st.rec, ctx.st.temperature, ctx.st.needs

    def plain(z, *np_):
        return _plain(rec, t, z, np_[0] if len(np_) == 2 else None, mask, np_[-1],
                      ctx.st.pixels)

    def f(g, *x):
        got = iter(torch.func.vjp(plain, *x)[1](g))
        if normals is None:
            got = iter((next(got), None, next(got)))
        return tuple(y for y, k in zip(got, needs, strict=True) if k)

    return f, (g, z, *(() if normals is None else (normals,)), params)


def _scatter(ctx, grads):
    """_NativeVJP.backward's return: the gradients of (g, z, [normals,] params) in its inputs'
    places."""
    grads = list(grads)
    gn = grads.pop(2) if ctx.has_normals else None
    gg, gz, gp = grads
    return gg, gz, gn, None, gp, None, None


def _recipe(rec: Recipe):
    """offsets, weights and total of a recipe as the op's operands."""
    return (torch.tensor(rec.gathers, dtype=torch.int32).reshape(-1, 2),
            torch.as_tensor(rec.weights, dtype=torch.float64), float(rec.total))


def _plain(rec, temperature, z, normals, mask, params, pixels=None):
    """The shared kernel's plain loop on the op's operands (the derivatives the kernel lacks),
    at pixels when given."""
    p = params.unbind(-1)
    if params.dim() == 2:  # per-item parameters broadcast over (H, W)
        p = [x[:, None, None] for x in p]
    ao = _kernel.ao_definition(
        _ops, z, rec, p[0], p[1], p[2], normals=normals,
        normal_scale=None if normals is None else p[3],
        accept_angle=None if normals is None else p[4],
        mask=mask, temperature=temperature, gather_loop=_kernel.plain_gather_loop)
    return ao if pixels is None else _ops.at_pixels(ao, pixels)


def hdao(z, rec: Recipe, reject, accept, intensity, *, normals=None, normal_scale=None,
         accept_angle=None, mask=None, temperature=None, pixels=None):
    """`_kernel.ao_definition`'s arguments (after the front-end's checks), on the native kernel:
    AO (B, H, W), or (B, N) evaluated at `pixels` (N,) only."""
    zero = torch.zeros((), dtype=z.dtype)
    extra = (normal_scale, accept_angle) if normals is not None else (zero, zero)
    t = zero if temperature is None else torch.tensor(float(temperature), dtype=z.dtype)
    params = torch.stack([reject, accept, intensity, *extra, t])
    if torch.compiler.is_compiling():  # reverse mode only: the op's registered autograd
        return hdao_op(z, normals, mask, params, *_recipe(rec), temperature is not None,
                       pixels)[0]
    return _Native.apply(z, normals, mask, params, rec, temperature, pixels)[0]
