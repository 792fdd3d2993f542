"""The JAX gather loop: a `lax.scan` over gathers, with a hand-written JVP for the soft test.

The forward is the shared kernel's `gather_term` in a scan (one compiled body). Its derivative is
a `jax.custom_jvp` (forward mode stays first-class: optimistix's least-squares solvers use
`jax.linearize`); reverse mode is JAX's transpose of that rule. Written by hand rather than
left to autodiff because the rule is much cheaper to transpose:
- the parameter terms are summed over gathers in the primal scan (four planes), so the reverse
  pass reduces them once instead of once per sample and broadcast (32 reductions per gather);
- the tangent is linear in the depth tangent through one product per sample, and the scan body
  is under `jax.checkpoint`, so reverse mode stores only the carries and recomputes the rest.
Autodiff of the same checkpointed scan would reduce the parameter terms per sample, in
`jax.grad` and in `jacfwd` alike (docs/performance.md compares them). What is left of the
reverse pass is XLA:CPU's: without multi-output loop fusion, each output of the reverse body
(the centre gradient and the eight sample scatters) re-reads the sigmoid planes it
materialises per gather.
(The closed form that torch uses, `_kernel.pair_grads`, is not used here: XLA flushes subnormals
itself, so it avoids nothing, and its selects add planes.)
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from .. import _kernel
from .._pattern import Recipe
from . import _ops


def _xs(rec: Recipe, like):
    offsets = jnp.asarray(rec.gathers, dtype=jnp.int32)
    return (offsets[:, 0], offsets[:, 1]), jnp.asarray(rec.weights, dtype=like.dtype)


def _scan(pl: _kernel.Planes, rec: Recipe, accept, reject, soft):
    """The summed `gather_term`s as one scan. Checkpointed for the hard test, the only one
    autodiff goes through (its derivatives are zero; the soft test has its own JVP)."""

    def body(occ, xs):
        (rx, ry), w = xs
        return occ + _kernel.gather_term(_ops, pl, rx, ry, w, accept, reject, soft), None

    occ, _ = jax.lax.scan(jax.checkpoint(body), jnp.zeros_like(pl.zc), _xs(rec, pl.zc))
    return occ


def gather_loop(ops, pl: _kernel.Planes, rec: Recipe, accept, reject, soft):
    """The kernel's `gather_loop` hook."""
    del ops
    if soft is None:
        return _scan(pl, rec, accept, reject, None)
    return _soft(rec, *pl.arrays(), accept, reject, *soft)


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _soft(rec, zc, zp, fp, znc, znp, a, r, ia, ir):
    return _scan(_kernel.Planes.of(rec.pad, zc, zp, fp, znc, znp), rec, a, r, (ia, ir))


def _jvp(rec, primals, tangents):
    zc, zp, fp, znc, znp, a, r, ia, ir = primals
    tzc, tzp, _, tznc, tznp, ta, tr, tia, tir = (
        None if isinstance(t, SymbolicZero) else t for t in tangents
    )
    paths = _kernel.depth_paths(zc, zp, znc, znp)
    tangents = ((tzc, tzp), (tznc, tznp))[: len(paths)]  # per path: of the centre, the samples
    # parameter terms: which of a, r, ia, ir move, and their per-pixel coefficient's factor
    par = [(k, s) for k, (t, s) in enumerate(zip((ta, tr, tia, tir), (-ia, ir, 1.0, 1.0),
                                                 strict=True)) if t is not None]
    zero = jnp.zeros_like(zc)
    win = _kernel.Planes.of(rec.pad, zc, zp, fp).read(_ops)

    def body(carry, xs):
        occ, t, coef = carry
        (rx, ry), wts = xs
        coef = list(coef)
        for oa, ob, c, samples in _kernel.gather_lanes(win, fp, paths, rx, ry, wts):
            for (cen, sa, sb), (tc, ti) in zip(samples, tangents, strict=True):
                dA, dB = cen - sa, cen - sb
                v, gA, gB, *g = _kernel.pair_grads_sigmoid(_ops, c, dA, dB, a, r, ia, ir)
                occ = occ + c * v
                if tc is not None or ti is not None:
                    tA, tB = _kernel.pair_tangents(win, tc, ti, oa, ob)
                    t = t + gA * tA + gB * tB
                for j, (k, _) in enumerate(par):
                    coef[j] = coef[j] + g[k]
        return (occ, t, tuple(coef)), None

    init = (zero, zero, tuple(zero for _ in par))
    (occ, t, coef), _ = jax.lax.scan(jax.checkpoint(body), init, _xs(rec, zc))
    for (k, s), cf in zip(par, coef, strict=True):
        t = t + cf * (s * (ta, tr, tia, tir)[k])
    return occ, t


_soft.defjvp(_jvp, symbolic_zeros=True)
