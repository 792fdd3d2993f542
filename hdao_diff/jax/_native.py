"""The native kernel under JAX: three primitives lowered to the library's XLA FFI handlers.

- `hdao_native` (z, normals, mask, params, offsets, weights, pixels) -> ao, the forward;
- `hdao_native_jvp` (..., t_z, t_normals, t_params) -> t_ao: K tangents in one native call,
  linear in them, so `jax.linearize` keeps the forward apart and transposes only this;
- `hdao_native_vjp` (..., g) -> (g_z, g_normals, g_params): the transpose of the JVP.

Every operand may carry a leading batch dim or not (shared by the whole batch): the handlers
tell by rank, so `vmap` over any subset of operands (the fit's parameters over one depth)
copies nothing. A `vmap` over tangents alone (`jacfwd`) folds into the K tangents of one call.
The recipe and the parameters, temperature included, are operands: a new kernel scale or
temperature reuses the compiled executable. Absent normals / mask / tangents are (0,) arrays.
`pixels` (N,) int32 (with `CallStatics.pixels`; else (0,)) makes the kernel evaluate those output
pixels only: ao, t_ao and the cotangent are then (B?, N) and (B?, K, N); indices vmapped per
item run one call per item.

Second-order derivatives (a JVP of the JVP or VJP primitive) run the compiled path
(`hdao_diff.jax._compiled`) on the same operands; the temperature has no derivative here (a
clear error asks for kernel='compiled').
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

from .. import _dispatch, _kernel
from .._effects import Effects
from .._errors import HDAOError, ShapeError
from .._native import NPARAM
from .._params import ACCEPT_FLOOR, ANGLE_FLOOR, GATE_CENTRE
from .._pattern import LANES, NORMAL_PAIRS
from . import _compiled, _ops


class CallStatics(NamedTuple):
    """A call's static configuration (the primitives' only parameter besides flags)."""

    total: float  # the recipe's normalisation total
    pad: int  # clamp-to-edge padding the offsets need (the compiled fallback's planes)
    soft: bool
    normals: bool
    mask: bool
    pixels: bool = False  # a pixel subset: per-pixel planes (N,) instead of (H, W)


# Unbatched ranks of the operands; None: never batched (the recipe, the pixels) or absent.
def _ranks(cfg: CallStatics):
    return (2, 3 if cfg.normals else None, 2 if cfg.mask else None, 1, None, None, None)


_N_IN = 7  # the operands every primitive starts with: z, normals, mask, params, recipe, pixels


def _plane_rank(cfg: CallStatics) -> int:
    """The rank of a per-pixel plane of the outputs and cotangents: (N,) or (H, W)."""
    return 1 if cfg.pixels else 2


def _plane(cfg: CallStatics, z, px) -> tuple[int, ...]:
    return tuple(px.shape) if cfg.pixels else tuple(z.shape[-2:])


_T_RANKS = (3, 4, 2)  # t_z (K, H, W), t_normals (K, 3, H, W), t_params (K, NPARAM)


hdao_p = Primitive("hdao_native")
jvp_p = Primitive("hdao_native_jvp")
vjp_p = Primitive("hdao_native_vjp")
vjp_p.multiple_results = True


@functools.cache
def _jitted(prim, params):
    return jax.jit(functools.partial(prim.bind, **dict(params)))


def _apply(prim, *args, **params):
    """Eager evaluation: the primitive under jit, one compiled function per configuration."""
    return _jitted(prim, tuple(sorted(params.items())))(*args)


for _p in (hdao_p, jvp_p, vjp_p):
    _p.def_impl(functools.partial(_apply, _p))


# --- shapes ----------------------------------------------------------------------------------


def _batch(args, ranks):
    """The batch size the operands carry (None: no operand has a batch dim)."""
    sizes = {a.shape[0] for a, r in zip(args, ranks, strict=True)
             if r is not None and a.ndim == r + 1}
    if len(sizes) > 1:
        raise ShapeError(f"hdao (native): operands disagree on the batch size: {sorted(sizes)}")
    return sizes.pop() if sizes else None


def _lead(b):
    return () if b is None else (b,)


def _fwd_abstract(z, n, m, p, off, w, px, *, cfg):
    b = _batch((z, n, m, p, off, w, px), _ranks(cfg))
    return jax.core.ShapedArray((*_lead(b), *_plane(cfg, z, px)), z.dtype)


def _k_of(ts, has_t):
    for t, r, h in zip(ts, _T_RANKS, has_t, strict=True):
        if h:
            return t.shape[t.ndim - r]
    raise HDAOError("hdao_native_jvp: no tangent given")


def _jvp_abstract(z, n, m, p, off, w, px, tz, tn, tp, *, cfg, has_t):
    ranks = (*_ranks(cfg), *(r if h else None for r, h in zip(_T_RANKS, has_t, strict=True)))
    b = _batch((z, n, m, p, off, w, px, tz, tn, tp), ranks)
    k = _k_of((tz, tn, tp), has_t)
    return jax.core.ShapedArray((*_lead(b), k, *_plane(cfg, z, px)), z.dtype)


def _vjp_abstract(z, n, m, p, off, w, px, g, *, cfg, need):
    b = _batch((z, n, m, p, off, w, px, g), (*_ranks(cfg), _plane_rank(cfg)))
    h, wd = z.shape[-2:]
    shapes = ((*_lead(b), h, wd), (*_lead(b), 3, h, wd), (*_lead(b), NPARAM))
    return [jax.core.ShapedArray(s if nd else (0,), z.dtype)
            for s, nd in zip(shapes, need, strict=True)]


hdao_p.def_abstract_eval(_fwd_abstract)
jvp_p.def_abstract_eval(_jvp_abstract)
vjp_p.def_abstract_eval(_vjp_abstract)


# --- lowering to the FFI handlers --------------------------------------------------------------

_TARGETS = ("forward", "jvp", "vjp")


@functools.cache
def _register() -> None:
    """Registers the library's handlers with XLA once (raises when the library is absent)."""
    lib = _dispatch.native_library(required=True)
    for kind in _TARGETS:
        for dt in ("f32", "f64"):
            jax.ffi.register_ffi_target(f"hdao_{kind}_{dt}",
                                        jax.ffi.pycapsule(getattr(lib, f"hdao_ffi_{kind}_{dt}")),
                                        platform="cpu")


def _attrs(cfg: CallStatics):
    k = Effects(normals=cfg.normals).normalisation
    return dict(
        norm=np.float64(k * cfg.total),
        accept_floor=np.float64(ACCEPT_FLOOR),
        angle_floor=np.float64(ANGLE_FLOOR),
        gate_centre=np.float64(GATE_CENTRE),
        soft=np.int32(cfg.soft),
        has_normals=np.int32(cfg.normals),
        has_mask=np.int32(cfg.mask),
        has_pixels=np.int32(cfg.pixels),
        lanes=np.asarray(LANES, dtype=np.int32).ravel(),
        normal_pairs=np.asarray(NORMAL_PAIRS, dtype=np.int32).ravel(),
    )


def _lowering(kind):
    def rule(ctx, *args, cfg, has_t=None, need=None):
        dt = "f64" if ctx.avals_in[0].dtype == np.float64 else "f32"
        attrs = _attrs(cfg)
        if need is not None:
            attrs.update(need_z=np.int32(need[0]), need_normals=np.int32(need[1]),
                         need_params=np.int32(need[2]))
        return jax.ffi.ffi_lowering(f"hdao_{kind}_{dt}")(ctx, *args, **attrs)

    return rule


for _p, _kind in zip((hdao_p, jvp_p, vjp_p), _TARGETS, strict=True):
    mlir.register_lowering(_p, _lowering(_kind), platform="cpu")


# --- forward mode and its transpose ------------------------------------------------------------


def _with_k(t, rank):
    """A tangent (B?, ...) as one of K = 1 tangents: (B?, 1, ...)."""
    return jnp.expand_dims(t, t.ndim - rank)


def _fwd_jvp(primals, tangents, *, cfg):
    z, n, m, p, off, w, _px = primals
    ao = hdao_p.bind(*primals, cfg=cfg)
    if type(tangents[5]) is not ad.Zero:
        raise HDAOError("hdao (native): the recipe's weights have no derivative")
    ts, has_t = [], []
    for x, t, r in zip((z, n, p), (tangents[0], tangents[1], tangents[3]), _T_RANKS,
                       strict=True):
        present = type(t) is not ad.Zero and x.size > 0
        ts.append(_with_k(t, r - 1) if present else jnp.zeros((0,), z.dtype))
        has_t.append(present)
    if not any(has_t):
        return ao, ad.Zero(jax.typeof(ao).to_tangent_aval())
    t_ao = jvp_p.bind(*primals, *ts, cfg=cfg, has_t=tuple(has_t))
    return ao, jnp.squeeze(t_ao, t_ao.ndim - 1 - _plane_rank(cfg))


ad.primitive_jvps[hdao_p] = _fwd_jvp


def _jvp_transpose(ct, z, n, m, p, off, w, px, tz, tn, tp, *, cfg, has_t):
    primals = (z, n, m, p, off, w, px)
    if any(ad.is_undefined_primal(x) for x in primals):
        raise HDAOError("hdao_native_jvp is linear in its tangents only")
    ts = (tz, tn, tp)
    lin = tuple(h and ad.is_undefined_primal(t) for t, h in zip(ts, has_t, strict=True))
    if type(ct) is ad.Zero or not any(lin):
        return [None] * _N_IN + [ad.Zero(t.aval) if li else None for t, li in zip(ts, lin,
                                                                                  strict=True)]
    # K tangents and a batch B? fold into one batch of B * K cotangents for the VJP kernel
    pr = _plane_rank(cfg)
    k = ct.shape[-1 - pr]
    inner = ct.ndim == pr + 2
    g = ct.reshape(-1, *ct.shape[-pr:])
    args = []
    for x, r in zip(primals, _ranks(cfg), strict=True):
        batched = r is not None and x.ndim == r + 1
        args.append(jnp.repeat(x, k, axis=0) if batched and k > 1 else x)
    if not inner:  # a K-only batch: the primals stay shared
        args = list(primals)
    outs = vjp_p.bind(*args, g, cfg=cfg, need=lin)
    result = [None] * _N_IN
    for t, li, o, r in zip(ts, lin, outs, _T_RANKS, strict=True):
        if not li:
            result.append(None)
            continue
        o = o.reshape(*(ct.shape[:-pr]), *o.shape[1:])  # (B?, K, ...)
        if inner and t.aval.ndim == r:  # a tangent shared by the batch: its cotangent sums
            o = o.sum(0)
        result.append(o.astype(t.aval.dtype))
    return result


ad.primitive_transposes[jvp_p] = _jvp_transpose


# --- batching ----------------------------------------------------------------------------------


def _merge(args, dims, ranks):
    """The vmapped axis of every mapped operand to the front, merged with the batch dim the
    operands already carry (nested vmaps); unmapped operands without one stay shared.
    Returns the new operands, the vmapped size and the inner batch size (or None)."""
    size = next(a.shape[d] for a, d in zip(args, dims, strict=True) if d is not None)
    own = [r is not None and a.ndim - (d is not None) == r + 1
           for a, d, r in zip(args, dims, ranks, strict=True)]
    moved = [a if d is None else jnp.moveaxis(a, d, 0) for a, d in zip(args, dims, strict=True)]
    sizes = {a.shape[int(d is not None)] for a, d, o in zip(moved, dims, own, strict=True) if o}
    b = sizes.pop() if sizes else None
    out = []
    for a, d, r, o in zip(moved, dims, ranks, own, strict=True):
        if r is None or (d is None and not o):
            out.append(a)  # never batched, or shared by every item
            continue
        if d is None:
            a = jnp.broadcast_to(a, (size, *a.shape))
        if b is not None:
            if not o:
                a = jnp.broadcast_to(a[:, None], (size, b, *a.shape[1:]))
            a = a.reshape(size * b, *a.shape[2:])
        out.append(a)
    return out, size, b


def _split(x, size, b):
    return x if b is None else x.reshape(size, b, *x.shape[1:])


def _per_item(bind, args, dims, ranks):
    """vmap of operands the kernel takes unbatched (the recipe, an absent input's placeholder):
    one call per item, in order. They arrive batched when a batched select picks between two
    copies of one closure, as a vmapped solver's accept/reject step does; values may differ."""
    if all(d is None for d, r in zip(dims, ranks, strict=True) if r is None):
        return None
    mapped = [i for i, d in enumerate(dims) if d is not None]

    def item(xs):
        ops = list(args)
        for i, x in zip(mapped, xs, strict=True):
            ops[i] = x
        return bind(*ops)

    return jax.lax.map(item, [jnp.moveaxis(args[i], dims[i], 0) for i in mapped])


def _fwd_batch(args, dims, *, cfg):
    ranks = _ranks(cfg)
    out = _per_item(functools.partial(hdao_p.bind, cfg=cfg), args, dims, ranks)
    if out is not None:
        return out, 0
    ops, size, b = _merge(args, dims, ranks)
    return _split(hdao_p.bind(*ops, cfg=cfg), size, b), 0


def _vjp_batch(args, dims, *, cfg, need):
    pr = _plane_rank(cfg)
    out = _per_item(functools.partial(vjp_p.bind, cfg=cfg, need=need), args, dims,
                    (*_ranks(cfg), pr))
    if out is not None:
        return list(out), [0] * len(out)
    ops, size, b = _merge(args, dims, (*_ranks(cfg), pr))
    if ops[_N_IN].ndim == pr:  # the kernel reads a dense cotangent per item
        ops[_N_IN] = jnp.broadcast_to(ops[_N_IN], (size * (b or 1), *ops[_N_IN].shape))
    outs = vjp_p.bind(*ops, cfg=cfg, need=need)
    return ([_split(o, size, b) if nd else o for o, nd in zip(outs, need, strict=True)],
            [0 if nd else None for nd in need])


def _jvp_batch(args, dims, *, cfg, has_t):
    t_ranks = tuple(r if h else None for r, h in zip(_T_RANKS, has_t, strict=True))
    ranks = (*_ranks(cfg), *t_ranks)
    out = _per_item(functools.partial(jvp_p.bind, cfg=cfg, has_t=has_t), args, dims, ranks)
    if out is not None:
        return out, 0
    if any(d is not None for d in dims[:_N_IN]):
        ops, size, b = _merge(args, dims, ranks)
        return _split(jvp_p.bind(*ops, cfg=cfg, has_t=has_t), size, b), 0
    # only tangents are mapped (jacfwd): the vmapped axis joins the K tangents of one call
    size = next(a.shape[d] for a, d in zip(args, dims, strict=True) if d is not None)
    b = _batch([jax.ShapeDtypeStruct(a.shape if d is None else tuple(np.delete(a.shape, d)),
                                     a.dtype) for a, d in zip(args, dims, strict=True)], ranks)
    ts = list(args[_N_IN:])
    for i, (t, d, r) in enumerate(zip(ts, dims[_N_IN:], t_ranks, strict=True)):
        if r is None:
            continue
        kpos = int((t.ndim - (d is not None)) == r + 1)  # K follows the tangent's own batch
        if d is None:
            t = jnp.broadcast_to(jnp.expand_dims(t, kpos),
                                 (*t.shape[:kpos], size, *t.shape[kpos:]))
        else:
            t = jnp.moveaxis(t, d, kpos)
        ts[i] = t.reshape(*t.shape[:kpos], size * t.shape[kpos + 1], *t.shape[kpos + 2:])
    out = jvp_p.bind(*args[:_N_IN], *ts, cfg=cfg, has_t=has_t)
    kpos = int(b is not None)
    out = out.reshape(*out.shape[:kpos], size, -1, *out.shape[kpos + 1:])
    return out, kpos


batching.primitive_batchers[hdao_p] = _fwd_batch
batching.primitive_batchers[jvp_p] = _jvp_batch
batching.primitive_batchers[vjp_p] = _vjp_batch


# --- second order: the compiled path on the same operands --------------------------------------


class _Recipe(NamedTuple):
    """The parts of `hdao_diff._pattern.Recipe` the compiled path reads, from operands."""

    gathers: jax.Array
    weights: jax.Array
    total: float
    pad: int


def _compiled_item(cfg: CallStatics, z, n, m, p, off, w, px):
    """One unbatched item through the compiled path (`_compiled`): the primitives' meaning."""
    rec = _Recipe(gathers=off, weights=w, total=cfg.total, pad=cfg.pad)
    ao = _kernel.ao_definition(
        _ops, z, rec, p[0], p[1], p[2],
        normals=n if cfg.normals else None,
        normal_scale=p[3] if cfg.normals else None,
        accept_angle=p[4] if cfg.normals else None,
        mask=m if cfg.mask else None,
        temperature=p[5] if cfg.soft else None,
        gather_loop=_compiled.gather_loop,
    )
    return _ops.at_pixels(ao, px) if cfg.pixels else ao


def _items(fn, args, ranks):
    """fn over the batch the operands carry (vmap over the batched ones), else fn itself."""
    axes = [0 if r is not None and a.ndim == r + 1 else None
            for a, r in zip(args, ranks, strict=True)]
    if all(ax is None for ax in axes):
        return fn(*args)
    return jax.vmap(fn, in_axes=axes)(*args)


def _jvp_compiled(*args, cfg, has_t):
    primals, ts = args[:_N_IN], args[_N_IN:]

    def one(z, n, m, p, off, w, px, tz, tn, tp):
        def f(z, n, p):
            return _compiled_item(cfg, z, n, m, p, off, w, px)

        def tangent(tz, tn, tp):
            zeros = [jnp.zeros_like(x) for x in (z, n, p)]
            tt = [t if h else zz for t, h, zz in zip((tz, tn, tp), has_t, zeros, strict=True)]
            return jax.jvp(f, (z, n, p), tuple(tt))[1]

        return jax.vmap(tangent, in_axes=[0 if h else None for h in has_t])(tz, tn, tp)

    ranks = (*_ranks(cfg), *(r if h else None for r, h in zip(_T_RANKS, has_t, strict=True)))
    return _items(one, (*primals, *ts), ranks)


def _vjp_compiled(*args, cfg, need):
    def one(z, n, m, p, off, w, px, g):
        _, pull = jax.vjp(lambda z, n, p: _compiled_item(cfg, z, n, m, p, off, w, px), z, n, p)
        gz, gn, gp = pull(g)
        gp = gp.at[5].set(0.0)  # the VJP kernel's temperature entry
        return tuple(x if nd else jnp.zeros((0,), z.dtype)
                     for x, nd in zip((gz, gn, gp), need, strict=True))

    outs = _items(one, args, (*_ranks(cfg), _plane_rank(cfg)))
    return [o if nd else jnp.zeros((0,), args[0].dtype) for o, nd in zip(outs, need,
                                                                            strict=True)]


def _second_order(fallback):
    def rule(primals, tangents, **params):
        tangents = [ad.instantiate_zeros(t) if jnp.issubdtype(x.dtype, jnp.floating) else None
                    for x, t in zip(primals, tangents, strict=True)]
        fl = [i for i, t in enumerate(tangents) if t is not None]

        def f(*xs):
            full = list(primals)
            for i, x in zip(fl, xs, strict=True):
                full[i] = x
            return fallback(*full, **params)

        return jax.jvp(f, [primals[i] for i in fl], [tangents[i] for i in fl])

    return rule


ad.primitive_jvps[jvp_p] = _second_order(_jvp_compiled)
ad.primitive_jvps[vjp_p] = _second_order(_vjp_compiled)


# --- the entry the front-end calls -------------------------------------------------------------


@jax.custom_jvp
def _constant(t):
    return t


@functools.partial(_constant.defjvp, symbolic_zeros=True)
def _constant_jvp(primals, tangents):
    if not isinstance(tangents[0], SymbolicZero):
        raise HDAOError("temperature: the native kernel has no derivative with respect to the "
                        "temperature; use kernel='compiled' to differentiate through it")
    return primals[0], tangents[0]


def hdao(z, rec, reject, accept, intensity, *, normals=None, normal_scale=None,
         accept_angle=None, mask=None, temperature=None, pixels=None):
    """`_kernel.ao_definition`'s arguments (after the front-end's checks), on the native kernel:
    the AO (H, W), or (N,) evaluated at the flat indices `pixels` (N,) only."""
    _register()
    if pixels is not None and z.shape[-2] * z.shape[-1] > np.iinfo(np.int32).max:
        raise ShapeError("pixels: the native kernel under JAX takes int32 indices, so images "
                         f"of at most {np.iinfo(np.int32).max} pixels, got {z.shape[-2:]}")
    dt = z.dtype
    soft = temperature is not None
    t = _constant(jnp.asarray(temperature, dt)) if soft else 0.0
    params = [reject, accept, intensity, normal_scale if normals is not None else 0.0,
              accept_angle if normals is not None else 0.0, t]
    p = jnp.stack([jnp.asarray(x, dt).reshape(()) for x in params])
    cfg = CallStatics(total=float(rec.total), pad=int(rec.pad), soft=soft,
                 normals=normals is not None, mask=mask is not None, pixels=pixels is not None)
    return hdao_p.bind(
        z,
        jnp.zeros((0,), dt) if normals is None else normals,
        jnp.zeros((0,), bool) if mask is None else mask,
        p,
        jnp.asarray(rec.gathers, dtype=jnp.int32),
        jnp.asarray(rec.weights, dtype=dt),
        jnp.zeros((0,), jnp.int32) if pixels is None else jnp.asarray(pixels, jnp.int32),
        cfg=cfg,
    )
