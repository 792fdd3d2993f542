"""A pixel budget: a seeded, stratified, nested sample of one view's output pixels.

:func:`sample_pixels` draws ``budget`` pixels of an (H, W) image among its valid pixels (the
caller's boolean ``valid``: no sky, no masked or invalid pixel is ever drawn) as short row
segments, and :func:`estimate_mean` turns per-pixel values at the sample (squared errors for an
MSE) into a full-image estimate with its standard error.

The design:

- Candidates. Each row is cut into segments of ``segment`` pixels (default
  :data:`DEFAULT_SEGMENT`); the cut's phase is a hash of (seed, row), so segment ends do not line
  up down the columns. A candidate segment holds its valid pixels only (a run cut by sky or a
  mask is shorter, an all-invalid one is dropped). Segments, not single pixels, keep a kernel's
  column loop over consecutive pixels; short ones keep the sample spread (whole rows are too
  correlated).
- Strata. The image is split into a grid of at most :data:`STRATA_GRID` x :data:`STRATA_GRID`
  tiles, fixed by the shape and the segment length alone; a segment belongs to the tile of its
  first pixel.
- Order. Every segment gets two counter-based hashes (``fit._sampling.hashes``): a priority,
  which ranks it within its stratum, and a jitter ``v`` in [0, 1). Segments are drawn in order of
  ``(rank + v) / n_h``, ``n_h`` the stratum's segment count: a round-robin over the strata by
  priority that keeps every stratum's share proportional to its size at every prefix.
- Budget. The sample is the first ``budget`` pixels of that order (the last segment may be cut
  short). The order does not depend on the budget, so a budget's sample contains every smaller
  budget's (nested); it depends only on (valid, seed, segment), in integer and IEEE arithmetic,
  so it is the same on every run and machine.

Neighbouring pixels are correlated, so :func:`estimate_mean`'s standard error comes from the
spread of whole segments' means within each stratum (a stratified ratio estimator with segments
as the sampling units), never from a per-pixel variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hdao_diff._errors import DTypeError, NonFiniteError, ParameterError, ShapeError

from ._sampling import hashes, stream

__all__ = [
    "DEFAULT_SEGMENT",
    "STRATA_GRID",
    "MeanEstimate",
    "PixelSample",
    "estimate_mean",
    "sample_pixels",
]

#: Pixels per row segment (the last of a row, or one cut by invalid pixels, is shorter).
DEFAULT_SEGMENT = 16

#: Strata per image axis, at most (fewer on images of under this many rows or segments a row).
STRATA_GRID = 16

# Domain tags: the sample's hashes never coincide with the AO rays' (both start from ``stream``).
_PHASE, _PRIORITY, _JITTER = 0x5A3B1E, 0x91C7D3, 0x2F6A85


@dataclass(frozen=True)
class PixelSample:
    """A drawn sample of one (H, W) image's valid pixels.

    ``pixels``: (n,) int64 flat indices ``row * W + col``, sorted, unique, all valid;
    ``strata``: (n,) int64 stratum (tile) of each pixel; ``segments``: (n,) int64 id of the row
    segment each pixel was drawn with; ``stratum_pixels`` / ``stratum_segments``: (S,) counts of
    valid pixels and candidate segments per stratum (the population :func:`estimate_mean`
    weights by). ``shape``, ``seed`` and ``segment`` are the inputs.
    """

    pixels: np.ndarray
    strata: np.ndarray
    segments: np.ndarray
    stratum_pixels: np.ndarray
    stratum_segments: np.ndarray
    shape: tuple[int, int]
    seed: int
    segment: int

    def __len__(self) -> int:
        return len(self.pixels)

    @property
    def pixels_total(self) -> int:
        """Valid pixels in the image: what an all-pixels fit uses."""
        return int(self.stratum_pixels.sum())

    def record(self) -> dict[str, Any]:
        """JSON-ready record of the sample (for run.json / params.json): with the valid image it
        reproduces the sample exactly."""
        return {
            "pixels_fitted": len(self.pixels),
            "pixels_total": self.pixels_total,
            "seed": self.seed,
            "segment": self.segment,
        }

    def take(self, image: Any) -> np.ndarray:
        """Values of an (H, W) or (C, H, W) array at the sample: (n,) or (C, n)."""
        a = np.asarray(image)
        if a.shape[-2:] != self.shape or a.ndim not in (2, 3):
            raise ShapeError(
                f"image must be (H, W) or (C, H, W) with (H, W) = {self.shape}, got {a.shape}"
            )
        return a.reshape(*a.shape[:-2], -1)[..., self.pixels]


class MeanEstimate(NamedTuple):
    """A full-image mean estimated from a sample, and its standard error."""

    value: float
    se: float


def _check_valid(valid: Any) -> np.ndarray:
    a = np.asarray(valid)
    if a.ndim != 2 or 0 in a.shape:
        raise ShapeError(f"valid must be a non-empty 2-D (H, W) array, got shape {a.shape}")
    if a.dtype == bool:
        return a
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise DTypeError(f"valid must be bool (or 0/1 numbers), got dtype {a.dtype}")
    if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
        raise NonFiniteError("valid must be 0/1 everywhere, got NaN or inf")
    if not np.isin(a, (0, 1)).all():
        raise ParameterError("valid must hold only 0 and 1 (or be bool)")
    return a != 0


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ParameterError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _key(seed: int, tag: int) -> np.uint64:
    return hashes(stream(seed, 0), np.array([tag], np.uint64))[0]


def _grid(shape: tuple[int, int], segment: int) -> tuple[int, int]:
    h, w = shape
    return min(STRATA_GRID, h), min(STRATA_GRID, max(1, w // segment))


def sample_pixels(
    valid: Any,
    budget: int | None,
    seed: int = 0,
    *,
    segment: int = DEFAULT_SEGMENT,
) -> PixelSample:
    """Draw ``budget`` of ``valid``'s True pixels (all of them when ``budget`` is None or at
    least their count) as stratified row segments; see the module docstring.

    ``valid``: (H, W) bool (or 0/1) image of the pixels that may be drawn; ``seed`` >= 0;
    ``segment`` >= 1 pixels per segment. Bad arguments raise the typed errors of
    ``hdao_diff._errors`` naming the argument.
    """
    ok = _check_valid(valid)
    if budget is not None:
        budget = _check_count("budget", budget, 1)
    seed = _check_count("seed", seed, 0)
    seg_len = _check_count("segment", segment, 1)
    h, w = ok.shape
    ty, tx = _grid((h, w), seg_len)
    n_strata = ty * tx

    flat = np.flatnonzero(ok)
    row, col = flat // w, flat % w
    phase = (hashes(_key(seed, _PHASE), np.arange(h)) % np.uint64(seg_len)).astype(np.int64)
    per_row = w // seg_len + 2
    # flat is row-major and k grows along a row: seg_id is non-decreasing along flat
    seg_id = row * per_row + (col + seg_len - phase[row]) // seg_len
    ids, first, inverse, sizes = np.unique(
        seg_id, return_index=True, return_inverse=True, return_counts=True
    )
    stratum = (row[first] * ty // h) * tx + col[first] * tx // w

    prio = hashes(_key(seed, _PRIORITY), ids)
    by_stratum = np.lexsort((ids, prio, stratum))
    n_h = np.bincount(stratum, minlength=n_strata)
    starts = np.concatenate(([0], np.cumsum(n_h)[:-1]))
    rank = np.empty(len(ids), np.int64)
    rank[by_stratum] = np.arange(len(ids)) - starts[stratum[by_stratum]]
    jitter = (hashes(_key(seed, _JITTER), ids) >> np.uint64(11)).astype(np.float64) * 2.0**-53
    draw = np.lexsort((ids, (rank + jitter) / n_h[stratum]))

    position = np.empty(len(ids), np.int64)  # each segment's place in the draw order
    position[draw] = np.arange(len(ids))
    take = len(flat) if budget is None else min(budget, len(flat))
    before = np.concatenate(([0], np.cumsum(sizes[draw])))[position]  # pixels drawn ahead
    within = np.arange(len(flat)) - first[inverse]
    chosen = before[inverse] + within < take
    return PixelSample(
        pixels=flat[chosen].astype(np.int64),
        strata=stratum[inverse[chosen]].astype(np.int64),
        segments=ids[inverse[chosen]].astype(np.int64),
        stratum_pixels=np.bincount(stratum, weights=sizes, minlength=n_strata).astype(np.int64),
        stratum_segments=n_h.astype(np.int64),
        shape=(h, w),
        seed=seed,
        segment=seg_len,
    )


def _groups(sample: PixelSample, sampled_per_stratum: np.ndarray) -> np.ndarray:
    """Each stratum's variance group: neighbouring strata (serpentine tile order) collapsed
    until every group holds at least two sampled segments (a one-unit stratum has no variance
    estimate of its own)."""
    ty, tx = _grid(sample.shape, sample.segment)
    order = np.arange(ty * tx).reshape(ty, tx)
    order[1::2] = order[1::2, ::-1]
    group = np.zeros(ty * tx, np.int64)
    g, have = 0, 0
    for s in order.ravel():
        group[s] = g
        have += int(sampled_per_stratum[s])
        if have >= 2:
            g, have = g + 1, 0
    if have < 2 and g > 0:  # a short tail joins the group before it
        group[group == g] = g - 1
    return group


def estimate_mean(sample: PixelSample, values: Any) -> MeanEstimate:
    """The full-image mean of a per-pixel quantity over the valid pixels, from its values at
    the sample, with a standard error (an MSE: pass squared errors).

    ``values``: (n,) at ``sample.pixels`` or an (H, W) image (read at the sample). Stratified
    ratio estimator: each stratum's sampled mean, weighted by its share of the valid pixels;
    its variance from the spread of the stratum's sampled segments' means, with the finite-
    population correction (a sample of every pixel has SE 0). Strata with fewer than two sampled
    segments are collapsed with their neighbours for the variance. With a single segment drawn
    there is no variance estimate: the SE is ``inf``.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape == sample.shape:
        v = v.reshape(-1)[sample.pixels]
    if v.shape != sample.pixels.shape:
        raise ShapeError(
            f"values must be ({len(sample)},) at the sample or {sample.shape}, got {v.shape}"
        )
    if not np.isfinite(v).all():
        raise NonFiniteError("values must be finite at every sampled pixel")
    if len(sample) == 0:
        raise ParameterError("sample has no pixels: there is nothing to estimate from")
    seg, start = np.unique(sample.segments, return_index=True)
    seg_sum = np.add.reduceat(v, start)
    seg_n = np.diff(np.append(start, len(v))).astype(np.float64)
    seg_stratum = sample.strata[start]
    n_strata = len(sample.stratum_pixels)
    sampled = np.bincount(seg_stratum, minlength=n_strata)
    group = _groups(sample, sampled)
    seg_group = group[seg_stratum]
    n_groups = int(group.max()) + 1
    pop_pix = np.bincount(group, weights=sample.stratum_pixels, minlength=n_groups)
    pop_seg = np.bincount(group, weights=sample.stratum_segments, minlength=n_groups)
    n = np.bincount(seg_group, minlength=n_groups).astype(np.float64)
    m = np.bincount(seg_group, weights=seg_n, minlength=n_groups)
    y = np.bincount(seg_group, weights=seg_sum, minlength=n_groups)
    weight = pop_pix / pop_pix.sum()
    ratio = y / m
    value = float(np.sum(weight * ratio))
    resid = np.bincount(seg_group, weights=(seg_sum - ratio[seg_group] * seg_n) ** 2,
                        minlength=n_groups)
    fpc = 1.0 - n / np.maximum(pop_seg, 1.0)
    if len(seg) < 2:
        return MeanEstimate(value, 0.0 if fpc.max() <= 0 else math.inf)
    # from here every group holds >= 2 sampled segments (_groups collapses the rest)
    mean_m = m / n
    var = fpc * resid / ((n - 1) * n * mean_m**2)
    return MeanEstimate(value, float(np.sqrt(np.sum(weight**2 * var))))
