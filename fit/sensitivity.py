"""Standard errors of fitted parameters from the Gauss-Newton approximation at the returned
point: the soft residuals' Jacobian at the continuation's last temperature, J^T J scaled by the
residual variance, in the unconstrained coordinates and mapped back to the parameters. The
variance is the hard-mode error's (what ships), not the soft residuals', whose mismatch with
the exact shader would otherwise pass for noise."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from hdao_diff import to_unconstrained

from .objective import Target, residuals, unpack


@functools.lru_cache(maxsize=16)
def _jacobians(names, kernel_scale, quality, loss):
    """Compiled (residual Jacobian, parameter map's Jacobian) in the unconstrained coordinates;
    the targets are traced, so equal shapes share the compile."""

    def both(u, targets, temperature, noise):
        def res(v):
            return residuals(v, targets, names, kernel_scale, quality, temperature, loss, noise)

        J = jax.jacfwd(res)(u)
        D = jax.jacfwd(lambda v: jnp.stack([unpack(v, names)[n] for n in names]))(u)
        return J, D

    return eqx.filter_jit(both)


def standard_errors(
    targets: Sequence[Target],
    names: Sequence[str],
    params: Mapping[str, float],
    kernel_scale: tuple[float, float],
    quality: int,
    temperature: float,
    error: float,
    *,
    loss: str = "linear",
    noise: float = 0.0,
    exclude: Sequence[str] = (),
) -> tuple[dict[str, float | None], int]:
    """`error`: the hard-mode error at `params` (the mean over views of each view's mean
    squared residual). Returns ({name: standard error, or None where J^T J gives no finite
    one}, evaluations: a
    linearisation over k parameters counts k + 1). Parameters in `exclude` (known not to be
    pinned) are held fixed, so their flat direction does not make J^T J singular."""
    u0 = to_unconstrained(params)
    u = jnp.asarray([u0[n] for n in names], jnp.float32)
    jac = _jacobians(tuple(names), tuple(kernel_scale), int(quality), loss)
    J, D = jac(u, list(targets), jnp.float32(temperature), jnp.float32(noise))
    J, D = np.asarray(J, np.float64), np.asarray(D, np.float64)
    n_pix = int(sum(int(np.asarray(t.counted).sum()) for t in targets))
    k = len(names)
    dof = max(n_pix - k, 1)
    # the residuals are scaled so that sum r^2 is the mean squared error: the scale cancels
    # between the variance estimate and J^T J
    s2 = float(error) / dof
    keep = [i for i, n in enumerate(names) if n not in exclude]
    out: dict[str, Any] = {n: None for n in names}
    if not keep:
        return out, k + 1
    jtj = J[:, keep].T @ J[:, keep]
    try:
        cov_u = s2 * np.linalg.inv(jtj)
        finite = bool(np.all(np.isfinite(cov_u))) and np.linalg.cond(jtj) < 1e12
    except np.linalg.LinAlgError:
        finite = False
    if finite:
        Dk = D[:, keep]
        cov_p = Dk @ cov_u @ Dk.T
        for i, n in enumerate(names):
            v = float(cov_p[i, i])
            if n not in exclude and math.isfinite(v) and v >= 0:
                out[n] = math.sqrt(v)
    return out, k + 1
