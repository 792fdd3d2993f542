"""The ground-truth cache: one ``<stem>.exr`` + ``<stem>.json`` sidecar per scene view.

The sidecar names every render input (:data:`SIDECAR_INPUTS`) and the EXR's SHA-256; a cached
render is reused only when all of them match and the EXR reads back whole. A render is stored
from its encoded EXR bytes (:func:`encode_exr`, :func:`store`), so the bytes written are the
same whether this process rendered them or a worker on another machine did.

A render with AO at some pixels only (a pixel budget) is kept apart, as ``<stem>.sparse.exr``
(the whole G-buffer, without the AO channels), ``<stem>.sparse.npz`` (the traced pixels' flat
indices, AO and AO.var) and the sidecar ``<stem>.sparse.json`` (the same inputs, both files'
SHA-256 and the traced count): :func:`store_sparse`, :func:`load_sparse`, :func:`remove_sparse`.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdao_diff import atomic_path

from . import _mitsuba
from ._gbuffer import GBuffer, expected_channels
from ._render_args import check_int, check_radius, parse_resolution
from .exr import EXRError, read_exr, read_json, write_exr, write_json
from .scenes import Scene, scene_hash

__all__ = [
    "AO_CHANNELS",
    "RENDERER_VERSION",
    "SIDECAR_INPUTS",
    "SPARSE_KEYS",
    "RenderKey",
    "cache_paths",
    "encode_exr",
    "load_cached",
    "load_sparse",
    "remove_sparse",
    "sidecar_inputs",
    "sparse_paths",
    "store",
    "store_sparse",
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
RUN_KEYS = ("cached", "ao_traced")

#: The channels a sparse store keeps in its ``.npz`` instead of its G-buffer EXR.
AO_CHANNELS = ("AO", "AO.var")

#: Sidecar keys of a sparse store only (its files' hashes, the traced count).
SPARSE_KEYS = ("gbuffer_sha256", "ao_sha256", "ao_pixels")


@dataclass(frozen=True)
class RenderKey:
    """The inputs that identify one view's render (and its cache entry).

    ``scene``: a :class:`fit.scenes.Scene`; ``view``: its view index; ``resolution``: ``(W, H)``,
    an int (square) or ``"WxH"``; ``spp``: AO rays per pixel; ``radius``: the world-space AO
    radius (``None``: the scene's default); ``seed``: the AO rays' random stream. Checked where
    it is used (:func:`sidecar_inputs`, the renderer), not here.
    """

    scene: Scene
    view: int = 0
    resolution: Any = (256, 256)
    spp: int = 256
    radius: float | None = None
    seed: int = 0

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` of ``resolution`` (``ValueError`` when it is not a resolution)."""
        return parse_resolution(self.resolution)


def sidecar_inputs(key: RenderKey) -> dict[str, Any]:
    """The sidecar keys that identify ``key``'s render (:data:`SIDECAR_INPUTS`), JSON-ready."""
    width, height = key.size
    scene = key.scene
    v = scene.check_view(key.view)
    mi = _mitsuba.mitsuba()
    return {
        "scene": scene.name,
        "scene_hash": scene_hash(scene, key.view),
        "view": int(key.view),
        "resolution": [width, height],
        "spp": check_int("spp", key.spp, 1),
        "seed": check_int("seed", key.seed, 0),
        "radius": check_radius(scene, key.radius),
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


def _matching_sidecar(key: RenderKey, json_path: str,
                      files: tuple[str, ...]) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """(sidecar, expected inputs) when the sidecar exists, every file in ``files`` does and the
    sidecar names every one of ``key``'s inputs; else None."""
    side = read_json(json_path)
    if side is None or not all(os.path.isfile(f) for f in files):
        return None
    expected = sidecar_inputs(key)
    if any(side.get(k) != expected[k] for k in SIDECAR_INPUTS):
        return None
    return side, expected


def load_cached(key: RenderKey, cache_dir: str | os.PathLike[str]) -> GBuffer | None:
    """The cached render when its sidecar matches every input and the EXR is intact, else None."""
    exr_path, json_path = cache_paths(key.scene, key.view, cache_dir)
    found = _matching_sidecar(key, json_path, (exr_path,))
    if found is None:
        return None
    side, expected = found
    if side.get("exr_sha256") != _sha256_file(exr_path):
        return None  # an EXR that is not the one this sidecar was written with
    try:
        channels = read_exr(exr_path)
    except EXRError:
        return None
    width, height = expected["resolution"]
    if set(channels) != expected_channels(key.scene) or channels["Z"].shape != (height, width):
        return None
    return GBuffer.from_channels(channels, side)


def _encode_channels(channels: dict[str, np.ndarray]) -> bytes:
    with tempfile.TemporaryDirectory(prefix="hdao-exr-") as d:
        path = os.path.join(d, "gbuffer.exr")
        write_exr(path, channels)
        with open(path, "rb") as f:
            return f.read()


def encode_exr(gbuffer: GBuffer) -> bytes:
    """The EXR file of ``gbuffer``'s channels, as bytes (what :func:`store` writes)."""
    return _encode_channels(gbuffer.channels())


def _store_files(files: list[tuple[str, bytes]], json_path: str, side: dict[str, Any]) -> None:
    """Write each (path, bytes) and the sidecar through temp names; rename the files, then the
    sidecar last, after removing the old sidecar (so no file is ever paired with a sidecar
    that does not name its hash)."""
    with contextlib.ExitStack() as stack:
        tmp_json = stack.enter_context(atomic_path(json_path, ".json"))  # renamed last
        for path, data in files:
            tmp = stack.enter_context(atomic_path(path, os.path.splitext(path)[1]))
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        write_json(tmp_json, side)
        with contextlib.suppress(FileNotFoundError):
            os.remove(json_path)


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
    _store_files([(exr_path, exr)], json_path, side)
    return side


def write_cached(
    gbuffer: GBuffer, scene: Scene, view: int, cache_dir: str | os.PathLike[str]
) -> tuple[str, str]:
    """Store a render crash-safely (:func:`store`); return the (EXR, sidecar) paths."""
    gbuffer.meta.update(store(encode_exr(gbuffer), gbuffer.meta, scene, view, cache_dir))
    return cache_paths(scene, view, cache_dir)


# --------------------------------------------------------------------------- sparse AO store
def sparse_paths(
    scene: Scene, view: int, cache_dir: str | os.PathLike[str]
) -> tuple[str, str, str]:
    """(G-buffer EXR, AO .npz, sidecar) paths of a view's sparse store in ``cache_dir``."""
    stem = os.path.join(os.fspath(cache_dir), scene.stem(view)) + ".sparse"
    return stem + ".exr", stem + ".npz", stem + ".json"


def store_sparse(
    gbuffer: GBuffer, scene: Scene, view: int, cache_dir: str | os.PathLike[str]
) -> dict[str, Any]:
    """Store a render whose AO is known at some valid pixels (finite there, NaN elsewhere);
    return the sidecar. The G-buffer EXR is rewritten only when the one on disk is not the one
    ``gbuffer.meta`` names (a grown sample rewrites the ``.npz`` and the sidecar alone)."""
    exr_path, npz_path, json_path = sparse_paths(scene, view, cache_dir)
    valid = gbuffer.valid.reshape(-1) > 0
    ao, var = gbuffer.ao.reshape(-1), gbuffer.ao_var.reshape(-1)
    traced = np.flatnonzero(valid & np.isfinite(ao))
    buf = io.BytesIO()
    np.savez(buf, pixels=traced.astype(np.int64), ao=ao[traced].astype(np.float32),
             ao_var=var[traced].astype(np.float32))
    npz = buf.getvalue()
    files = [(npz_path, npz)]
    side = {k: v for k, v in gbuffer.meta.items() if k not in RUN_KEYS}
    old_sha = side.get("gbuffer_sha256")
    if old_sha is None or not os.path.isfile(exr_path) or _sha256_file(exr_path) != old_sha:
        channels = {k: v for k, v in gbuffer.channels().items() if k not in AO_CHANNELS}
        exr = _encode_channels(channels)
        files.insert(0, (exr_path, exr))
        side["gbuffer_sha256"] = hashlib.sha256(exr).hexdigest()
    side["ao_sha256"] = hashlib.sha256(npz).hexdigest()
    side["ao_pixels"] = len(traced)
    _store_files(files, json_path, side)
    return side


def remove_sparse(scene: Scene, view: int, cache_dir: str | os.PathLike[str]) -> None:
    """Delete a view's sparse store (the sidecar first: its files are then never trusted)."""
    exr_path, npz_path, json_path = sparse_paths(scene, view, cache_dir)
    for path in (json_path, npz_path, exr_path):
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)


def _read_npz(path: str, n_pix: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            pixels, ao, var = z["pixels"], z["ao"], z["ao_var"]
    except (OSError, ValueError, KeyError):
        return None
    if pixels.dtype != np.int64 or pixels.ndim != 1 or ao.shape != pixels.shape:
        return None
    if var.shape != pixels.shape or ao.dtype != np.float32 or var.dtype != np.float32:
        return None
    if pixels.size and (pixels[0] < 0 or pixels[-1] >= n_pix or np.any(np.diff(pixels) <= 0)):
        return None
    if not (np.isfinite(ao).all() and np.isfinite(var).all()):
        return None
    return pixels, ao, var


def load_sparse(key: RenderKey, cache_dir: str | os.PathLike[str]) -> GBuffer | None:
    """The sparse store as a :class:`GBuffer` (AO and AO.var NaN at the valid pixels not
    traced) when its sidecar matches every input and both files are the ones it names, else
    None."""
    exr_path, npz_path, json_path = sparse_paths(key.scene, key.view, cache_dir)
    found = _matching_sidecar(key, json_path, (exr_path, npz_path))
    if found is None:
        return None
    side, expected = found
    if (side.get("gbuffer_sha256") != _sha256_file(exr_path)
            or side.get("ao_sha256") != _sha256_file(npz_path)):
        return None
    try:
        channels = read_exr(exr_path)
    except EXRError:
        return None
    width, height = expected["resolution"]
    if (set(channels) != expected_channels(key.scene) - set(AO_CHANNELS)
            or channels["Z"].shape != (height, width)):
        return None
    got = _read_npz(npz_path, width * height)
    if got is None or len(got[0]) != side.get("ao_pixels"):
        return None
    pixels, ao_at, var_at = got
    valid = channels["valid"].reshape(-1) > 0
    if not valid[pixels].all():
        return None
    ao = np.where(valid, np.float32(np.nan), np.float32(1.0)).astype(np.float32)
    var = np.where(valid, np.float32(np.nan), np.float32(0.0)).astype(np.float32)
    ao[pixels], var[pixels] = ao_at, var_at
    channels["AO"], channels["AO.var"] = ao.reshape(height, width), var.reshape(height, width)
    return GBuffer.from_channels(channels, side)
