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

A pixel budget (``fit.pixel_sample``): ``render_cached(..., pixels=sample)`` traces AO rays only
at the sample's pixels (the G-buffer stays whole) and keeps them in a sparse store, which a
later, larger sample grows by its missing pixels alone; the rays depend only on their pixel, so
the AO there equals a full render's exactly. :func:`render_sample` does the whole round for a
budget: the G-buffer, the sample of its valid, unmasked pixels (:func:`sample_view`), the AO.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from ._cache import (
    RENDERER_VERSION,
    SIDECAR_INPUTS,
    SPARSE_KEYS,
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
from .scenes import Scene

__all__ = [
    "LOCAL_NODE",
    "RAY_CHUNK",
    "RENDERER_VERSION",
    "SIDECAR_INPUTS",
    "GBuffer",
    "cache_paths",
    "encode_exr",
    "expected_channels",
    "load_cached",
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


def render_cached(
    scene: Scene,
    view: int = 0,
    resolution: Any = (256, 256),
    spp: int = 256,
    radius: float | None = None,
    seed: int = 0,
    cache_dir: str | os.PathLike[str] = "out",
    *,
    force: bool = False,
    progress: bool | None = None,
    pixels: Any = None,
) -> GBuffer:
    """:func:`render` through a cache directory.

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
        hit = load_cached(scene, view, resolution, spp, radius, seed, cache_dir)
        if hit is not None:
            hit.meta["cached"] = True
            if pixels is not None:
                check_pixels(pixels, parse_resolution(resolution))
                hit.meta["ao_traced"] = 0
            return hit
    sparse = None if force else load_sparse(scene, view, resolution, spp, radius, seed, cache_dir)
    if sparse is None and pixels is None:
        gb = render(scene, view, resolution, spp, radius, seed, progress=progress)
        gb.meta["node"] = LOCAL_NODE
        write_cached(gb, scene, view, cache_dir)
        gb.meta["cached"] = False
        return gb
    if sparse is None:
        gb = render(scene, view, resolution, spp, radius, seed, progress=progress, pixels=pixels)
    else:
        gb = sparse
        valid = gb.valid.reshape(-1) > 0
        want = (np.flatnonzero(valid) if pixels is None
                else check_pixels(pixels, parse_resolution(resolution)))
        ao, var = gb.ao.reshape(-1), gb.ao_var.reshape(-1)
        missing = want[valid[want] & np.isnan(ao[want])]
        if len(missing):
            _, ao[missing], var[missing] = trace_ao(scene, view, resolution, spp, radius, seed,
                                                    missing, progress=progress)
        gb.meta["ao_traced"] = len(missing)
    gb.meta["node"] = LOCAL_NODE
    gb.meta["render_seconds"] = round(time.perf_counter() - t0, 3)
    traced = int(gb.meta["ao_traced"])
    if not np.isnan(gb.ao).any():  # every valid pixel traced: the full render
        meta = {k: v for k, v in gb.meta.items() if k not in SPARSE_KEYS}
        gb.meta = meta
        write_cached(gb, scene, view, cache_dir)
        remove_sparse(scene, view, cache_dir)
    elif traced or sparse is None:
        gb.meta.update(store_sparse(gb, scene, view, cache_dir))
    gb.meta["ao_traced"] = traced
    gb.meta["cached"] = traced == 0 and sparse is not None
    return gb


def sample_view(
    gbuffer: GBuffer, budget: int | None, seed: int = 0, *, segment: int = DEFAULT_SEGMENT
) -> PixelSample:
    """The pixel sample of a view: ``budget`` of its valid pixels outside the mask (sky and
    masked pixels are never drawn); see :func:`fit.pixel_sample.sample_pixels`."""
    drawable = gbuffer.valid > 0
    if gbuffer.mask is not None:
        drawable &= gbuffer.mask > 0
    return sample_pixels(drawable, budget, seed, segment=segment)


def render_sample(
    scene: Scene,
    view: int = 0,
    resolution: Any = (256, 256),
    spp: int = 256,
    radius: float | None = None,
    seed: int = 0,
    cache_dir: str | os.PathLike[str] = "out",
    *,
    budget: int | None,
    sample_seed: int = 0,
    segment: int = DEFAULT_SEGMENT,
    force: bool = False,
    progress: bool | None = None,
) -> tuple[GBuffer, PixelSample]:
    """Ground truth under a pixel budget: the whole G-buffer, a sample of ``budget`` drawable
    pixels (:func:`sample_view` with ``sample_seed``) and AO traced there, all through the cache
    (:func:`render_cached`: what a store holds is reused, a larger budget traces only the pixels
    it adds). ``budget=None`` samples every drawable pixel. Returns the G-buffer (AO NaN at the
    valid pixels not traced) and the sample; ``meta["render_seconds"]`` covers both steps."""
    t0 = time.perf_counter()
    kw = dict(cache_dir=cache_dir, progress=progress)
    base = render_cached(scene, view, resolution, spp, radius, seed, force=force,
                         pixels=np.array([], np.int64), **kw)
    sample = sample_view(base, budget, sample_seed, segment=segment)
    gb = render_cached(scene, view, resolution, spp, radius, seed, pixels=sample, **kw)
    gb.meta["render_seconds"] = round(time.perf_counter() - t0, 3)
    gb.meta["ao_traced"] += base.meta["ao_traced"]
    gb.meta["cached"] = bool(base.meta["cached"] and gb.meta["cached"])
    return gb, sample
