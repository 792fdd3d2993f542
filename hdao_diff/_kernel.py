"""The HDAO operator, written once over a tiny array namespace (`ops`) that each backend supplies.

This is the definition both backends share: the gather loop, the valley tests (hard and soft),
the normal path and the normal rejection gate. Arrays are (..., H, W) (normals (..., 3, H, W));
the backends handle their own batching conventions and validation, and map these primitives:

    ops.pad(x, p)            clamp-to-edge padding of the last two dims by p texels
    ops.window(xp, p, dx, dy, h, w)   the (h, w) view of padded xp whose top-left is (dx, dy)
    ops.sigmoid, ops.exp, ops.where, ops.isfinite, ops.clip, ops.maximum, ops.sqrt, ops.abs
    ops.tiny(x)              the smallest normal number of x's dtype (a Python float)
    ops.as_float(b, like)    bool -> float array of like's dtype
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ._effects import Effects
from ._params import GATE_CENTRE, soft_scales
from ._pattern import LANES, NORMAL_PAD, NORMAL_PAIRS, Recipe


def _csum(x):
    """Sum over axis -3, spelt out: XLA:CPU reduces a major axis far slower than it adds."""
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

    @classmethod
    def of(cls, pad: int, zc, z_pad, fin_pad, zn_c=None, zn_pad=None) -> Planes:
        return cls(h=zc.shape[-2], w=zc.shape[-1], pad=pad, zc=zc, z_pad=z_pad,
                   fin_pad=fin_pad, zn_c=zn_c, zn_pad=zn_pad)

    def arrays(self) -> tuple:
        """(zc, z_pad, fin_pad, zn_c, zn_pad): what the fast gather loops take."""
        return (self.zc, self.z_pad, self.fin_pad, self.zn_c, self.zn_pad)

    def read(self, ops):
        """`read(x_pad, dx, dy)`: the (h, w) view of a padded plane at offset (dx, dy)."""
        return lambda x_pad, dx, dy: ops.window(x_pad, self.pad, dx, dy, self.h, self.w)


def depth_paths(zc, z_pad, zn_c=None, zn_pad=None) -> list:
    """The depth planes a gather tests, as (centre, padded samples): camera Z, then (with
    normals) the normal-offset Z."""
    return [(zc, z_pad)] if zn_pad is None else [(zc, z_pad), (zn_c, zn_pad)]


def gather_lanes(read, fin_pad, paths, rx, ry, weights):
    """The lanes of the gather whose quad is at r = (rx, ry): the one definition of its addressing.

    Lane (lx, ly) reads r + (lx, ly); its twin -(r + (lx, ly)) is lane (1 - lx, 1 - ly) of the
    mirrored quad whose top-left is -(r + (1, 1)). Yields per lane (oa, ob, c, samples): the
    offsets of the sample and of its twin, c = fin(oa) fin(ob) weight (0 when either is sky),
    and per depth path (`depth_paths`) samples[k] = (centre, sample, twin sample).
    `read(x_pad, dx, dy)` gives the shifted view of a padded plane: 2-D windows or slices of a
    flat frame. The lanes are views rather than a stacked array: stacking materialises copies,
    while views fuse into one loop (XLA, inductor). All views are taken before the arithmetic,
    plane by plane, which fixes the order autodiff sums the samples' cotangents in.
    """
    offsets = [((rx + lx, ry + ly), (-rx - lx, -ry - ly)) for lx, ly in LANES]

    def views(x_pad):
        return [read(x_pad, *oa) for oa, _ in offsets], [read(x_pad, *ob) for _, ob in offsets]

    fa, fb = views(fin_pad)
    sampled = [(cen, *views(img)) for cen, img in paths]
    for i, (oa, ob) in enumerate(offsets):
        c = (fa[i] * fb[i]) * weights[i]
        yield oa, ob, c, [(cen, sa[i], sb[i]) for cen, sa, sb in sampled]


def pair_tangents(read, t_centre, t_pad, oa, ob):
    """Tangents of a lane's (dA, dB) from those of the centre plane and of the padded samples
    (None: zero)."""
    tc = 0.0 if t_centre is None else t_centre
    if t_pad is None:
        return tc - 0.0, tc - 0.0
    return tc - read(t_pad, *oa), tc - read(t_pad, *ob)


def gather_sum(read, fin_pad, paths, rx, ry, weights, pair, acc=0.0):
    """acc + one gather's weighted valleys: per lane, c times the sum over depth paths of
    pair(centre, sample, twin sample)."""
    for _, _, c, samples in gather_lanes(read, fin_pad, paths, rx, ry, weights):
        v = pair(*samples[0])
        for s in samples[1:]:
            v = v + pair(*s)
        acc = acc + v * c
    return acc


def _pass(ops, d, accept, reject, soft):
    """accept < d < reject, hard (0/1) or as a product of two sigmoids."""
    if soft is None:
        return ops.as_float((d > accept) & (d < reject), d)
    inv_acc, inv_rej = soft
    return ops.sigmoid((d - accept) * inv_acc) * ops.sigmoid((reject - d) * inv_rej)


def twin_pass(ops, accept, reject, soft):
    """The valley test of a twin pair as the shader writes it: pass(c - a) * pass(c - b), for
    the centre c, the sample a and its twin b."""

    def pair(cen, sa, sb):
        return _pass(ops, cen - sa, accept, reject, soft) * _pass(ops, cen - sb, accept, reject,
                                                                  soft)

    return pair


def gather_term(ops, pl: Planes, rx, ry, weights, accept, reject, soft):
    """Weighted valleys of one gather: the quad at r and its mirror, lanes x, y, z, w together."""
    paths = depth_paths(pl.zc, pl.z_pad, pl.zn_c, pl.zn_pad)
    return gather_sum(pl.read(ops), pl.fin_pad, paths, rx, ry, weights,
                      twin_pass(ops, accept, reject, soft))


# --- The soft twin pair in closed form: the fast paths' forward and derivative arithmetic ----
# The same function as `_pass(da) * _pass(db)`, up to rounding and terms below `cutoff`.


def cutoff(ops, like) -> float:
    """Valley terms below this are dropped (set to exactly 0): the cube root of the smallest
    normal number of like's dtype, so the pair value v, the e's and q's are never subnormal, nor
    are products of two of them (an upstream weight that is itself tiny can still make one).
    (2.3e-13 in float32, far below its resolution of an AO sum; 2.8e-103 in float64.)
    The derivative of a dropped term, at most cutoff / temperature-width, is dropped with it."""
    return ops.tiny(like) ** (1.0 / 3.0)


def _denoms(ops, d, a, r, ia, ir, lim, grads=True):
    """One sample's e1 = exp(-(d - a) ia), e2 = exp(-(r - d) ir) and the soft test's
    denominators 1 + e1, 1 + e2 (its value is 1 / ((1 + e1)(1 + e2))). No exp leaves
    [cut, e / cut]: below cut it is exactly 0 (1 + e rounds to 1 anyway, and the derivative
    e / (1 + e) must vanish too); above 1 / cut the pair is dropped (`pair_value`)."""
    x1, x2 = (a - d) * ia, (d - r) * ir
    # lim + 1: a clamped e is e / cut, so the pair is dropped despite any rounding of exp
    e1 = ops.exp(ops.clip(x1, -lim, lim + 1.0))
    e2 = ops.exp(ops.clip(x2, -lim, lim + 1.0))
    if grads:  # the value needs no select: 1 + cut already rounds to 1
        e1, e2 = ops.where(x1 < -lim, 0.0, e1), ops.where(x2 < -lim, 0.0, e2)
    return e1, e2, 1.0 + e1, 1.0 + e2


def _pair_value(ops, p_a, p_b, cut):
    """A twin pair's soft value 1 / (P_A P_B), or exactly 0 once it is below `cut`.

    This is the product of the four sigmoids with one division instead of four, and it never
    forms a subnormal number: sigmoids of far-off samples underflow through the subnormal
    range, where x86 arithmetic takes a slow microcode assist per operation (torch on CPU; XLA
    flushes subnormals to zero itself)."""
    prod = p_a * p_b
    big = 1.0 / cut
    return ops.where(prod < big, 1.0 / ops.clip(prod, None, big), 0.0)


def pair_value(ops, dA, dB, a, r, ia, ir, cut):
    """The soft value of the twin pair with centre-minus-sample depths dA, dB."""
    lim = -math.log(cut)
    _, _, d1a, d2a = _denoms(ops, dA, a, r, ia, ir, lim, grads=False)
    _, _, d1b, d2b = _denoms(ops, dB, a, r, ia, ir, lim, grads=False)
    return _pair_value(ops, d1a * d2a, d1b * d2b, cut)


def _pair_terms(c, v, q, dA, dB, a, r, ia, ir):
    """`pair_grads`' results from the pair's value v and its samples' q = 1 - s."""
    q1a, q2a, q1b, q2b = q
    cv = c * v
    gA = cv * (q1a * ia - q2a * ir)
    gB = cv * (q1b * ia - q2b * ir)
    g_a = cv * (q1a + q1b)
    g_r = cv * (q2a + q2b)
    g_ia = cv * (q1a * (dA - a) + q1b * (dB - a))
    g_ir = cv * (q2a * (r - dA) + q2b * (r - dB))
    return v, gA, gB, g_a, g_r, g_ia, g_ir


def pair_grads(ops, c, dA, dB, a, r, ia, ir, cut):
    """One soft twin pair's value and derivatives, for an upstream weight c.

    P(d) = s1 s2, s1 = sigmoid((d - a) ia), s2 = sigmoid((r - d) ir); the pair is
    v = P(dA) P(dB). With q = 1 - s = e s: d/d(dA) = v (q1a ia - q2a ir), and the like for the
    parameters. Returns v and, each times c, d/d(dA), d/d(dB) and the per-pixel integrands of
    d/da (times -ia), d/dr (times ir), d/dia and d/dir.
    """
    lim = -math.log(cut)
    e1a, e2a, d1a, d2a = _denoms(ops, dA, a, r, ia, ir, lim)
    e1b, e2b, d1b, d2b = _denoms(ops, dB, a, r, ia, ir, lim)
    p_a, p_b = d1a * d2a, d1b * d2b
    v = _pair_value(ops, p_a, p_b, cut)
    u, t = v * p_b, v * p_a  # 1 / P_A and 1 / P_B (0 with v): the per-sample sigmoids follow
    q1a, q2a = e1a * (u * d2a), e2a * (u * d1a)
    q1b, q2b = e1b * (t * d2b), e2b * (t * d1b)
    return _pair_terms(c, v, (q1a, q2a, q1b, q2b), dA, dB, a, r, ia, ir)


def pair_grads_sigmoid(ops, c, dA, dB, a, r, ia, ir):
    """`pair_grads` through four sigmoids: what XLA compiles best (it flushes subnormals itself,
    and its fusion keeps each sigmoid once, where the closed form's selects multiply the planes
    it stores)."""
    s1a, s2a = ops.sigmoid((dA - a) * ia), ops.sigmoid((r - dA) * ir)
    s1b, s2b = ops.sigmoid((dB - a) * ia), ops.sigmoid((r - dB) * ir)
    v = (s1a * s2a) * (s1b * s2b)
    q1a, q2a, q1b, q2b = 1.0 - s1a, 1.0 - s2a, 1.0 - s1b, 1.0 - s2b
    return _pair_terms(c, v, (q1a, q2a, q1b, q2b), dA, dB, a, r, ia, ir)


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


def ao_definition(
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
    gathers (JAX: a lax.scan with its own JVP; torch: a recomputing autograd Function); it must
    return the summed `gather_term`s.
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
