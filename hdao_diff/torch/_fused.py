"""The fast torch path: the gather loop as a custom autograd Function that recomputes per gather.

The shared kernel (`hdao_diff._kernel`) keeps everything around the gather loop (padding, normal
normalisation and gate, finish); this module replaces only the loop, through the kernel's
`gather_loop` hook. Plain autograd would keep every sigmoid of every lane (~GBs at 1024x768);
here the forward keeps only its inputs and the backward recomputes gather by gather, with the
derivative of the soft valley test written out (sigmoid' = s (1 - s)). Its scatter to the sample
texels lands in the padded gradient buffer; the replicate pad's own backward (autograd, outside)
folds the border back.

One gather is one function of symbolic offsets, compiled once by torch.compile (inductor) for
every gather, quality and image size: the unrolled 20-gather graph fuses better but compiles in
about a minute per (quality, mode), the per-gather one in seconds. `HDAO_TORCH_COMPILE` picks:
`auto` (default: compile for images of at least `COMPILE_MIN_PIXELS`, where it pays), `1`
(always), `0` (never: the same functions run eagerly, still memory-lean).

Forward mode (torch.func.jvp, forward_ad) has its own hand-written rule, per gather and eager.
Double backward (create_graph=True, e.g. gradgradcheck) falls back to the plain kernel's loop
under autograd: differentiable, but without the memory savings. Hard mode has zero derivatives
and builds no graph at all.
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F

from .. import _kernel
from .._pattern import LANES, Recipe
from . import _ops

#: Images smaller than this run eagerly under "auto": kernel launches, not arithmetic, dominate.
COMPILE_MIN_PIXELS = 128 * 128
# Offsets reach the compiled functions shifted by BIAS: dynamo specialises the ints 0 and 1,
# which would compile separate copies for the gathers whose offsets are 0 or 1.
_BIAS = 1 << 12


def _win(x, p, dx, dy, h, w):
    return x[..., p + dy : p + dy + h, p + dx : p + dx + w]


def _fwd_gather(occ, zc, zp, fp, znc, znp, a, r, ia, ir, wts, bx, by, p):
    """occ + this gather's weighted valleys; hard when ia is None. Offsets carry `_BIAS`."""
    rx, ry = bx - _BIAS, by - _BIAS
    h, w = zc.shape[-2], zc.shape[-1]

    def pas(d):
        if ia is None:
            return ((d > a) & (d < r)).to(d.dtype)
        return torch.sigmoid((d - a) * ia) * torch.sigmoid((r - d) * ir)

    for i, (lx, ly) in enumerate(LANES):
        oa, ob = (rx + lx, ry + ly), (-rx - lx, -ry - ly)
        v = pas(zc - _win(zp, p, *oa, h, w)) * pas(zc - _win(zp, p, *ob, h, w))
        if znp is not None:
            v = v + pas(znc - _win(znp, p, *oa, h, w)) * pas(znc - _win(znp, p, *ob, h, w))
        occ = occ + v * (_win(fp, p, *oa, h, w) * _win(fp, p, *ob, h, w)) * wts[i]
    return occ


def _pair_grads(c, dA, dB, a, r, ia, ir):
    """One soft twin pair's derivatives, for upstream weight c (G * fin * fin * weight).

    P(d) = s1 s2, s1 = sigmoid((d - a) ia), s2 = sigmoid((r - d) ir); the pair is P(dA) P(dB).
    Returns d/d(dA), d/d(dB) and the per-pixel integrands of d/da, d/dr, d/dia, d/dir.
    """
    s1a, s2a = torch.sigmoid((dA - a) * ia), torch.sigmoid((r - dA) * ir)
    s1b, s2b = torch.sigmoid((dB - a) * ia), torch.sigmoid((r - dB) * ir)
    cv = c * (s1a * s2a) * (s1b * s2b)
    q1a, q2a, q1b, q2b = 1.0 - s1a, 1.0 - s2a, 1.0 - s1b, 1.0 - s2b
    gA = cv * (q1a * ia - q2a * ir)
    gB = cv * (q1b * ia - q2b * ir)
    g_a = cv * (q1a + q1b)  # times -ia
    g_r = cv * (q2a + q2b)  # times ir
    g_ia = cv * (q1a * (dA - a) + q1b * (dB - a))
    g_ir = cv * (q2a * (r - dA) + q2b * (r - dB))
    return gA, gB, g_a, g_r, g_ia, g_ir


def _shift(x, p, dx, dy):
    """x placed in the padded frame at offset (dx, dy), zeros elsewhere: the scatter of a lane's
    sample grads, as one fused pointwise op rather than a strided in-place add per lane."""
    return F.pad(x, (p + dx, p - dx, p + dy, p - dy))


def _bwd_gather(G, gzc, gznc, acc, gzp, gznp, zc, zp, fp, znc, znp, a, r, ia, ir, wts, bx, by, p):
    """One soft gather's backward, accumulated: grads of the centre planes (gzc, gznc), of the
    padded sample planes (gzp, gznp; the scatter to p + o) and per-pixel integrands of the
    parameter grads (acc: (4, ...) for a, r, ia, ir, summed once at the end)."""
    rx, ry = bx - _BIAS, by - _BIAS
    h, w = zc.shape[-2], zc.shape[-1]
    s_a = s_r = s_ia = s_ir = 0.0
    for i, (lx, ly) in enumerate(LANES):
        oa, ob = (rx + lx, ry + ly), (-rx - lx, -ry - ly)
        c = G * (_win(fp, p, *oa, h, w) * _win(fp, p, *ob, h, w)) * wts[i]
        dA, dB = zc - _win(zp, p, *oa, h, w), zc - _win(zp, p, *ob, h, w)
        gA, gB, g_a, g_r, g_ia, g_ir = _pair_grads(c, dA, dB, a, r, ia, ir)
        gzc = gzc + (gA + gB)
        gzp = gzp - _shift(gA, p, *oa) - _shift(gB, p, *ob)
        s_a, s_r, s_ia, s_ir = s_a + g_a, s_r + g_r, s_ia + g_ia, s_ir + g_ir
        if znp is not None:
            dA, dB = znc - _win(znp, p, *oa, h, w), znc - _win(znp, p, *ob, h, w)
            gA, gB, g_a, g_r, g_ia, g_ir = _pair_grads(c, dA, dB, a, r, ia, ir)
            gznc = gznc + (gA + gB)
            gznp = gznp - _shift(gA, p, *oa) - _shift(gB, p, *ob)
            s_a, s_r, s_ia, s_ir = s_a + g_a, s_r + g_r, s_ia + g_ia, s_ir + g_ir
    acc = acc + torch.stack([-ia * s_a, ir * s_r, s_ia, s_ir])
    return gzc, gznc, acc, gzp, gznp


_compiled: dict[str, object] = {}


def _compile_mode() -> str:
    mode = os.environ.get("HDAO_TORCH_COMPILE", "auto").strip().lower()
    return mode if mode in ("0", "1") else "auto"


def _impl(name: str, fn, zc: torch.Tensor):
    """The compiled version of fn when the policy asks for it and inductor works, else fn."""
    mode = _compile_mode()
    if (
        mode == "0"
        or torch.compiler.is_compiling()  # inside a user's torch.compile: let dynamo inline fn
        or (mode == "auto" and zc.shape[-1] * zc.shape[-2] < COMPILE_MIN_PIXELS)
        or _compiled.get("broken")
    ):
        return fn
    if name not in _compiled:
        _compiled[name] = torch.compile(fn, dynamic=True, fullgraph=True)
    return _compiled[name]


def _forward(rec: Recipe, zc, zp, fp, znc, znp, a, r, ia, ir):
    """The summed gathers, no autograd graph. Inputs are detached: dynamo would read `.grad` of
    non-leaf inputs (a UserWarning) and the derivatives are this module's business anyway."""
    zc, zp, fp, znc, znp, a, r, ia, ir = (
        None if x is None else x.detach() for x in (zc, zp, fp, znc, znp, a, r, ia, ir)
    )
    occ = torch.zeros_like(zc)
    wts = torch.as_tensor(rec.weights, dtype=zc.dtype, device=zc.device)
    impl = _impl("fwd", _fwd_gather, zc)
    for g, (rx, ry) in enumerate(rec.gathers):
        args = (occ, zc, zp, fp, znc, znp, a, r, ia, ir, wts[g], rx + _BIAS, ry + _BIAS, rec.pad)
        occ = _run(impl, _fwd_gather, args)
    return occ


def _run(impl, fn, args):
    if impl is fn:
        return fn(*args)
    try:
        return impl(*args)
    except Exception as exc:  # e.g. no C++ toolchain: the eager function gives the same values
        _compiled["broken"] = exc
        return fn(*args)


def _jvp_gather(t, zc, zp, fp, znc, znp, a, r, ia, ir, tzc, tzp, tznc, tznp, tpar, wts, rx, ry, p):
    """t + this soft gather's tangent, for tangents of the planes and tpar = (a, r, ia, ir)."""
    h, w = zc.shape[-2], zc.shape[-1]

    def tg(x):  # an absent tangent is zero
        return 0.0 if x is None else x

    ta, tr, tia, tir = (tg(x) for x in tpar)
    for i, (lx, ly) in enumerate(LANES):
        oa, ob = (rx + lx, ry + ly), (-rx - lx, -ry - ly)
        c = (_win(fp, p, *oa, h, w) * _win(fp, p, *ob, h, w)) * wts[i]
        paths = [(zc, zp, tzc, tzp)]
        if znp is not None:
            paths.append((znc, znp, tznc, tznp))
        for cen, img, tc, ti in paths:
            dA, dB = cen - _win(img, p, *oa, h, w), cen - _win(img, p, *ob, h, w)
            gA, gB, g_a, g_r, g_ia, g_ir = _pair_grads(c, dA, dB, a, r, ia, ir)
            tA = tg(tc) - (0.0 if ti is None else _win(ti, p, *oa, h, w))
            tB = tg(tc) - (0.0 if ti is None else _win(ti, p, *ob, h, w))
            t = t + gA * tA + gB * tB + g_a * (-ia * ta) + g_r * (ir * tr) + g_ia * tia + g_ir * tir
    return t


class _Gathers(torch.autograd.Function):
    """occ = sum of the soft gathers; saves only its inputs, recomputes in backward and jvp."""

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
        rec = ctx.rec
        zc, zp, fp, znc, znp, a, r, ia, ir = ctx.saved_tensors
        wts = torch.as_tensor(rec.weights, dtype=zc.dtype, device=zc.device)
        t = torch.zeros_like(zc)
        for g, (rx, ry) in enumerate(rec.gathers):
            t = _jvp_gather(t, zc, zp, fp, znc, znp, a, r, ia, ir, tzc, tzp, tznc, tznp,
                            (ta, tr, tia, tir), wts[g], rx, ry, rec.pad)
        return t

    @staticmethod
    def backward(ctx, G):
        rec = ctx.rec
        zc, zp, fp, znc, znp, a, r, ia, ir = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph: differentiate the plain loop instead
            return (None, *_plain_backward(rec, G, zc, zp, fp, znc, znp, a, r, ia, ir))
        G = G.contiguous()
        zc, zp, fp, znc, znp, a, r, ia, ir = (
            None if x is None else x.detach() for x in (zc, zp, fp, znc, znp, a, r, ia, ir)
        )
        nrm = znp is not None
        st = [torch.zeros_like(zc), torch.zeros_like(znc) if nrm else None,
              torch.zeros((4, *zc.shape), dtype=zc.dtype, device=zc.device),
              torch.zeros_like(zp), torch.zeros_like(znp) if nrm else None]
        wts = torch.as_tensor(rec.weights, dtype=zc.dtype, device=zc.device)
        impl = _impl("bwd", _bwd_gather, zc)
        for g, (rx, ry) in enumerate(rec.gathers):
            args = (zc, zp, fp, znc, znp, a, r, ia, ir, wts[g], rx + _BIAS, ry + _BIAS, rec.pad)
            st = list(_run(impl, _bwd_gather, (G, *st, *args)))
        g_zc, g_znc, acc, g_zp, g_znp = st
        sums = acc.reshape(4, -1).sum(-1)
        grads = [g_zc, g_zp, None, g_znc, g_znp, *sums.unbind()]
        need = ctx.needs_input_grad[1:]
        return (None, *[gr if n else None for gr, n in zip(grads, need, strict=True)])


def _plain_backward(rec, G, zc, zp, fp, znc, znp, a, r, ia, ir):
    """Double-backward route: the shared kernel's loop under autograd, with create_graph."""
    inputs = (zc, zp, fp, znc, znp, a, r, ia, ir)
    pl = _kernel.Planes(h=zc.shape[-2], w=zc.shape[-1], pad=rec.pad, zc=zc, z_pad=zp,
                        fin_pad=fp, zn_c=znc, zn_pad=znp)
    occ = 0.0
    for g, (rx, ry) in enumerate(rec.gathers):
        occ = occ + _kernel.gather_term(_ops, pl, rx, ry, rec.weights[g], a, r, (ia, ir))
    idx = [i for i, x in enumerate(inputs) if isinstance(x, torch.Tensor) and x.requires_grad]
    got = torch.autograd.grad(occ, [inputs[i] for i in idx], G, create_graph=True,
                              allow_unused=True)
    out = [None] * len(inputs)
    for i, gr in zip(idx, got, strict=True):
        out[i] = gr
    return out


def gather_loop(ops, pl: _kernel.Planes, rec: Recipe, accept, reject, soft):
    """The kernel's `gather_loop` hook: the summed gather terms, fast and memory-lean."""
    if torch.compiler.is_compiling():
        # Under torch.compile the caller's graph is traced whole: dynamo cannot trace an
        # autograd.Function with a custom jvp, and inductor fuses the plain loop itself.
        return _kernel.plain_gather_loop(ops, pl, rec, accept, reject, soft)
    ia, ir = soft if soft is not None else (None, None)
    args = (pl.zc, pl.z_pad, pl.fin_pad, pl.zn_c, pl.zn_pad, accept, reject, ia, ir)
    if soft is None:  # the hard test has zero derivatives: no graph, no tangents
        args = tuple(x.detach() if isinstance(x, torch.Tensor) else x for x in args)
        with torch.no_grad():
            return _forward(rec, *args)
    return _Gathers.apply(rec, *args)
