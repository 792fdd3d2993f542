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

Entry points: :func:`render` (always renders) and :func:`render_cached` (reuses an EXR whose
sidecar matches every input). Rays are traced in chunks of :data:`RAY_CHUNK`.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdao_diff._pattern import MSAA_POSITIONS

from . import _mitsuba
from .exr import EXRError, read_exr, read_json, write_exr, write_json
from .scenes import MeshData, Scene, SceneError, scene_hash

__all__ = [
    "RAY_CHUNK",
    "RENDERER_VERSION",
    "SIDECAR_INPUTS",
    "GBuffer",
    "cache_paths",
    "parse_resolution",
    "render",
    "render_cached",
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

#: Rays per traced batch (bounds memory: about 100 bytes per ray in flight).
RAY_CHUNK = 1 << 21

_RAY_EPS = 2.0**-24 * 1500.0  # Mitsuba's float32 RayEpsilon, scaled by the hit's magnitude


# ---------------------------------------------------------------------------------- GBuffer
@dataclass
class GBuffer:
    """One view's ground truth; float32 arrays, (H, W) unless noted.

    ``z``: camera-space Z (+inf on sky); ``ao``, ``ao_var``; ``valid`` (1 hit, 0 sky);
    ``normals`` (3, H, W) camera-space unit normals, facing the viewer (nz < 0), 0 on sky, only
    when the scene declares normals; ``mask`` 1 where HDAO applies, 0 on the declared meshes,
    only when declared; ``msaa`` (S, H, W) camera Z per MSAA sample in D3D standard order, only
    when declared; ``meta`` the sidecar dict.
    """

    z: np.ndarray
    ao: np.ndarray
    ao_var: np.ndarray
    valid: np.ndarray
    normals: np.ndarray | None = None
    mask: np.ndarray | None = None
    msaa: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.z.shape  # type: ignore[return-value]

    def channels(self) -> dict[str, np.ndarray]:
        """EXR channels: ``Z AO AO.var valid`` and, when present, ``N.X N.Y N.Z mask MSAA.k``."""
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
        out = {"Z": f32(self.z), "AO": f32(self.ao), "AO.var": f32(self.ao_var)}
        out["valid"] = f32(self.valid)
        if self.normals is not None:
            for k, axis in enumerate("XYZ"):
                out[f"N.{axis}"] = f32(self.normals[k])
        if self.mask is not None:
            out["mask"] = f32(self.mask)
        if self.msaa is not None:
            for k in range(self.msaa.shape[0]):
                out[f"MSAA.{k}"] = f32(self.msaa[k])
        return out

    @classmethod
    def from_channels(
        cls, channels: dict[str, np.ndarray], meta: dict[str, Any] | None = None
    ) -> GBuffer:
        """Inverse of :meth:`channels`; missing required channels raise ``KeyError``."""
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
        normals = None
        if "N.X" in channels:
            normals = np.stack([f32(channels[f"N.{a}"]) for a in "XYZ"])
        msaa = None
        if "MSAA.0" in channels:
            n = 0
            while f"MSAA.{n}" in channels:
                n += 1
            msaa = np.stack([f32(channels[f"MSAA.{k}"]) for k in range(n)])
        return cls(
            z=f32(channels["Z"]),
            ao=f32(channels["AO"]),
            ao_var=f32(channels["AO.var"]),
            valid=f32(channels["valid"]),
            normals=normals,
            mask=f32(channels["mask"]) if "mask" in channels else None,
            msaa=msaa,
            meta=dict(meta or {}),
        )


# ------------------------------------------------------------------------------ validation
def parse_resolution(resolution: Any) -> tuple[int, int]:
    """``256`` or ``"256"`` -> (256, 256); ``(W, H)``; ``"320x240"`` -> (320, 240)."""
    if isinstance(resolution, str):
        parts = resolution.strip().lower().split("x")
        if len(parts) not in (1, 2) or not all(p.strip().isdigit() for p in parts):
            raise ValueError(f"resolution must look like 256 or 320x240, got {resolution!r}")
        values = [int(p) for p in parts]
    elif isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        values = [int(resolution)]
    elif isinstance(resolution, (tuple, list)) and all(
        isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in resolution
    ):
        values = [int(x) for x in resolution]
    else:
        raise ValueError(f"resolution must be N, (W, H) or 'WxH', got {resolution!r}")
    if len(values) == 1:
        values = values * 2
    if len(values) != 2:
        raise ValueError(f"resolution must be N, (W, H) or 'WxH', got {resolution!r}")
    w, h = values
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ValueError(f"resolution must be between 1 and 16384 per axis, got {w}x{h}")
    return w, h


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_radius(scene: Scene, radius: float | None) -> float:
    r = scene.radius if radius is None else radius
    try:
        r = float(r)
    except (TypeError, ValueError):
        raise ValueError(f"radius must be a number, got {radius!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius must be finite and > 0, got {r}")
    return r


# ------------------------------------------------------------------------- Mitsuba scenes
def _to_mitsuba(mi: Any, name: str, value: Any) -> Any:
    if not isinstance(value, MeshData):
        return value
    props = mi.Properties()
    if value.normals is None:
        props["face_normals"] = True
    mesh = mi.Mesh(
        name,
        len(value.vertices),
        len(value.faces),
        props=props,
        has_vertex_normals=value.normals is not None,
    )
    params = mi.traverse(mesh)
    # the buffers' own types: drjit LLVM arrays, or scalar dynamic arrays in scalar_rgb
    for key, data in (
        ("vertex_positions", value.vertices),
        ("faces", value.faces),
        ("vertex_normals", value.normals),
    ):
        if data is not None:
            params[key] = type(params[key])(data.ravel())
    params.update()
    return mesh


def _load_shapes(mi: Any, shapes: dict[str, Any]) -> Any:
    d: dict[str, Any] = {"type": "scene"}
    for key, value in shapes.items():
        if key in ("type", "integrator", "sensor"):
            continue
        d[key] = _to_mitsuba(mi, key, value)
    return mi.load_dict(d, optimize=False)


_scene_cache: dict[str, tuple[Any, Any]] = {}


def _mitsuba_scenes(mi: Any, scene: Scene) -> tuple[Any, Any]:
    """(ao_scene, depth_scene): the same object unless the scene has depth_shapes."""
    key = scene_hash(scene)
    if key in _scene_cache:
        return _scene_cache[key]
    if scene.xml_path is not None:
        ao = mi.load_file(scene.xml_path, optimize=False)
        depth = ao
    else:
        assert scene.shapes is not None
        ao = _load_shapes(mi, dict(scene.shapes()))
        depth = ao if scene.depth_shapes is None else _load_shapes(mi, dict(scene.depth_shapes()))
    if len(_scene_cache) >= 2:
        _scene_cache.pop(next(iter(_scene_cache)))
    _scene_cache[key] = (ao, depth)
    return ao, depth


def _sensor(mi: Any, scene: Scene, view: int, width: int, height: int) -> Any:
    v = scene.check_view(view)
    return mi.load_dict(
        {
            "type": "perspective",
            "fov": v.fov,
            "fov_axis": "x",
            "near_clip": v.near,
            "far_clip": v.far,
            "to_world": mi.ScalarTransform4f().look_at(
                origin=list(v.origin), target=list(v.target), up=list(v.up)
            ),
            "film": {
                "type": "hdrfilm",
                "width": width,
                "height": height,
                "rfilter": {"type": "box"},
            },
        }
    )


# ----------------------------------------------------------------------------------- tracer
class _Tracer:
    """The few Mitsuba calls the renderer makes, vectorised (LLVM) or one ray at a time."""

    def __init__(self, mi: Any, sensor: Any) -> None:
        self.mi = mi
        self.sensor = sensor
        self.vectorised = not mi.variant().startswith("scalar")
        import drjit as dr

        self.dr = dr

    def _shape_index(self, scene: Any, si_shape: Any) -> np.ndarray:
        dr, mi = self.dr, self.mi
        ids = np.array(dr.reinterpret_array(mi.UInt32, scene.shapes_dr())).ravel()
        lookup = {int(r): k for k, r in enumerate(ids)}
        raw = np.array(dr.reinterpret_array(mi.UInt32, si_shape)).ravel()
        out = np.full(raw.shape, -1, dtype=np.int64)
        for r, k in lookup.items():
            out[raw == r] = k
        return out

    def camera_hits(
        self, scenes: list[Any], px: np.ndarray, py: np.ndarray
    ) -> tuple[np.ndarray, list[dict[str, np.ndarray]]]:
        """Camera rays through film positions (px, py) in [0,1]^2; hits in each scene.

        Returns the world ray directions (3, N) and, per scene, ``valid`` (N,), ``p``, ``ng``,
        ``ns`` (3, N) and ``shape`` (N,) index into ``scene.shapes()`` (-1: no hit).
        """
        mi = self.mi
        if self.vectorised:
            ray, _ = self.sensor.sample_ray(
                0.0, 0.5, mi.Point2f(px.astype(np.float32), py.astype(np.float32)), mi.Point2f(0.5)
            )
            out = []
            for scene in scenes:
                si = scene.ray_intersect(ray)
                out.append(
                    {
                        "valid": np.array(si.is_valid()).astype(bool).ravel(),
                        "p": np.array(si.p, dtype=np.float32).reshape(3, -1),
                        "ng": np.array(si.n, dtype=np.float32).reshape(3, -1),
                        "ns": np.array(si.sh_frame.n, dtype=np.float32).reshape(3, -1),
                        "shape": self._shape_index(scene, si.shape),
                    }
                )
            return np.array(ray.d, dtype=np.float32).reshape(3, -1), out
        # scalar fallback: one ray at a time
        n = len(px)
        dirs = np.zeros((3, n), np.float32)
        out = [
            {
                "valid": np.zeros(n, bool),
                "p": np.zeros((3, n), np.float32),
                "ng": np.zeros((3, n), np.float32),
                "ns": np.zeros((3, n), np.float32),
                "shape": np.full(n, -1, np.int64),
            }
            for _ in scenes
        ]
        names = [{s.id(): k for k, s in enumerate(scene.shapes())} for scene in scenes]
        for i in range(n):
            ray, _ = self.sensor.sample_ray(
                0.0, 0.5, mi.Point2f(float(px[i]), float(py[i])), mi.Point2f(0.5)
            )
            dirs[:, i] = list(ray.d)
            for scene, rec, ids in zip(scenes, out, names, strict=True):
                si = scene.ray_intersect(ray)
                if si.is_valid():
                    rec["valid"][i] = True
                    rec["p"][:, i] = list(si.p)
                    rec["ng"][:, i] = list(si.n)
                    rec["ns"][:, i] = list(si.sh_frame.n)
                    rec["shape"][i] = ids.get(si.shape.id(), -1)
        return dirs, out

    def occluded(self, scene: Any, o: np.ndarray, d: np.ndarray, maxt: float) -> np.ndarray:
        """Shadow-ray test: (3, N) origins and unit directions, hits within ``maxt``."""
        mi = self.mi
        if self.vectorised:
            ray = mi.Ray3f(mi.Point3f(o[0], o[1], o[2]), mi.Vector3f(d[0], d[1], d[2]))
            ray.maxt = mi.Float(maxt)
            return np.array(scene.ray_test(ray)).astype(bool).ravel()
        out = np.zeros(o.shape[1], bool)
        for i in range(o.shape[1]):
            ray = mi.Ray3f(mi.Point3f(*o[:, i].tolist()), mi.Vector3f(*d[:, i].tolist()))
            ray.maxt = maxt
            out[i] = bool(scene.ray_test(ray))
        return out


# ------------------------------------------------------------------------------- sampling
_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def _stream(seed: int, view: int) -> np.uint64:
    key = np.array(
        [(seed * 0x100000001B3 + view * 0x9E37 + 0x5EED) & 0xFFFFFFFFFFFFFFFF], np.uint64
    )
    return _splitmix64(_splitmix64(key))[0]


def _uniforms(stream: np.uint64, ray_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(over="ignore"):
        h = _splitmix64(ray_index.astype(np.uint64) + stream)
    scale = np.float32(2.0**-24)
    u1 = (h >> np.uint64(40)).astype(np.float32) * scale
    u2 = ((h >> np.uint64(16)) & np.uint64(0xFFFFFF)).astype(np.float32) * scale
    return u1, u2


def _cosine_directions(n: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Cosine-weighted unit directions about unit normals ``n`` (3, N) (Duff et al. frame)."""
    r = np.sqrt(u1)
    phi = np.float32(2.0 * np.pi) * u2
    lx, ly = r * np.cos(phi), r * np.sin(phi)
    lz = np.sqrt(np.maximum(np.float32(0.0), np.float32(1.0) - u1))
    nx, ny, nz = n
    sign = np.where(nz >= 0, np.float32(1.0), np.float32(-1.0))
    a = np.float32(-1.0) / (sign + nz)
    b = nx * ny * a
    d = np.empty((3, len(u1)), np.float32)
    d[0] = (np.float32(1.0) + sign * nx * nx * a) * lx + b * ly + nx * lz
    d[1] = sign * b * lx + (sign + ny * ny * a) * ly + ny * lz
    d[2] = -sign * nx * lx - ny * ly + nz * lz
    return d


def _unit(v: np.ndarray) -> np.ndarray:
    length = np.sqrt(np.sum(v * v, axis=0, keepdims=True))
    return v / np.where(length > 0, length, 1.0)


# ----------------------------------------------------------------------------------- render
@contextlib.contextmanager
def _progress(total: int, enabled: bool | None, desc: str) -> Iterator[Callable[[int], None]]:
    from tqdm import tqdm

    bar = tqdm(
        total=total,
        disable=(None if enabled is None else not enabled),
        desc=desc,
        unit="chunk",
        leave=False,
    )
    try:
        yield bar.update
    finally:
        bar.close()


def _pixel_positions(width: int, height: int, idx: np.ndarray, offset=(0.0, 0.0)):
    col = (idx % width).astype(np.float64)
    row = (idx // width).astype(np.float64)
    return (col + 0.5 + offset[0]) / width, (row + 0.5 + offset[1]) / height


def render(
    scene: Scene,
    view: int = 0,
    resolution: Any = (256, 256),
    spp: int = 256,
    radius: float | None = None,
    seed: int = 0,
    *,
    progress: bool | None = None,
) -> GBuffer:
    """Render one view's G-buffer and ground-truth AO (always renders; see :func:`render_cached`).

    ``resolution`` is ``(W, H)``, an int (square) or ``"WxH"``; ``radius`` the world-space AO
    radius (the scene's default when ``None``); ``seed`` selects the random stream; ``progress``
    shows a tqdm bar over ray chunks (``None``: only on a terminal). Returns a :class:`GBuffer`
    whose ``meta`` is the sidecar (with ``render_seconds``).
    """
    t0 = time.perf_counter()
    width, height = parse_resolution(resolution)
    spp = _check_int("spp", spp, 1)
    seed = _check_int("seed", seed, 0)
    r = _check_radius(scene, radius)
    v = scene.check_view(view)
    mi = _mitsuba.mitsuba()
    ao_scene, depth_scene = _mitsuba_scenes(mi, scene)
    depth_names = [s.id() for s in depth_scene.shapes()]
    missing = [m for m in scene.mask if m not in depth_names]
    if missing:
        raise SceneError(
            f"scene {scene.name!r}: mask names unknown shapes {missing}; shapes are {depth_names}"
        )
    masked_index = np.array([k for k, n in enumerate(depth_names) if n in scene.mask], np.int64)
    split = ao_scene is not depth_scene
    sensor = _sensor(mi, scene, view, width, height)
    tracer = _Tracer(mi, sensor)
    to_world = np.array(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
    to_cam = np.linalg.inv(to_world)
    d3d = np.diag([-1.0, 1.0, 1.0])  # Mitsuba camera (+x left) -> D3D view space (+x right)
    point_to_cam = d3d @ to_cam[:3, :3], d3d @ to_cam[:3, 3]
    normal_to_cam = d3d @ to_world[:3, :3].T  # inverse transpose of to_cam's linear part

    n_pix = width * height
    z = np.full(n_pix, np.inf, np.float32)
    valid = np.zeros(n_pix, bool)
    ao = np.ones(n_pix, np.float32)
    ao_var = np.zeros(n_pix, np.float32)
    normals = np.zeros((3, n_pix), np.float32) if scene.normals else None
    mask = np.ones(n_pix, np.float32) if scene.mask else None
    msaa_pos = MSAA_POSITIONS[scene.msaa] if scene.msaa else ()
    msaa = np.full((len(msaa_pos), n_pix), np.inf, np.float32) if scene.msaa else None
    # AO origins per pixel
    origin = np.zeros((3, n_pix), np.float32)
    geo_n = np.zeros((3, n_pix), np.float32)
    shade_n = np.zeros((3, n_pix), np.float32)

    def camera_z(p: np.ndarray) -> np.ndarray:
        return (point_to_cam[0][2] @ p.astype(np.float64) + point_to_cam[1][2]).astype(np.float32)

    prim_chunk = max(1, RAY_CHUNK // (2 if split else 1))
    prim_chunks = range(0, n_pix, prim_chunk)
    spp_pixels = max(1, RAY_CHUNK // spp)
    n_ao_chunks = None  # known after the primary pass
    total_guess = len(prim_chunks) * (1 + len(msaa_pos)) + math.ceil(n_pix / spp_pixels)
    desc = f"{scene.name} view {view} {width}x{height} {spp} spp"
    with _progress(total_guess, progress, desc) as step:
        for start in prim_chunks:
            idx = np.arange(start, min(start + prim_chunk, n_pix))
            px, py = _pixel_positions(width, height, idx)
            scenes = [depth_scene, ao_scene] if split else [depth_scene]
            d, hits = tracer.camera_hits(scenes, px, py)
            base = hits[0]
            fine = hits[-1]
            ok = base["valid"]
            valid[idx] = ok
            z[idx[ok]] = camera_z(base["p"][:, ok])
            if mask is not None:
                mask[idx[ok & np.isin(base["shape"], masked_index)]] = 0.0
            # AO origin: the fine (displaced) hit where there is one, else the base hit
            use_fine = fine["valid"] & ok
            src = {k: np.where(use_fine, fine[k], base[k]) for k in ("p", "ng", "ns")}
            ng = _unit(src["ng"])
            ng = np.where(np.sum(ng * d, axis=0) > 0, -ng, ng)  # face the camera
            ns = _unit(src["ns"])
            ns = np.where(np.sum(ns * ng, axis=0) < 0, -ns, ns)  # into ng's hemisphere
            origin[:, idx] = src["p"]
            geo_n[:, idx] = ng
            shade_n[:, idx] = ns
            if normals is not None:
                nc = _unit((normal_to_cam @ ns.astype(np.float64)).astype(np.float32))
                normals[:, idx[ok]] = nc[:, ok]
            step(1)
            for k, (sx, sy) in enumerate(msaa_pos):
                assert msaa is not None
                spx, spy = _pixel_positions(width, height, idx, (sx / 16.0, sy / 16.0))
                _, (sh,) = tracer.camera_hits([depth_scene], spx, spy)
                msaa[k, idx[sh["valid"]]] = camera_z(sh["p"][:, sh["valid"]])
                step(1)

        # ---- AO: spp cosine rays per valid pixel
        stream = _stream(seed, int(view))
        todo = np.flatnonzero(valid)
        n_ao_chunks = math.ceil(len(todo) / spp_pixels) if len(todo) else 0
        step(max(0, math.ceil(n_pix / spp_pixels) - n_ao_chunks))  # sky-only chunks: nothing
        for start in range(0, len(todo), spp_pixels):
            pix = todo[start : start + spp_pixels]
            rays = np.arange(len(pix) * spp, dtype=np.uint64)
            ray_pix = np.repeat(pix.astype(np.uint64), spp)
            ray_index = ray_pix * np.uint64(spp) + rays % np.uint64(spp)
            u1, u2 = _uniforms(stream, ray_index)
            ns = np.repeat(shade_n[:, pix], spp, axis=1)
            ng = np.repeat(geo_n[:, pix], spp, axis=1)
            p = np.repeat(origin[:, pix], spp, axis=1)
            dirs = _cosine_directions(ns, u1, u2)
            above = np.sum(dirs * ng, axis=0) > 0
            eps = (1.0 + np.max(np.abs(p), axis=0)) * np.float32(_RAY_EPS)
            o = p + ng * eps
            blocked = tracer.occluded(ao_scene, o, dirs, r)
            free = (above & ~blocked).reshape(len(pix), spp)
            mean = free.mean(axis=1)
            ao[pix] = mean
            ao_var[pix] = mean * (1.0 - mean) / max(spp - 1, 1)
            step(1)

    shape = (height, width)
    meta = sidecar_inputs(scene, view, (width, height), spp, seed, r)
    meta["render_seconds"] = round(time.perf_counter() - t0, 3)
    meta["camera"] = v.as_dict()
    return GBuffer(
        z=z.reshape(shape),
        ao=ao.reshape(shape),
        ao_var=ao_var.reshape(shape),
        valid=valid.astype(np.float32).reshape(shape),
        normals=None if normals is None else normals.reshape((3, *shape)),
        mask=None if mask is None else mask.reshape(shape),
        msaa=None if msaa is None else msaa.reshape((len(msaa_pos), *shape)),
        meta=meta,
    )


# ------------------------------------------------------------------------------------ cache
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
        "spp": _check_int("spp", spp, 1),
        "seed": _check_int("seed", seed, 0),
        "radius": _check_radius(scene, radius),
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


def _expected_channels(scene: Scene) -> set[str]:
    names = {"Z", "AO", "AO.var", "valid"}
    if scene.normals:
        names |= {"N.X", "N.Y", "N.Z"}
    if scene.mask:
        names.add("mask")
    if scene.msaa:
        names |= {f"MSAA.{k}" for k in range(scene.msaa)}
    return names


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
    if set(channels) != _expected_channels(scene) or channels["Z"].shape != (height, width):
        return None
    return GBuffer.from_channels(channels, side)


def _temp_name(path: str, suffix: str) -> str:
    fd, tmp = tempfile.mkstemp(
        prefix=f".{os.path.basename(path)}.",
        suffix=f".tmp{suffix}",
        dir=os.path.dirname(os.path.abspath(path)),
    )
    os.close(fd)
    return tmp


def write_cached(
    gbuffer: GBuffer, scene: Scene, view: int, cache_dir: str | os.PathLike[str]
) -> tuple[str, str]:
    """Store a render as ``<stem>.exr`` + ``<stem>.json`` crash-safely; return both paths.

    Both are written to temp names in ``cache_dir`` first; then the old sidecar is removed, the
    EXR renamed into place and the sidecar renamed last. At every instant the EXR is either
    paired with its own sidecar (which records its SHA-256) or has none, and an EXR without a
    matching sidecar is never trusted by :func:`load_cached`.
    """
    exr_path, json_path = cache_paths(scene, view, cache_dir)
    os.makedirs(os.fspath(cache_dir), exist_ok=True)
    tmp_exr = _temp_name(exr_path, ".exr")
    tmp_json = _temp_name(json_path, ".json")
    try:
        write_exr(tmp_exr, gbuffer.channels())
        meta = {k: v for k, v in gbuffer.meta.items() if k != "cached"}
        meta["exr_sha256"] = _sha256_file(tmp_exr)
        write_json(tmp_json, meta)
        with contextlib.suppress(FileNotFoundError):
            os.remove(json_path)
        os.replace(tmp_exr, exr_path)
        os.replace(tmp_json, json_path)
    finally:
        for tmp in (tmp_exr, tmp_json):
            with contextlib.suppress(FileNotFoundError):
                os.remove(tmp)
    gbuffer.meta.update(meta)
    return exr_path, json_path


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
    ``"cached": True`` when the file was reused.
    """
    if not force:
        hit = load_cached(scene, view, resolution, spp, radius, seed, cache_dir)
        if hit is not None:
            hit.meta["cached"] = True
            return hit
    gb = render(scene, view, resolution, spp, radius, seed, progress=progress)
    write_cached(gb, scene, view, cache_dir)
    gb.meta["cached"] = False
    return gb
