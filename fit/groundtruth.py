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
"""

from __future__ import annotations

import os
from typing import Any

from ._cache import (
    RENDERER_VERSION,
    SIDECAR_INPUTS,
    cache_paths,
    encode_exr,
    load_cached,
    sidecar_inputs,
    store,
    write_cached,
)
from ._gbuffer import GBuffer, expected_channels
from ._render import RAY_CHUNK, render
from ._render_args import parse_resolution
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
    "sidecar_inputs",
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
) -> GBuffer:
    """:func:`render` through a cache directory.

    Reuses ``<cache_dir>/<stem>.exr`` only when its sidecar ``<stem>.json`` matches every input
    in :data:`SIDECAR_INPUTS` and names the EXR's SHA-256; otherwise (or with ``force``) it
    renders and stores the result crash-safely. The returned ``meta`` has
    ``"cached": True`` when the file was reused, and ``node``: where it was rendered.
    """
    if not force:
        hit = load_cached(scene, view, resolution, spp, radius, seed, cache_dir)
        if hit is not None:
            hit.meta["cached"] = True
            return hit
    gb = render(scene, view, resolution, spp, radius, seed, progress=progress)
    gb.meta["node"] = LOCAL_NODE
    write_cached(gb, scene, view, cache_dir)
    gb.meta["cached"] = False
    return gb
