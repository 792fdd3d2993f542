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

from .objective import Target, check_loss, check_targets, encode, param_names, view_ao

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

#: Rows per compiled call of the scorer: every search pads its rows to a multiple of `CHUNK`,
#: or its last few to the smallest of `SMALL_CHUNKS` that holds them (a padded row costs a full
#: op evaluation), so a few compiles per (views' shapes, kernel scale, quality, loss) serve all.
CHUNK = 24
SMALL_CHUNKS = (1, 4, 8)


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


def _occlusions(targets, p, kernel_scale, quality):
    """Per view intensity * S at intensity 1, i.e. S: AO = 1 - clip(intensity * S, 0, 1), so
    one op call gives every intensity's AO at the row's other parameters (S is never above 1)."""
    return [1.0 - view_ao(t, {**p, "intensity": 1.0}, kernel_scale, quality, None)
            for t in targets]


def _errors_at(targets, occ, intensity, loss):
    return _errors(targets, [1.0 - jnp.clip(intensity * s, 0.0, 1.0) for s in occ], loss)


@functools.lru_cache(maxsize=32)
def _compiled_scorer(names: tuple[str, ...], kernel_scale: tuple[float, float], quality: int,
                     loss: str, mode: str):
    """mode "plain": (row) -> (error, intensity); "profile": the row's best intensity searched
    from its own; "intensities": (row, intensities (M,)) -> (M,) errors, the row's intensity
    replaced by each."""
    def score(targets, row, extra):
        p = {n: row[i] for i, n in enumerate(names)}
        if mode == "plain":
            aos = [view_ao(t, p, kernel_scale, quality, None) for t in targets]
            return _errors(targets, aos, loss), p["intensity"]
        occ = _occlusions(targets, p, kernel_scale, quality)
        at = lambda log_i: _errors_at(targets, occ, 10.0**log_i, loss)
        if mode == "intensities":
            return jax.vmap(lambda i: _errors_at(targets, occ, i, loss))(extra)
        log_i = jnp.log10(p["intensity"])
        for span in PROFILE_SPANS:
            cand = log_i + jnp.linspace(-span, span, PROFILE_POINTS)
            log_i = cand[jnp.argmin(jax.vmap(at)(cand))]
        return at(log_i), 10.0**log_i

    return eqx.filter_jit(eqx.filter_vmap(score, in_axes=(None, 0, None)))


def _chunks(n: int) -> list[int]:
    """Sizes of the compiled calls that score n rows: `CHUNK`s, then the remainder padded to
    the smallest size of `SMALL_CHUNKS` (or `CHUNK`) that holds it."""
    full, rest = divmod(n, CHUNK)
    last = [next((c for c in SMALL_CHUNKS if c >= rest), CHUNK)] if rest else []
    return [CHUNK] * full + last


def _chunked(fn, data, P: np.ndarray, extra):
    """``fn`` over the rows of P in calls of `_chunks` sizes (the last padded with its last
    row); the outputs' leaves concatenated and cut back to len(P) rows."""
    sizes = _chunks(len(P))
    Pp = np.concatenate([P, np.repeat(P[-1:], sum(sizes) - len(P), 0)]).astype(np.float32)
    starts = np.cumsum([0, *sizes])
    outs = [jax.tree.map(np.asarray, fn(data, jnp.asarray(Pp[a:b]), extra))
            for a, b in zip(starts[:-1], starts[1:], strict=True)]
    return jax.tree.map(lambda *xs: np.concatenate(xs)[: len(P)], *outs)


def hard_scorer(targets: Sequence[Target], names: Sequence[str], kernel_scale, quality: int,
                loss: str = "linear", profile: bool = False):
    """(N, k) parameter rows -> N hard-mode errors (mean over views), vmapped in chunks of
    `CHUNK` rows; the targets are a traced argument, so problems of equal shapes share a
    compile. With `profile`, each row's intensity is only where the search for the best
    intensity at the row's other parameters starts, and the scorer returns (errors, rows with
    that intensity); every row is still one op evaluation."""
    fn = _compiled_scorer(tuple(names), tuple(float(v) for v in kernel_scale), int(quality),
                          check_loss(loss), "profile" if profile else "plain")
    data = list(targets)
    check_targets(data)
    ii = list(names).index("intensity")

    def run(P: np.ndarray):
        P = np.asarray(P, np.float64).reshape(len(P), len(names))
        errs, inten = _chunked(fn, data, P, None)
        if not profile:
            return errs.astype(np.float64)
        out = P.copy()
        out[:, ii] = inten
        return errs.astype(np.float64), out

    return run


def intensity_scorer(targets: Sequence[Target], names: Sequence[str], kernel_scale,
                     quality: int, loss: str = "linear"):
    """(N, k) rows and (M,) intensities -> (N, M) hard-mode errors of each row with its
    intensity replaced by each of them: one op evaluation per row, whatever M."""
    fn = _compiled_scorer(tuple(names), tuple(float(v) for v in kernel_scale), int(quality),
                          check_loss(loss), "intensities")
    data = list(targets)
    check_targets(data)

    def run(P: np.ndarray, intensities: np.ndarray) -> np.ndarray:
        P = np.asarray(P, np.float64).reshape(len(P), len(names))
        return _chunked(fn, data, P, jnp.asarray(intensities, jnp.float32)).astype(np.float64)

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
    pass would take minutes here); every other parameter gets `points`. `evaluations` counts
    the grid's points; each op evaluation scores all the intensities of its other parameters
    at once (`intensity_scorer`), the same errors a call per point gives.
    """
    names = param_names(targets)
    counts = [normal_points if n in ("normal_scale", "accept_angle") else points for n in names]
    score = intensity_scorer(targets, names, kernel_scale, quality, loss)
    ii = names.index("intensity")
    lo = np.array([GRID_RANGES[n][0] for n in names])
    hi = np.array([GRID_RANGES[n][1] for n in names])
    t0 = time.perf_counter()
    evals = 0
    best_x, best_mse = None, math.inf
    for _ in tqdm(range(passes + 1), desc="grid", disable=progress is False, leave=False):
        axes = [np.linspace(lo[i], hi[i], counts[i]) for i in range(len(names))]
        X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(names))
        # the rows of the other parameters: the points whose intensity is the axis' first
        others = X.reshape(*counts, len(names)).take(0, axis=ii).reshape(-1, len(names))
        P = np.stack([_to_param(n, others[:, i]) for i, n in enumerate(names)], -1)
        errs = score(P, _to_param("intensity", axes[ii]))  # (rows, intensities)
        # back to X's order: the intensity axis in its place among the others
        others_shape = [c for i, c in enumerate(counts) if i != ii]
        mses = np.moveaxis(errs.reshape(*others_shape, counts[ii]), -1, ii).reshape(-1)
        evals += len(X)
        j = int(np.nanargmin(mses))
        if mses[j] < best_mse:
            best_mse, best_x = float(mses[j]), X[j]
        half = (hi - lo) / 4.0  # halve the range around the best point
        lo, hi = best_x - half, best_x + half
    params = {n: float(_to_param(n, best_x[i])) for i, n in enumerate(names)}
    return GridResult(params, best_mse, evals, time.perf_counter() - t0)
