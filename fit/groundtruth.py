"""Ray-traced ground truth with Mitsuba 3: G-buffer and ambient occlusion at pixel centres.

Conventions (``shared/HDAO_SPEC.md``): camera space is D3D view space, x right, y up, z forward
(Mitsuba's camera frame has +x pointing left; x is flipped). Pixel ``(col, row)`` is sampled at
its centre ``((col + 0.5) / W, (row + 0.5) / H)`` of the film, row 0 at the top. Sky pixels (no
hit between the near and far planes) have ``z = +inf``, ``valid = 0``, ``ao = 1``,
``ao_var = 0``.

AO estimator, per valid pixel: ``spp`` cosine-weighted directions about the face-forwarded
shading normal (flipped into the geometric normal's hemisphere), rays from the hit offset along
the geometric normal, ``maxt = radius``; a direction below the geometric tangent plane counts as
occluded. ``ao`` is the unoccluded fraction; ``ao_var = ao (1 - ao) / (spp - 1)`` is the
unbiased variance of that mean (0 where all rays agree). Random numbers come from a counter
hash of (seed, view, pixel, sample), so results do not depend on chunking or the variant.

This module is the public face of the renderer: :func:`render` (always renders, in
``fit._render``) and :func:`render_cached` (reuses an EXR whose sidecar matches every input;
the cache is ``fit._cache``). Renders across machines go through ``fit.cluster``.

Every function takes the render's inputs as one :class:`RenderKey` (scene, view, resolution,
spp, AO radius, seed), e.g. ``render_cached(RenderKey(scene, 0, (320, 240), spp=64), "out")``.

A pixel budget (``fit.pixel_sample``): ``render_cached(key, pixels=sample)`` traces AO rays only
at the sample's pixels (the G-buffer stays whole) and keeps them in a sparse store, which a
later, larger sample grows by its missing pixels alone; the rays depend only on their pixel, so
the AO there equals a full render's exactly. :func:`render_sample` does the whole round for a
budget: the G-buffer, the sample of its valid, unmasked pixels (:func:`sample_view`), the AO.
Its steps (:func:`load_render`, :meth:`PixelBudget.draw`, :func:`missing_ao`,
:func:`keep_traced`) are what ``fit.cluster.render_samples`` runs with the tracing on Ray
workers.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._cache import (
    RENDERER_VERSION,
    SIDECAR_INPUTS,
    SPARSE_KEYS,
    RenderKey,
    cache_paths,
    encode_exr,
    load_cached,
    load_sparse,
    remove_sparse,
    sidecar_inputs,
    sparse_paths,
    store,
    store_sparse,
    write_cached,
)
from ._gbuffer import GBuffer, expected_channels
from ._render import RAY_CHUNK, check_pixels, render, trace_ao
from ._render_args import parse_resolution
from .pixel_sample import DEFAULT_SEGMENT, PixelSample, sample_pixels

__all__ = [
    "LOCAL_NODE",
    "RAY_CHUNK",
    "RENDERER_VERSION",
    "SIDECAR_INPUTS",
    "GBuffer",
    "PixelBudget",
    "RenderKey",
    "cache_paths",
    "encode_exr",
    "expected_channels",
    "keep_traced",
    "load_cached",
    "load_render",
    "missing_ao",
    "parse_resolution",
    "render",
    "render_cached",
    "render_sample",
    "sample_view",
    "sidecar_inputs",
    "sparse_paths",
    "store",
    "write_cached",
]

#: The ``node`` a render made in this process records (a Ray worker records its node id).
LOCAL_NODE = "local"

#: ``drawable(key, gbuffer)``: the (H, W) bool mask of the pixels a sample may draw.
Drawable = Callable[[RenderKey, GBuffer], np.ndarray]


def load_render(key: RenderKey, cache_dir: str | os.PathLike[str]) -> GBuffer | None:
    """What the cache holds of ``key``'s render: the full render, else the sparse store (AO
    NaN at the valid pixels it lacks), else None; ``meta["cached"]`` is True and
    ``meta["ao_traced"]`` 0."""
    gb = load_cached(key, cache_dir)
    if gb is None:
        gb = load_sparse(key, cache_dir)
    if gb is not None:
        gb.meta.update(cached=True, ao_traced=0)
    return gb


def missing_ao(gbuffer: GBuffer, pixels: Any = None) -> np.ndarray:
    """The flat indices among ``pixels`` (``None``: every pixel; see
    ``fit._render.check_pixels``) that are valid in ``gbuffer`` and have no AO yet (NaN)."""
    height, width = gbuffer.shape
    valid = gbuffer.valid.reshape(-1) > 0
    want = np.flatnonzero(valid) if pixels is None else check_pixels(pixels, (width, height))
    return want[valid[want] & np.isnan(gbuffer.ao.reshape(-1)[want])]


def _put(image: np.ndarray, pixels: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A copy of ``image`` with ``values`` at the flat indices ``pixels``."""
    out = np.array(image, np.float32)
    out.reshape(-1)[pixels] = values
    return out


def keep_traced(
    gbuffer: GBuffer,
    key: RenderKey,
    cache_dir: str | os.PathLike[str],
    *,
    fresh: bool,
    traced: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> GBuffer:
    """Store ``key``'s render whose AO is known at some pixels, and return it.

    ``fresh``: the G-buffer was just rendered (its ``meta["ao_traced"]`` counts the pixels it
    traced), not loaded; ``traced``: ``fit._render.trace_ao``'s ``(pixels, ao, ao_var)``, filled
    in first. Once AO covers every valid pixel the render becomes the full one
    (:func:`write_cached`; the sparse store is removed); otherwise the sparse store is written
    when anything is new. Sets ``meta["ao_traced"]`` (pixels traced for this call) and
    ``meta["cached"]`` (nothing rendered or traced)."""
    count = int(gbuffer.meta.get("ao_traced", 0)) if fresh else 0
    if traced is not None:
        pixels, ao, ao_var = traced
        # new arrays: a Ray result's are read-only views of its object store
        gbuffer.ao, gbuffer.ao_var = (_put(gbuffer.ao, pixels, ao),
                                      _put(gbuffer.ao_var, pixels, ao_var))
        count += len(pixels)
    if not np.isnan(gbuffer.ao).any():  # every valid pixel traced: the full render
        gbuffer.meta = {k: v for k, v in gbuffer.meta.items() if k not in SPARSE_KEYS}
        write_cached(gbuffer, key.scene, key.view, cache_dir)
        remove_sparse(key.scene, key.view, cache_dir)
    elif count or fresh:
        gbuffer.meta.update(store_sparse(gbuffer, key.scene, key.view, cache_dir))
    gbuffer.meta["ao_traced"] = count
    gbuffer.meta["cached"] = count == 0 and not fresh
    return gbuffer


def render_cached(
    key: RenderKey,
    cache_dir: str | os.PathLike[str] = "out",
    *,
    force: bool = False,
    progress: bool | None = None,
    pixels: Any = None,
) -> GBuffer:
    """:func:`render` of ``key`` through a cache directory.

    Reuses ``<cache_dir>/<stem>.exr`` only when its sidecar ``<stem>.json`` matches every input
    in :data:`SIDECAR_INPUTS` and names the EXR's SHA-256; otherwise (or with ``force``) it
    renders and stores the result crash-safely. The returned ``meta`` has
    ``"cached": True`` when the file was reused, and ``node``: where it was rendered.

    ``pixels`` (flat indices ``row * W + col`` or a ``fit.pixel_sample.PixelSample``): AO is
    needed there only. A matching full render serves as it is. Otherwise the view's sparse store
    (``fit._cache.sparse_paths``) is reused when its inputs all match, and only the requested
    valid pixels it lacks are traced; without one the G-buffer is rendered whole and AO traced
    at the request. AO and AO.var are then a full render's at every stored pixel (at least the
    requested valid ones) and NaN at the other valid pixels; ``meta["ao_traced"]`` counts the
    pixels this call traced, ``meta["ao_pixels"]`` those stored. Once the store covers every
    valid pixel it becomes the full render. Without ``pixels``, a matching sparse store is
    completed (its missing pixels traced) instead of rendering from scratch.
    """
    t0 = time.perf_counter()
    if not force:
        hit = load_cached(key, cache_dir)
        if hit is not None:
            hit.meta["cached"] = True
            if pixels is not None:
                check_pixels(pixels, key.size)
                hit.meta["ao_traced"] = 0
            return hit
    sparse = None if force else load_sparse(key, cache_dir)
    if sparse is None and pixels is None:
        gb = render(key, progress=progress)
        gb.meta["node"] = LOCAL_NODE
        write_cached(gb, key.scene, key.view, cache_dir)
        gb.meta["cached"] = False
        return gb
    traced = None
    if sparse is None:
        gb = render(key, progress=progress, pixels=pixels)
    else:
        gb = sparse
        missing = missing_ao(gb, pixels)
        if len(missing):
            traced = trace_ao(key, missing, progress=progress)
    gb.meta["node"] = LOCAL_NODE
    gb.meta["render_seconds"] = round(time.perf_counter() - t0, 3)
    return keep_traced(gb, key, cache_dir, fresh=sparse is None, traced=traced)


def sample_view(
    gbuffer: GBuffer, budget: int | None, seed: int = 0, *, segment: int = DEFAULT_SEGMENT
) -> PixelSample:
    """The pixel sample of a view: ``budget`` of its valid pixels outside the mask (sky and
    masked pixels are never drawn); see :func:`fit.pixel_sample.sample_pixels`."""
    drawable = gbuffer.valid > 0
    if gbuffer.mask is not None:
        drawable &= gbuffer.mask > 0
    return sample_pixels(drawable, budget, seed, segment=segment)


@dataclass(frozen=True)
class PixelBudget:
    """How a view's pixel sample is drawn: ``pixels`` of its drawable pixels (``None``: all),
    seeded by ``seed``, in row segments of ``segment`` (:func:`fit.pixel_sample.sample_pixels`);
    ``drawable(key, gbuffer)`` (:data:`Drawable`) gives the pixels that may be drawn, by default
    the valid, unmasked ones (:func:`sample_view`)."""

    pixels: int | None
    seed: int = 0
    segment: int = DEFAULT_SEGMENT
    drawable: Drawable | None = None

    def draw(self, key: RenderKey, gbuffer: GBuffer) -> PixelSample:
        """The sample of ``key``'s view, from its G-buffer (AO not needed)."""
        if self.drawable is None:
            return sample_view(gbuffer, self.pixels, self.seed, segment=self.segment)
        return sample_pixels(self.drawable(key, gbuffer), self.pixels, self.seed,
                             segment=self.segment)


def render_sample(
    key: RenderKey,
    cache_dir: str | os.PathLike[str] = "out",
    budget: PixelBudget = PixelBudget(None),
    *,
    force: bool = False,
    progress: bool | None = None,
) -> tuple[GBuffer, PixelSample]:
    """Ground truth of ``key`` under a pixel budget: the whole G-buffer, the sample
    ``budget.draw`` takes of it (:class:`PixelBudget`; the default samples every valid, unmasked
    pixel) and AO traced there, all through the cache (:func:`render_cached`: what a store holds
    is reused, a larger budget traces only the pixels it adds). Returns the G-buffer (AO NaN at
    the valid pixels not traced) and the sample; ``meta["render_seconds"]`` covers both
    steps."""
    t0 = time.perf_counter()
    kw = dict(cache_dir=cache_dir, progress=progress)
    base = render_cached(key, force=force, pixels=np.array([], np.int64), **kw)
    sample = budget.draw(key, base)
    gb = render_cached(key, pixels=sample, **kw)
    gb.meta["render_seconds"] = round(time.perf_counter() - t0, 3)
    gb.meta["ao_traced"] += base.meta["ao_traced"]
    gb.meta["cached"] = bool(base.meta["cached"] and gb.meta["cached"])
    return gb, sample
