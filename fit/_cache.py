"""The ground-truth cache: one ``<stem>.exr`` + ``<stem>.json`` sidecar per scene view.

The sidecar names every render input (:data:`SIDECAR_INPUTS`) and the EXR's SHA-256; a cached
render is reused only when all of them match and the EXR reads back whole. A render is stored
from its encoded EXR bytes (:func:`encode_exr`, :func:`store`), so the bytes written are the
same whether this process rendered them or a worker on another machine did.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from typing import Any

from hdao_diff import atomic_path

from . import _mitsuba
from ._gbuffer import GBuffer, expected_channels
from ._render_args import check_int, check_radius, parse_resolution
from .exr import EXRError, read_exr, read_json, write_exr, write_json
from .scenes import Scene, scene_hash

__all__ = [
    "RENDERER_VERSION",
    "SIDECAR_INPUTS",
    "cache_paths",
    "encode_exr",
    "load_cached",
    "sidecar_inputs",
    "store",
    "write_cached",
]

#: Bump when the estimator or G-buffer definition changes: caches from older versions re-render.
RENDERER_VERSION = 1

#: Sidecar keys that must all match for a cached render to be reused.
SIDECAR_INPUTS = (
    "scene",
    "scene_hash",
    "view",
    "resolution",
    "spp",
    "seed",
    "radius",
    "near",
    "far",
    "effects",
    "mitsuba_version",
    "variant",
    "renderer",
)

#: Meta keys that describe one use of a render, not the file: never stored in the sidecar.
RUN_KEYS = ("cached",)


def sidecar_inputs(
    scene: Scene,
    view: int,
    resolution: Any,
    spp: int,
    seed: int,
    radius: float | None,
) -> dict[str, Any]:
    """The sidecar keys that identify a render (:data:`SIDECAR_INPUTS`), JSON-ready."""
    width, height = parse_resolution(resolution)
    v = scene.check_view(view)
    mi = _mitsuba.mitsuba()
    return {
        "scene": scene.name,
        "scene_hash": scene_hash(scene, view),
        "view": int(view),
        "resolution": [width, height],
        "spp": check_int("spp", spp, 1),
        "seed": check_int("seed", seed, 0),
        "radius": check_radius(scene, radius),
        "near": float(v.near),
        "far": float(v.far),
        "effects": scene.effects,
        "mitsuba_version": str(mi.__version__),
        "variant": str(mi.variant()),
        "renderer": RENDERER_VERSION,
    }


def cache_paths(scene: Scene, view: int, cache_dir: str | os.PathLike[str]) -> tuple[str, str]:
    """(EXR path, sidecar path) of a view in ``cache_dir``: ``<stem>.exr`` and ``<stem>.json``."""
    stem = os.path.join(os.fspath(cache_dir), scene.stem(view))
    return stem + ".exr", stem + ".json"


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_cached(
    scene: Scene,
    view: int,
    resolution: Any,
    spp: int,
    radius: float | None,
    seed: int,
    cache_dir: str | os.PathLike[str],
) -> GBuffer | None:
    """The cached render when its sidecar matches every input and the EXR is intact, else None."""
    exr_path, json_path = cache_paths(scene, view, cache_dir)
    side = read_json(json_path)
    if side is None or not os.path.isfile(exr_path):
        return None
    expected = sidecar_inputs(scene, view, resolution, spp, seed, radius)
    if any(side.get(k) != expected[k] for k in SIDECAR_INPUTS):
        return None
    if side.get("exr_sha256") != _sha256_file(exr_path):
        return None  # an EXR that is not the one this sidecar was written with
    try:
        channels = read_exr(exr_path)
    except EXRError:
        return None
    width, height = expected["resolution"]
    if set(channels) != expected_channels(scene) or channels["Z"].shape != (height, width):
        return None
    return GBuffer.from_channels(channels, side)


def encode_exr(gbuffer: GBuffer) -> bytes:
    """The EXR file of ``gbuffer``'s channels, as bytes (what :func:`store` writes)."""
    with tempfile.TemporaryDirectory(prefix="hdao-exr-") as d:
        path = os.path.join(d, "gbuffer.exr")
        write_exr(path, gbuffer.channels())
        with open(path, "rb") as f:
            return f.read()


def store(
    exr: bytes, meta: dict[str, Any], scene: Scene, view: int, cache_dir: str | os.PathLike[str]
) -> dict[str, Any]:
    """Write EXR bytes and their sidecar as ``<stem>.exr`` + ``<stem>.json``; return the sidecar.

    Both go to temp names in ``cache_dir`` first; then the old sidecar is removed, the EXR
    renamed into place and the sidecar renamed last. At every instant the EXR is either paired
    with its own sidecar (which records its SHA-256) or has none, and an EXR without a matching
    sidecar is never trusted by :func:`load_cached`.
    """
    exr_path, json_path = cache_paths(scene, view, cache_dir)
    side = {k: v for k, v in meta.items() if k not in RUN_KEYS}
    side["exr_sha256"] = hashlib.sha256(exr).hexdigest()
    with atomic_path(json_path, ".json") as tmp_json:  # renamed second (outer)
        with atomic_path(exr_path, ".exr") as tmp_exr:  # renamed first (inner)
            with open(tmp_exr, "wb") as f:
                f.write(exr)
                f.flush()
                os.fsync(f.fileno())
            write_json(tmp_json, side)
            with contextlib.suppress(FileNotFoundError):
                os.remove(json_path)
    return side


def write_cached(
    gbuffer: GBuffer, scene: Scene, view: int, cache_dir: str | os.PathLike[str]
) -> tuple[str, str]:
    """Store a render crash-safely (:func:`store`); return the (EXR, sidecar) paths."""
    gbuffer.meta.update(store(encode_exr(gbuffer), gbuffer.meta, scene, view, cache_dir))
    return cache_paths(scene, view, cache_dir)
