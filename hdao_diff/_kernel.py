"""The HDAO operator, written once over a tiny array namespace (`ops`) that each backend supplies.

This is the definition both backends share: the gather loop, the valley tests (hard and soft),
the normal path and the normal rejection gate. Arrays are (..., H, W) (normals (..., 3, H, W));
the backends handle their own batching conventions and validation, and map these primitives:

    ops.pad(x, p)            clamp-to-edge padding of the last two dims by p texels
    ops.window(xp, p, dx, dy, h, w)   the (h, w) view of padded xp whose top-left is (dx, dy)
    ops.sigmoid, ops.where, ops.isfinite, ops.clip, ops.maximum, ops.sqrt, ops.abs
    ops.as_float(b, like)    bool -> float array of like's dtype
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ._effects import Effects
from ._params import GATE_CENTRE, soft_scales
from ._pattern import LANES, NORMAL_PAD, NORMAL_PAIRS, Recipe


def _csum(x):
    """Sum over axis -3, spelt out: XLA:CPU reduces a major axis ~500x slower than adding."""
    out = x[..., 0, :, :]
    for i in range(1, x.shape[-3]):
        out = out + x[..., i, :, :]
    return out


@dataclass
class Planes:
    """Padded inputs the gather loop reads from, built once per evaluation."""

    h: int
    w: int
    pad: int
    zc: Any  # centre Z with sky replaced by 0 (finite, so no inf - inf anywhere)
    z_pad: Any
    fin_pad: Any  # 1 where the texel is geometry, 0 on sky: sky samples never pass
    zn_c: Any = None  # normal-offset centre Z
    zn_pad: Any = None


def _pass(ops, d, accept, reject, soft):
    """accept < d < reject, hard (0/1) or as a product of two sigmoids."""
    if soft is None:
        return ops.as_float((d > accept) & (d < reject), d)
    inv_acc, inv_rej = soft
    return ops.sigmoid((d - accept) * inv_acc) * ops.sigmoid((reject - d) * inv_rej)


def gather_term(ops, pl: Planes, rx, ry, weights, accept, reject, soft):
    """Weighted valleys of one gather: the quad at r and its mirror, lanes x, y, z, w together.

    Lane (lx, ly) reads r + (lx, ly); its twin -(r + (lx, ly)) is lane (1 - lx, 1 - ly) of the
    mirrored quad whose top-left is -(r + (1, 1)). The lanes are a 4-tuple of views rather than a
    stacked array: stacking materialises copies, while views fuse into one loop (XLA, inductor).
    """
    h, w, p = pl.h, pl.w, pl.pad

    def lanes(x_pad):
        # The quad at r and its mirror at -(r + (1, 1)), lane by lane; each lane is one shifted
        # view of the padded image (no copy of the quad is made).
        a = [ops.window(x_pad, p, rx + lx, ry + ly, h, w) for lx, ly in LANES]
        b = [ops.window(x_pad, p, -rx - lx, -ry - ly, h, w) for lx, ly in LANES]
        return a, b

    fa, fb = lanes(pl.fin_pad)
    za, zb = lanes(pl.z_pad)
    if pl.zn_pad is not None:
        na, nb = lanes(pl.zn_pad)
    out = 0.0
    for i in range(len(LANES)):
        zc = pl.zc
        v = _pass(ops, zc - za[i], accept, reject, soft) * _pass(
            ops, zc - zb[i], accept, reject, soft
        )
        if pl.zn_pad is not None:
            znc = pl.zn_c
            v = v + _pass(ops, znc - na[i], accept, reject, soft) * _pass(
                ops, znc - nb[i], accept, reject, soft
            )
        out = out + v * (fa[i] * fb[i]) * weights[i]
    return out


def plain_gather_loop(ops, pl: Planes, rec: Recipe, accept, reject, soft):
    """The gather loop as plain Python over the recipe (the definition; autograd sees all)."""
    occ = 0.0
    for g, (rx, ry) in enumerate(rec.gathers):
        occ = occ + gather_term(ops, pl, rx, ry, rec.weights[g], accept, reject, soft)
    return occ


def normal_gate(ops, n, accept_angle, inv_angle, temperature):
    """The normal rejection multiplier f (0 on flat regions), from unit normals (..., 3, H, W)."""
    h, w = n.shape[-2], n.shape[-1]
    n_pad = ops.pad(n, NORMAL_PAD)
    s = 0.0
    for ox, oy in NORMAL_PAIRS:
        a = ops.window(n_pad, NORMAL_PAD, ox, oy, h, w)
        b = ops.window(n_pad, NORMAL_PAD, -ox - 1, -oy - 1, h, w)
        dot = _csum(a * b)
        if temperature is None:
            rejected = ops.as_float(~(dot > accept_angle), dot)
        else:
            rejected = 1.0 - ops.sigmoid((dot - accept_angle) * inv_angle)
        s = s + rejected * (1.0 - ops.abs(dot) / 4.0)
    f = 0.5 + s / 4.0
    if temperature is None:
        return ops.where(s > 0, f, 0.0)  # f <= 0.5 (s == 0): no occlusion
    return ops.sigmoid((s - GATE_CENTRE) / (GATE_CENTRE * temperature)) * f


def normalise(ops, normals):
    """n / |n|; a zero vector (no normal, e.g. sky) stays zero, with a finite gradient."""
    sq = _csum(normals * normals)
    return normals / ops.sqrt(ops.maximum(sq, 1e-30))[..., None, :, :]


def make_planes(ops, z, rec: Recipe, normals=None, normal_scale=None) -> Planes:
    fin = ops.isfinite(z)
    zf = ops.where(fin, z, 0.0)  # sky -> 0 before any arithmetic: no inf - inf, finite grads
    pl = Planes(
        h=z.shape[-2],
        w=z.shape[-1],
        pad=rec.pad,
        zc=zf,
        z_pad=ops.pad(zf, rec.pad),
        fin_pad=ops.pad(ops.as_float(fin, zf), rec.pad),
    )
    if normals is not None:
        zn = zf + normals[..., 2, :, :] * normal_scale
        pl.zn_c = zn
        pl.zn_pad = ops.pad(zn, rec.pad)
    return pl


def finish(ops, occ_sum, fin_c, mask, intensity, k_total):
    """AO = 1 - clamp(intensity * S / (k * total), 0, 1); sky and masked-out pixels get 1."""
    occ = ops.clip(occ_sum * (intensity / k_total), 0.0, 1.0)
    ao = 1.0 - occ
    keep = fin_c if mask is None else fin_c & mask
    return ops.where(keep, ao, 1.0)


def hdao_kernel(
    ops,
    z,
    rec: Recipe,
    reject,
    accept,
    intensity,
    *,
    normals=None,
    normal_scale=None,
    accept_angle=None,
    mask=None,
    temperature=None,
    gather_loop=None,
):
    """HDAO AO of camera-Z `z` (..., H, W). Parameters are scalars/0-d arrays of z's dtype.

    gather_loop(ops, planes, rec, accept, reject, soft) may replace the plain Python loop over
    gathers (JAX uses a checkpointed lax.scan); it must return the summed `gather_term`s.
    """
    soft = None
    inv_ang = None
    if temperature is not None:
        inv_acc, inv_rej, inv_ang = soft_scales(
            ops.xp, temperature, reject, accept, accept_angle if normals is not None else None
        )
        soft = (inv_acc, inv_rej)
    if normals is not None:
        normals = normalise(ops, normals)
    pl = make_planes(ops, z, rec, normals, normal_scale)
    occ = (gather_loop or plain_gather_loop)(ops, pl, rec, accept, reject, soft)
    if normals is not None:
        occ = occ * normal_gate(ops, normals, accept_angle, inv_ang, temperature)
    k = Effects(normals=normals is not None).normalisation
    return finish(ops, occ, ops.isfinite(z), mask, intensity, k * rec.total)
