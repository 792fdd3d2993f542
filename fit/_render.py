"""The renderer: one view's G-buffer and ray-traced AO at pixel centres (:func:`render`).

A primary pass traces camera rays in chunks (the depth scene, and the AO scene where the scene
splits them) for Z, validity, mask, normals and the AO origins, plus one pass per MSAA sample;
the AO pass then traces ``spp`` cosine-weighted shadow rays per valid pixel. Rays go in
batches of :data:`RAY_CHUNK`; the random numbers do not depend on the batching.

Every ray depends only on its pixel (camera rays through the pixel, AO directions hashed from
(seed, view, pixel, sample)), so AO can be traced at a subset of pixels and equals a full
render's there exactly: :func:`render` with ``pixels`` keeps the G-buffer whole and traces AO at
those pixels only; :func:`trace_ao` traces AO at given pixels alone (camera rays at those
pixels, no G-buffer), to add pixels to an earlier sampled render.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdao_diff._errors import DTypeError, ParameterError, ShapeError
from hdao_diff.pattern import MSAA_POSITIONS

from . import _mitsuba
from ._cache import RenderKey, sidecar_inputs
from ._gbuffer import GBuffer
from ._render_args import check_int, check_radius, parse_resolution
from ._sampling import cosine_directions, pixel_positions, stream, uniforms, unit
from ._tracer import Tracer, mitsuba_scenes, sensor
from .pixel_sample import PixelSample
from .scenes import Scene, SceneError

__all__ = ["RAY_CHUNK", "RenderKey", "check_pixels", "render", "trace_ao"]

#: Rays per traced batch (bounds memory: about 100 bytes per ray in flight).
RAY_CHUNK = 1 << 21

_RAY_EPS = 2.0**-24 * 1500.0  # Mitsuba's float32 RayEpsilon, scaled by the hit's magnitude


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


@dataclass
class _PixelBuffers:
    """Per-slot buffers of one render, flat (N,) or (k, N); filled by the two passes. Slot ``i``
    is film pixel ``pixel[i]`` (every pixel, in order, for a whole G-buffer)."""

    pixel: np.ndarray
    z: np.ndarray
    valid: np.ndarray
    ao: np.ndarray
    ao_var: np.ndarray
    normals: np.ndarray | None
    mask: np.ndarray | None
    msaa: np.ndarray | None
    origin: np.ndarray  # AO ray origins, geometric and shading normals
    geo_n: np.ndarray
    shade_n: np.ndarray

    @classmethod
    def empty(cls, scene: Scene, pixel: np.ndarray, n_msaa: int) -> _PixelBuffers:
        n_pix = len(pixel)
        zeros3 = lambda: np.zeros((3, n_pix), np.float32)
        return cls(
            pixel=pixel,
            z=np.full(n_pix, np.inf, np.float32),
            valid=np.zeros(n_pix, bool),
            ao=np.ones(n_pix, np.float32),
            ao_var=np.zeros(n_pix, np.float32),
            normals=zeros3() if scene.normals else None,
            mask=np.ones(n_pix, np.float32) if scene.mask else None,
            msaa=np.full((n_msaa, n_pix), np.inf, np.float32) if n_msaa else None,
            origin=zeros3(),
            geo_n=zeros3(),
            shade_n=zeros3(),
        )


class _Camera:
    """World -> D3D view space for one sensor (Mitsuba's camera has +x left: x is flipped)."""

    def __init__(self, sensor_obj: Any) -> None:
        to_world = np.array(sensor_obj.world_transform().matrix, dtype=np.float64).reshape(4, 4)
        to_cam = np.linalg.inv(to_world)
        d3d = np.diag([-1.0, 1.0, 1.0])
        self.point = d3d @ to_cam[:3, :3], d3d @ to_cam[:3, 3]
        self.normal = d3d @ to_world[:3, :3].T  # inverse transpose of to_cam's linear part

    def z(self, p: np.ndarray) -> np.ndarray:
        return (self.point[0][2] @ p.astype(np.float64) + self.point[1][2]).astype(np.float32)


def _primary_pass(tracer, camera, f, scenes, masked_index, size, msaa_pos, step) -> None:
    """Camera rays: Z, valid, mask, normals and the AO origins; then one pass per MSAA sample."""
    ao_scene, depth_scene = scenes
    split = ao_scene is not depth_scene
    width, height = size
    n_pix = len(f.pixel)
    chunk = _primary_chunk(split)
    for start in range(0, n_pix, chunk):
        idx = np.arange(start, min(start + chunk, n_pix))
        px, py = pixel_positions(width, height, f.pixel[idx])
        d, hits = tracer.camera_hits([depth_scene, ao_scene] if split else [depth_scene], px, py)
        base, fine = hits[0], hits[-1]
        ok = base["valid"]
        f.valid[idx] = ok
        f.z[idx[ok]] = camera.z(base["p"][:, ok])
        if f.mask is not None:
            f.mask[idx[ok & np.isin(base["shape"], masked_index)]] = 0.0
        # AO origin: the fine (displaced) hit where there is one, else the base hit
        use_fine = fine["valid"] & ok
        src = {k: np.where(use_fine, fine[k], base[k]) for k in ("p", "ng", "ns")}
        ng = unit(src["ng"])
        ng = np.where(np.sum(ng * d, axis=0) > 0, -ng, ng)  # face the camera
        ns = unit(src["ns"])
        ns = np.where(np.sum(ns * ng, axis=0) < 0, -ns, ns)  # into ng's hemisphere
        f.origin[:, idx], f.geo_n[:, idx], f.shade_n[:, idx] = src["p"], ng, ns
        if f.normals is not None:
            nc = unit((camera.normal @ ns.astype(np.float64)).astype(np.float32))
            f.normals[:, idx[ok]] = nc[:, ok]
        step(1)
        for k, (sx, sy) in enumerate(msaa_pos):
            assert f.msaa is not None
            spx, spy = pixel_positions(width, height, f.pixel[idx], (sx / 16.0, sy / 16.0))
            _, (sh,) = tracer.camera_hits([depth_scene], spx, spy)
            f.msaa[k, idx[sh["valid"]]] = camera.z(sh["p"][:, sh["valid"]])
            step(1)


def _primary_chunk(split: bool) -> int:
    return max(1, RAY_CHUNK // (2 if split else 1))


def _ao_pass(tracer, ao_scene, f, spp, radius, key, spp_pixels, step, todo) -> None:
    """``spp`` cosine-weighted shadow rays per slot in ``todo`` (valid slots): AO and the
    variance of its mean."""
    for start in range(0, len(todo), spp_pixels):
        pix = todo[start : start + spp_pixels]
        rays = np.arange(len(pix) * spp, dtype=np.uint64)
        ray_pix = np.repeat(f.pixel[pix].astype(np.uint64), spp)
        ray_index = ray_pix * np.uint64(spp) + rays % np.uint64(spp)
        u1, u2 = uniforms(key, ray_index)
        ns = np.repeat(f.shade_n[:, pix], spp, axis=1)
        ng = np.repeat(f.geo_n[:, pix], spp, axis=1)
        p = np.repeat(f.origin[:, pix], spp, axis=1)
        dirs = cosine_directions(ns, u1, u2)
        above = np.sum(dirs * ng, axis=0) > 0
        eps = (1.0 + np.max(np.abs(p), axis=0)) * np.float32(_RAY_EPS)
        blocked = tracer.occluded(ao_scene, p + ng * eps, dirs, radius)
        mean = (above & ~blocked).reshape(len(pix), spp).mean(axis=1)
        f.ao[pix] = mean
        f.ao_var[pix] = mean * (1.0 - mean) / max(spp - 1, 1)
        step(1)


@dataclass
class _Setup:
    """One view's checked render inputs and its Mitsuba objects."""

    size: tuple[int, int]
    spp: int
    seed: int
    radius: float
    scenes: tuple[Any, Any]  # (ao_scene, depth_scene)
    masked_index: np.ndarray
    sensor: Any
    tracer: Tracer
    msaa_pos: tuple

    @property
    def split(self) -> bool:
        return self.scenes[0] is not self.scenes[1]

    def desc(self, key: RenderKey) -> str:
        width, height = self.size
        return f"{key.scene.name} view {key.view} {width}x{height} {self.spp} spp"

    def meta(self, key: RenderKey, t0: float) -> dict[str, Any]:
        meta = sidecar_inputs(key)
        meta["render_seconds"] = round(time.perf_counter() - t0, 3)
        meta["camera"] = key.scene.check_view(key.view).as_dict()
        return meta


def _setup(key: RenderKey) -> _Setup:
    scene, view = key.scene, key.view
    width, height = parse_resolution(key.resolution)
    spp = check_int("spp", key.spp, 1)
    seed = check_int("seed", key.seed, 0)
    r = check_radius(scene, key.radius)
    scene.check_view(view)
    mi = _mitsuba.mitsuba()
    ao_scene, depth_scene = mitsuba_scenes(mi, scene)
    depth_names = [s.id() for s in depth_scene.shapes()]
    missing = [m for m in scene.mask if m not in depth_names]
    if missing:
        raise SceneError(
            f"scene {scene.name!r}: mask names unknown shapes {missing}; shapes are {depth_names}"
        )
    masked_index = np.array([k for k, n in enumerate(depth_names) if n in scene.mask], np.int64)
    sensor_obj = sensor(mi, scene, view, width, height)
    return _Setup(
        size=(width, height), spp=spp, seed=seed, radius=r, scenes=(ao_scene, depth_scene),
        masked_index=masked_index, sensor=sensor_obj, tracer=Tracer(mi, sensor_obj),
        msaa_pos=MSAA_POSITIONS[scene.msaa] if scene.msaa else (),
    )


def check_pixels(pixels: Any, size: tuple[int, int]) -> np.ndarray:
    """Flat pixel indices ``row * W + col`` of a ``(W, H)`` image as sorted, unique int64.

    ``pixels``: a 1-D integer array-like, or a :class:`fit.pixel_sample.PixelSample` of the same
    image. Raises ``DTypeError`` (not integers), ``ShapeError`` (not 1-D, or a sample of another
    shape) or ``ParameterError`` (an index outside the image), each naming ``pixels``.
    """
    width, height = size
    if isinstance(pixels, PixelSample):
        if pixels.shape != (height, width):
            raise ShapeError(
                f"pixels: a sample of a {pixels.shape} image, the render is {(height, width)}"
            )
        pixels = pixels.pixels
    a = np.asarray(pixels)
    if a.ndim != 1:
        raise ShapeError(f"pixels must be a 1-D array of flat indices, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise DTypeError(f"pixels must be integers (flat indices row * W + col), got {a.dtype}")
    a = np.unique(a.astype(np.int64))
    if a.size and (a[0] < 0 or a[-1] >= width * height):
        raise ParameterError(
            f"pixels must lie in [0, {width * height}) for {width}x{height}, got "
            f"{a[0] if a[0] < 0 else a[-1]}"
        )
    return a


def render(key: RenderKey, *, progress: bool | None = None, pixels: Any = None) -> GBuffer:
    """Render one view's G-buffer and ground-truth AO (always renders; see
    :func:`fit.groundtruth.render_cached`).

    ``key``: the scene, view, resolution, spp, AO radius and seed (:class:`RenderKey`);
    ``progress`` shows a tqdm bar over ray chunks (``None``: only on a terminal). Returns a
    :class:`GBuffer` whose ``meta`` is the sidecar (with ``render_seconds``).

    ``pixels`` (flat indices or a ``PixelSample``, see :func:`check_pixels`): trace AO rays only
    there. The G-buffer stays whole; AO and AO.var equal a full render's at the valid pixels
    traced and are NaN at the other valid pixels (sky keeps 1 and 0); ``meta["ao_traced"]``
    counts the pixels traced.
    """
    t0 = time.perf_counter()
    su = _setup(key)
    width, height = su.size
    n_pix = width * height
    want = None if pixels is None else check_pixels(pixels, su.size)
    f = _PixelBuffers.empty(key.scene, np.arange(n_pix), len(su.msaa_pos))
    n_prim = math.ceil(n_pix / _primary_chunk(su.split))
    spp_pixels = max(1, RAY_CHUNK // su.spp)
    n_ao = math.ceil((n_pix if want is None else len(want)) / spp_pixels)
    with _progress(n_prim * (1 + len(su.msaa_pos)) + n_ao, progress,
                   su.desc(key)) as step:
        _primary_pass(su.tracer, _Camera(su.sensor), f, su.scenes, su.masked_index, su.size,
                      su.msaa_pos, step)
        todo = np.flatnonzero(f.valid) if want is None else want[f.valid[want]]
        step(max(0, n_ao - math.ceil(len(todo) / spp_pixels)))  # sky: nothing to trace
        _ao_pass(su.tracer, su.scenes[0], f, su.spp, su.radius, stream(su.seed, int(key.view)),
                 spp_pixels, step, todo)
    if want is not None:
        untraced = f.valid.copy()
        untraced[todo] = False
        f.ao[untraced] = np.nan
        f.ao_var[untraced] = np.nan

    shape = (height, width)
    meta = su.meta(key, t0)
    if want is not None:
        meta["ao_traced"] = len(todo)
    return GBuffer(
        z=f.z.reshape(shape),
        ao=f.ao.reshape(shape),
        ao_var=f.ao_var.reshape(shape),
        valid=f.valid.astype(np.float32).reshape(shape),
        normals=None if f.normals is None else f.normals.reshape((3, *shape)),
        mask=None if f.mask is None else f.mask.reshape(shape),
        msaa=None if f.msaa is None else f.msaa.reshape((len(su.msaa_pos), *shape)),
        meta=meta,
    )


def trace_ao(
    key: RenderKey, pixels: Any, *, progress: bool | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """AO of ``key``'s render at ``pixels`` alone: camera rays and AO rays there, no G-buffer
    (no MSAA passes).

    Returns ``(pixels, ao, ao_var)``: the sorted unique indices (:func:`check_pixels`) and,
    per index, a full render's AO and AO.var there, exactly (sky: 1 and 0).
    """
    su = _setup(key)
    want = check_pixels(pixels, su.size)
    f = _PixelBuffers.empty(key.scene, want, 0)
    spp_pixels = max(1, RAY_CHUNK // su.spp)
    n_ao = math.ceil(len(want) / spp_pixels)
    with _progress(math.ceil(len(want) / _primary_chunk(su.split)) + n_ao, progress,
                   su.desc(key)) as step:
        _primary_pass(su.tracer, _Camera(su.sensor), f, su.scenes, su.masked_index, su.size,
                      (), step)
        todo = np.flatnonzero(f.valid)
        step(max(0, n_ao - math.ceil(len(todo) / spp_pixels)))
        _ao_pass(su.tracer, su.scenes[0], f, su.spp, su.radius, stream(su.seed, int(key.view)),
                 spp_pixels, step, todo)
    return want, f.ao, f.ao_var
