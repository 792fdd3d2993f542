"""Derivative-free hard-mode searches: the grid baseline engines use, and the coarse scan that
gives the gradient fit its starts. Both score with the exact (hard) shader."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm  # plain: tqdm.auto warns in kernels without ipywidgets

from .objective import Target, check_loss, encode, param_names, view_ao

#: Fixed log10 ranges of the grid baseline; accept_angle is searched as log10(1 - angle).
GRID_RANGES = {
    "reject_radius": (-3.0, 1.0),
    "accept_radius": (-5.0, -0.5),
    "intensity": (-1.0, 1.5),
    "normal_scale": (-3.0, 0.5),
    "accept_angle": (-3.0, -0.3),
}

#: The coarse scan: log-spaced reject radii times a few accepts, each at its best intensity. The
#: soft objective is flat in the reject radius far from the data's depth steps, so a solve from
#: a poor reject can settle in a worse basin; the scan's best points are the solves' starts.
SCAN_REJECT = tuple(float(v) for v in np.logspace(-2.0, 1.0, 7))
#: The scan's large accept, as a share of the reject radius.
SCAN_ACCEPT_SHARE = 0.1
#: The scan's tiny accept, in depth-noise deviations: below the noise, the hard accept test
#: passes pairs that differ by rounding alone.
SCAN_NOISE = 0.1

#: Rows per compiled call of the scorer: every search pads to a multiple, so one compile per
#: (views' shapes, kernel scale, quality, loss) serves them all.
CHUNK = 24


@dataclass
class GridResult:
    params: dict[str, float]
    mse: float
    evaluations: int
    seconds: float


#: The profiled score's intensity search per row: log10 half-spans of its rounds around the
#: best so far, `PROFILE_POINTS` candidates each. Pure arithmetic on one op output per row.
PROFILE_SPANS = (1.0, 0.1, 0.01)
PROFILE_POINTS = 21


def _errors(targets, aos, loss):
    """Mean over views of each view's error over its counted pixels."""
    errs = []
    for t, ao in zip(targets, aos, strict=True):
        e = jnp.where(t.counted, encode(ao, loss) - encode(t.ao, loss), 0.0)
        errs.append(jnp.sum(e * e) / jnp.sum(t.counted))
    return jnp.mean(jnp.stack(errs))


@functools.lru_cache(maxsize=32)
def _compiled_scorer(names: tuple[str, ...], kernel_scale: tuple[float, float], quality: int,
                     loss: str, profile: bool):
    def score(targets, row):
        p = {n: row[i] for i, n in enumerate(names)}
        if not profile:
            aos = [view_ao(t, p, kernel_scale, quality, None) for t in targets]
            return _errors(targets, aos, loss), p["intensity"]
        # AO = 1 - clip(intensity * S, 0, 1): one op call at intensity 1 gives S (never above
        # 1), and every other intensity's AO follows from it
        occ = [1.0 - view_ao(t, {**p, "intensity": 1.0}, kernel_scale, quality, None)
               for t in targets]

        def at(log_i):
            i = 10.0**log_i
            return _errors(targets, [1.0 - jnp.clip(i * s, 0.0, 1.0) for s in occ], loss)

        log_i = jnp.log10(p["intensity"])
        for span in PROFILE_SPANS:
            cand = log_i + jnp.linspace(-span, span, PROFILE_POINTS)
            log_i = cand[jnp.argmin(jax.vmap(at)(cand))]
        return at(log_i), 10.0**log_i

    return eqx.filter_jit(eqx.filter_vmap(score, in_axes=(None, 0)))


def hard_scorer(targets: Sequence[Target], names: Sequence[str], kernel_scale, quality: int,
                loss: str = "linear", profile: bool = False):
    """(N, k) parameter rows -> N hard-mode errors (mean over views), vmapped in chunks of
    `CHUNK` rows; the targets are a traced argument, so problems of equal shapes share a
    compile. With `profile`, each row's intensity is only where the search for the best
    intensity at the row's other parameters starts, and the scorer returns (errors, rows with
    that intensity); every row is still one op evaluation."""
    fn = _compiled_scorer(tuple(names), tuple(float(v) for v in kernel_scale), int(quality),
                          check_loss(loss), bool(profile))
    data = list(targets)
    ii = list(names).index("intensity")

    def run(P: np.ndarray):
        P = np.asarray(P, np.float64).reshape(len(P), len(names))
        pad = (-len(P)) % CHUNK
        Pp = np.concatenate([P, np.repeat(P[-1:], pad, 0)]).astype(np.float32)
        errs, inten = [], []
        for i in range(0, len(Pp), CHUNK):
            e, t = fn(data, jnp.asarray(Pp[i : i + CHUNK]))
            errs.append(np.asarray(e))
            inten.append(np.asarray(t))
        errs = np.concatenate(errs)[: len(P)].astype(np.float64)
        if not profile:
            return errs
        out = P.copy()
        out[:, ii] = np.concatenate(inten)[: len(P)]
        return errs, out

    return run


def coarse_scan(targets, names, kernel_scale, quality, base: Mapping[str, float],
                loss: str = "linear", noise: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A hard-mode scan around `base`: `SCAN_REJECT` times three accepts (base's, clipped
    below half the reject; `SCAN_ACCEPT_SHARE` of the reject; `SCAN_NOISE` depth-noise
    deviations when `noise` > 0), each at its best
    intensity (the profiled score), `base`'s radii first. Returns (rows (N, k) in `names`
    order, with their best intensities; their errors (N,)); every row is one evaluation."""
    rows = [[base[n] for n in names]]
    for r in SCAN_REJECT:
        accepts = [min(base["accept_radius"], 0.5 * r), SCAN_ACCEPT_SHARE * r]
        accepts += [SCAN_NOISE * noise] if 0 < SCAN_NOISE * noise < 0.5 * r else []
        for a in accepts:
            p = {**base, "reject_radius": r, "accept_radius": a}
            rows.append([p[n] for n in names])
    errs, P = hard_scorer(targets, names, kernel_scale, quality, loss, profile=True)(
        np.asarray(rows, np.float64))
    return P, errs


def _to_param(name: str, x: np.ndarray) -> np.ndarray:
    return 1.0 - 10.0**x if name == "accept_angle" else 10.0**x


def grid_search(
    targets: Sequence[Target],
    kernel_scale: tuple[float, float],
    *,
    quality: int = 4,
    points: int = 10,
    normal_points: int = 5,
    passes: int = 5,
    loss: str = "linear",
    progress: bool | None = None,
) -> GridResult:
    """The derivative-free tuning engines use: a full grid on fixed log ranges, then `passes`
    narrowing passes around the best point, halving each range; scored in hard mode with
    `loss`.

    Normal scale and accept angle get `normal_points` values each (10^5 hard evaluations per
    pass would take minutes here); every other parameter gets `points`.
    """
    names = param_names(targets)
    counts = [normal_points if n in ("normal_scale", "accept_angle") else points for n in names]
    score = hard_scorer(targets, names, kernel_scale, quality, loss)
    lo = np.array([GRID_RANGES[n][0] for n in names])
    hi = np.array([GRID_RANGES[n][1] for n in names])
    t0 = time.perf_counter()
    evals = 0
    best_x, best_mse = None, math.inf
    for _ in tqdm(range(passes + 1), desc="grid", disable=progress is False, leave=False):
        axes = [np.linspace(lo[i], hi[i], counts[i]) for i in range(len(names))]
        X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(names))
        P = np.stack([_to_param(n, X[:, i]) for i, n in enumerate(names)], -1)
        mses = score(P)
        evals += len(P)
        j = int(np.nanargmin(mses))
        if mses[j] < best_mse:
            best_mse, best_x = float(mses[j]), X[j]
        half = (hi - lo) / 4.0  # halve the range around the best point
        lo, hi = best_x - half, best_x + half
    params = {n: float(_to_param(n, best_x[i])) for i, n in enumerate(names)}
    return GridResult(params, best_mse, evals, time.perf_counter() - t0)

