"""The fast torch path: the gather loop as a custom autograd Function that recomputes per gather.

The shared kernel (`hdao_diff._kernel`) keeps everything around the gather loop (padding, normal
normalisation and gate, finish); this module replaces only the loop, through the kernel's
`gather_loop` hook. Plain autograd would keep every sigmoid of every lane for the backward;
here the forward keeps only its inputs and the backward recomputes gather by gather, with the
derivative of the soft valley test written out (`_kernel.pair_grads`). Its scatter to the
sample texels lands in the padded gradient buffer; the replicate pad's own backward (autograd,
outside) folds the border back.

Two choices keep it cheap on a CPU (docs/performance.md compares the alternatives):
- the soft pair is evaluated in closed form without subnormal numbers (`_kernel.pair_value`):
  the sigmoids of far-off samples underflow through the subnormal range, where every x86
  operation takes a slow microcode assist;
- every operand of a compiled gather is a 1-D slice of a flat, padded plane (`_FlatLayout`), so
  inductor runs each gather's backward as one fused loop instead of writing its
  intermediate planes to memory.

One gather is one function of symbolic offsets, compiled once by torch.compile (inductor) for
every gather, quality and image size: the unrolled 20-gather graph fuses better but takes far
longer to compile, once per (quality, mode). This is the "compiled" kernel
(`HDAO_KERNEL=compiled`, or "auto" on CUDA; see `hdao_diff._dispatch`): images of at least
`COMPILE_MIN_PIXELS` run compiled, where it pays; smaller ones run the same functions eagerly.
If inductor fails (e.g. no C++ toolchain), a warning says why and the eager functions run.

Forward mode (torch.func.jvp, forward_ad) has its own hand-written rule, per gather and eager.
With grad mode on in the backward (create_graph=True, every torch.func reverse transform) the
same closed-form backward runs eagerly on the saved tensors, so autograd and torch.func
differentiate it again (gradgradcheck, grad of grad, hessian). Every rule is torch operations,
so torch.func.vmap batches the Function (generate_vmap_rule); under torch.func the compiled
functions give way to the eager ones. Hard mode has zero derivatives and builds no graph.
"""

from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F

from .. import _kernel
from .._pattern import Recipe
from . import _inputs, _ops

#: Images smaller than this run eagerly: kernel launches, not arithmetic, dominate.
COMPILE_MIN_PIXELS = 128 * 128
# Offsets reach the compiled functions shifted by BIAS: dynamo specialises the ints 0 and 1,
# which would compile separate copies for the gathers whose offsets are 0 or 1.
_BIAS = 1 << 12


class _FlatLayout:
    """Flat views for the compiled gathers: every operand is a 1-D slice of a contiguous array.

    With 2-D windows of the padded planes, inductor gives the window reads a row-by-row loop and
    the contiguous planes a flat one, cannot fuse the two and writes every shared intermediate
    of the backward to memory (many planes per gather). Flattened, a window at offset (dx, dy) is
    the slice at `_start(p, wp, dx, dy)` of the padded plane, flattened and padded by p at both
    ends. The domain is the h rows of the padded frame, border columns included: those pixels
    read neighbouring rows' texels (finite), and their upstream gradient is 0.
    """

    def __init__(self, p: int, h: int, w: int):
        self.p, self.h, self.w, self.wp, self.hp = p, h, w, w + 2 * p, h + 2 * p
        self.n = h * self.wp

    def centre(self, x_pad):  # the domain's values of a padded plane, flat
        return x_pad[..., self.p : self.p + self.h, :].reshape(*x_pad.shape[:-2], self.n)

    def ext(self, x_pad):  # a padded plane, flat, with p more at both ends
        return F.pad(x_pad.reshape(*x_pad.shape[:-2], self.hp * self.wp), (self.p, self.p))

    def image(self, x_dom):  # domain -> (..., h, w)
        return x_dom.reshape(*x_dom.shape[:-1], self.h, self.wp)[..., self.p : self.p + self.w]

    def to_domain(self, x):  # (..., h, w) -> domain, zero border columns
        return F.pad(x, (self.p, self.p)).reshape(*x.shape[:-2], self.n)

    def padded(self, x_ext):  # ext -> (..., h + 2p, w + 2p)
        core = x_ext[..., self.p : self.p + self.hp * self.wp]
        return core.reshape(*x_ext.shape[:-1], self.hp, self.wp)


def _start(p, wp, dx, dy):
    return p + (p + dy) * wp + dx


def _reader(p, wp, n):
    """`read(x_ext, dx, dy)` for `_kernel.gather_lanes`: the domain shifted by (dx, dy), read from
    a flat padded plane (`_FlatLayout.ext`)."""

    def read(x_ext, dx, dy):
        start = _start(p, wp, dx, dy)
        return x_ext[..., start : start + n]

    return read


def _fwd_gather(occ, zc, zp, fp, znc, znp, a, r, ia, ir, wts, bx, by, p, wp, cut):
    """occ + this gather's weighted valleys, on flat frames (see `_FlatLayout`); hard when ia is
    None. Offsets carry `_BIAS`."""

    def soft(cen, sa, sb):
        return _kernel.pair_value(_ops, cen - sa, cen - sb, a, r, ia, ir, cut)

    pair = _kernel.twin_pass(_ops, a, r, None) if ia is None else soft
    paths = _kernel.depth_paths(zc, zp, znc, znp)
    return _kernel.gather_sum(_reader(p, wp, zc.shape[-1]), fp, paths, bx - _BIAS, by - _BIAS,
                              wts, pair, occ)


def _bwd_gather(G, gzc, gznc, acc, gzp, gznp, zc, zp, fp, znc, znp, a, r, ia, ir, wts, bx, by, p,
                wp, cut):
    """One soft gather's backward on flat frames, accumulated: grads of the centre planes (gzc,
    gznc), of the sample frames (gzp, gznp: the scatter to each sample's texel, as one padded
    view per lane and side) and of the parameters a, r, ia, ir (acc, summed here; None when
    no parameter needs a gradient, and then their terms are not computed)."""
    rx, ry = bx - _BIAS, by - _BIAS
    n, ln = zc.shape[-1], zp.shape[-1]
    s_a = s_r = s_ia = s_ir = 0.0

    def scatter(g, dx, dy):
        # g placed at the sample's texels, zeros elsewhere: one fused pointwise op rather than
        # a strided in-place add per lane and side
        start = _start(p, wp, dx, dy)
        return F.pad(g, (start, ln - start - n))

    outs = [[gzc, gzp], [gznc, gznp]]
    lanes = _kernel.gather_lanes(_reader(p, wp, n), fp, _kernel.depth_paths(zc, zp, znc, znp),
                                 rx, ry, wts)
    for oa, ob, c, samples in lanes:
        gc = G * c
        for k, (cen, sa, sb) in enumerate(samples):
            dA, dB = cen - sa, cen - sb
            _, gA, gB, g_a, g_r, g_ia, g_ir = _kernel.pair_grads(_ops, gc, dA, dB, a, r, ia, ir,
                                                                 cut)
            outs[k][0] = outs[k][0] + (gA + gB)
            outs[k][1] = outs[k][1] - scatter(gA, *oa) - scatter(gB, *ob)
            s_a, s_r, s_ia, s_ir = s_a + g_a, s_r + g_r, s_ia + g_ia, s_ir + g_ir
    if acc is not None:
        acc = acc + torch.stack([-ia * s_a.sum(-1), ir * s_r.sum(-1), s_ia.sum(-1), s_ir.sum(-1)])
    (gzc, gzp), (gznc, gznp) = outs
    return gzc, gznc, acc, gzp, gznp


_compiled_fns: dict[str, object] = {}


def _impl(name: str, fn, zc: torch.Tensor, *more: torch.Tensor):
    """The compiled version of fn for large images while inductor works, else fn."""
    if (
        torch.compiler.is_compiling()  # inside a user's torch.compile: let dynamo inline fn
        or _inputs.transformed(zc, *more)  # torch.func's wrapped tensors: the eager ops batch them
        or zc.shape[-1] * zc.shape[-2] < COMPILE_MIN_PIXELS
        or _compiled_fns.get("broken")
    ):
        return fn
    if name not in _compiled_fns:
        _compiled_fns[name] = torch.compile(fn, dynamic=True, fullgraph=True)
    return _compiled_fns[name]


def _flat_inputs(rec: Recipe, zc, zp, fp, znc, znp):
    """The frame and the flat operands of the compiled gathers: centres on the domain, sample
    planes as ext (a zero-padding pad never reaches the result: see `_FlatLayout`)."""
    fr = _FlatLayout(rec.pad, zc.shape[-2], zc.shape[-1])
    nrm = znp is not None
    return fr, (fr.centre(zp), fr.ext(zp), fr.ext(fp),
                fr.centre(znp) if nrm else None, fr.ext(znp) if nrm else None)


def _forward(rec: Recipe, zc, zp, fp, znc, znp, a, r, ia, ir):
    """The summed gathers, no autograd graph. Inputs are detached: dynamo would read `.grad` of
    non-leaf inputs (a UserWarning) and the derivatives are this module's business anyway."""
    zc, zp, fp, znc, znp, a, r, ia, ir = (
        None if x is None else x.detach() for x in (zc, zp, fp, znc, znp, a, r, ia, ir)
    )
    fr, planes = _flat_inputs(rec, zc, zp, fp, znc, znp)
    occ = torch.zeros_like(planes[0])
    wts = torch.as_tensor(rec.weights, dtype=zc.dtype, device=zc.device)
    impl = _impl("fwd", _fwd_gather, zc)
    cut = _kernel.cutoff(_ops, zc)
    for g, (rx, ry) in enumerate(rec.gathers):
        args = (occ, *planes, a, r, ia, ir, wts[g], rx + _BIAS, ry + _BIAS, fr.p, fr.wp, cut)
        occ = _run(impl, _fwd_gather, args)
    return fr.image(occ).contiguous()


def _run(impl, fn, args):
    if impl is fn:
        return fn(*args)
    try:
        return impl(*args)
    except Exception as exc:  # e.g. no C++ toolchain: the eager function gives the same values
        _compiled_fns["broken"] = exc
        warnings.warn(f"hdao_diff: torch.compile of the fast path failed ({type(exc).__name__}: "
                      f"{exc}); its functions run eagerly from now on in this process (slower; "
                      "kernel='native' needs no compiler)", RuntimeWarning, stacklevel=2)
        return fn(*args)


def _jvp_gather(t, zc, zp, fp, znc, znp, a, r, ia, ir, tzc, tzp, tznc, tznp, tpar, wts, rx, ry, p,
                cut):
    """t + this soft gather's tangent, for tangents of the planes and tpar = (a, r, ia, ir)."""

    def tg(x):  # an absent tangent is zero
        return 0.0 if x is None else x

    ta, tr, tia, tir = (tg(x) for x in tpar)
    read = _kernel.Planes.of(p, zc, zp, fp).read(_ops)
    tangents = ((tzc, tzp), (tznc, tznp))  # per depth path: of the centre, of the samples
    lanes = _kernel.gather_lanes(read, fp, _kernel.depth_paths(zc, zp, znc, znp), rx, ry, wts)
    for oa, ob, c, samples in lanes:
        for (cen, sa, sb), (tc, ti) in zip(samples, tangents[: len(samples)], strict=True):
            dA, dB = cen - sa, cen - sb
            _, gA, gB, g_a, g_r, g_ia, g_ir = _kernel.pair_grads(_ops, c, dA, dB, a, r, ia, ir, cut)
            tA, tB = _kernel.pair_tangents(read, tc, ti, oa, ob)
            t = t + gA * tA + gB * tB + g_a * (-ia * ta) + g_r * (ir * tr) + g_ia * tia + g_ir * tir
    return t


class _Gathers(torch.autograd.Function):
    """occ = sum of the soft gathers; saves only its inputs, recomputes in backward and jvp.
    Every staticmethod is torch operations only, so torch.func.vmap runs them batched
    (generate_vmap_rule)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(rec, zc, zp, fp, znc, znp, a, r, ia, ir):
        return _forward(rec, zc, zp, fp, znc, znp, a, r, ia, ir)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.rec = inputs[0]
        ctx.save_for_backward(*inputs[1:])
        ctx.save_for_forward(*inputs[1:])

    @staticmethod
    def jvp(ctx, _rec, tzc, tzp, _tfp, tznc, tznp, ta, tr, tia, tir):
        _inputs.forward_over_forward("compiled")
        rec = ctx.rec
        zc, zp, fp, znc, znp, a, r, ia, ir = ctx.saved_tensors
        wts = torch.as_tensor(rec.weights, dtype=zc.dtype, device=zc.device)
        t = torch.zeros_like(zc)
        for g, (rx, ry) in enumerate(rec.gathers):
            t = _jvp_gather(t, zc, zp, fp, znc, znp, a, r, ia, ir, tzc, tzp, tznc, tznp,
                            (ta, tr, tia, tir), wts[g], rx, ry, rec.pad, _kernel.cutoff(_ops, zc))
        return t

    @staticmethod
    def backward(ctx, G):
        # ctx.needs_input_grad, not requires_grad: torch.func's transforms wrap the saved
        # tensors, and only the former tells which gradients the caller asked for
        return (None, *_backward(ctx.rec, G, ctx.saved_tensors, ctx.needs_input_grad[1:]))


def _backward(rec: Recipe, G, saved, need):
    """The gradients of `_Gathers`' inputs (None where not needed) for the cotangent G.

    With grad mode off (a first-order backward) it runs on detached inputs, compiled on large
    images. With grad mode on (create_graph=True, and every reverse transform of torch.func,
    which records the backward for what may differentiate it next) the same arithmetic runs
    eagerly on the saved tensors themselves: the gradients are then differentiable functions
    of the inputs and of G, and a second derivative (gradgradcheck, grad of grad, hessian) is
    the derivative of this closed form, with no autograd call inside the backward."""
    live = torch.is_grad_enabled()
    if not live:
        G = G.detach()
        saved = [None if x is None else x.detach() for x in saved]
    zc, zp, fp, znc, znp, a, r, ia, ir = saved
    G = G.contiguous()
    fr, planes = _flat_inputs(rec, zc, zp, fp, znc, znp)
    zc_d, zp_e, _, znc_d, znp_e = planes
    nrm = znp is not None
    par = any(need[5:])  # a, r, ia, ir: else a depth-only backward, without their terms
    st = [torch.zeros_like(zc_d), torch.zeros_like(znc_d) if nrm else None,
          torch.zeros((4, *zc.shape[:-2]), dtype=zc.dtype, device=zc.device) if par else None,
          torch.zeros_like(zp_e), torch.zeros_like(znp_e) if nrm else None]
    wts = torch.as_tensor(rec.weights, dtype=zc.dtype, device=zc.device)
    impl = _bwd_gather if live else _impl("bwd", _bwd_gather, zc, G)
    cut = _kernel.cutoff(_ops, zc)
    G = fr.to_domain(G)
    for g, (rx, ry) in enumerate(rec.gathers):
        args = (*planes, a, r, ia, ir, wts[g], rx + _BIAS, ry + _BIAS, fr.p, fr.wp, cut)
        st = list(_run(impl, _bwd_gather, (G, *st, *args)))
    g_zc, g_znc, acc, g_zp, g_znp = st
    g_zc, g_zp = fr.image(g_zc), fr.padded(g_zp)
    if nrm:
        g_znc, g_znp = fr.image(g_znc), fr.padded(g_znp)
    sums = acc.reshape(4, -1).sum(-1).unbind() if par else (None,) * 4
    grads = [g_zc, g_zp, None, g_znc, g_znp, *sums]
    return [gr if n else None for gr, n in zip(grads, need, strict=True)]


def gather_loop(ops, pl: _kernel.Planes, rec: Recipe, accept, reject, soft):
    """The kernel's `gather_loop` hook: the summed gather terms, fast and memory-lean."""
    if torch.compiler.is_compiling():
        # Under torch.compile the caller's graph is traced whole: dynamo cannot trace an
        # autograd.Function with a custom jvp, and inductor fuses the plain loop itself.
        return _kernel.plain_gather_loop(ops, pl, rec, accept, reject, soft)
    ia, ir = soft if soft is not None else (None, None)
    args = (*pl.arrays(), accept, reject, ia, ir)
    if soft is None:  # the hard test has zero derivatives: no graph, no tangents
        args = tuple(x.detach() if isinstance(x, torch.Tensor) else x for x in args)
        with torch.no_grad():
            return _forward(rec, *args)
    return _Gathers.apply(rec, *args)
