"""The plain reference implementations the benchmark compares against (no normals, no mask).

What a straightforward port looks like: a Python loop over the gathers and their 4 lanes of
shifted views, sigmoids, and the framework's own autodiff keeping every intermediate. torch runs
it eagerly; JAX under `jit`, fully unrolled (XLA fuses the forward, not the backward).
"""

from __future__ import annotations

from hdao_diff.pattern import LANES, recipe


def _loop(xp, sigmoid, pad, z, rec, reject, accept, intensity, temperature):
    p, (h, w) = rec.pad, z.shape[-2:]
    fin = xp.isfinite(z)
    zc = xp.where(fin, z, 0.0)
    zp, fp = pad(zc, p), pad(fin.astype(zc.dtype) if hasattr(fin, "astype") else
                             fin.to(zc.dtype), p)

    def view(x, dx, dy):
        return x[..., p + dy : p + dy + h, p + dx : p + dx + w]

    def passes(d):
        if temperature is None:
            return ((d > accept) & (d < reject)) * 1.0
        t_acc = temperature * xp.maximum(accept, 1e-3 * reject)
        return sigmoid((d - accept) / t_acc) * sigmoid((reject - d) / (temperature * reject))

    occ = 0.0
    for (rx, ry), wts in zip(rec.gathers, rec.weights, strict=True):
        for (lx, ly), wt in zip(LANES, wts, strict=True):
            a, b = (rx + lx, ry + ly), (-rx - lx, -ry - ly)
            v = passes(zc - view(zp, *a)) * passes(zc - view(zp, *b))
            occ = occ + v * view(fp, *a) * view(fp, *b) * float(wt)
    ao = 1.0 - xp.clip(occ * intensity / (2.0 * rec.total), 0.0, 1.0)
    return xp.where(fin, ao, 1.0)


def torch_hdao(z, reject, accept, intensity, quality, kernel_scale, temperature):
    """(B, 1, H, W) torch tensors; the parameters 0-d tensors."""
    import torch
    import torch.nn.functional as F

    def pad(x, p):
        return F.pad(x, (p, p, p, p), mode="replicate")

    class _xp:
        isfinite, where, clip, maximum = torch.isfinite, torch.where, torch.clamp, torch.maximum

    rec = recipe(quality, kernel_scale)
    return _loop(_xp, torch.sigmoid, pad, z, rec, reject, accept, intensity, temperature)


def jax_hdao(z, reject, accept, intensity, quality, kernel_scale, temperature):
    """One (H, W) JAX image; the parameters 0-d arrays."""
    import jax
    import jax.numpy as jnp

    def pad(x, p):
        return jnp.pad(x, p, mode="edge")

    rec = recipe(quality, kernel_scale)
    return _loop(jnp, jax.nn.sigmoid, pad, z, rec, reject, accept, intensity, temperature)
