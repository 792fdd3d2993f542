"""The native kernel's NumPy-level entry points (tests, the sanitizer build's host): numpy
arrays in, numpy arrays out, over the loader's library (no torch, no JAX).

    cfg = config(recipe, h, w, normals=..., mask=..., soft=..., n_threads=0)
    ao = forward(cfg, z, params, normals=None, mask=None)
    ao, res = forward(cfg, z, params, ..., residual=True)   # res: for vjp(res=)
    ao, t_ao = jvp(cfg, z, params, t_z=None, t_normals=None, t_params=None, ...)
    g_z, g_normals, g_params = vjp(cfg, z, params, g, normals=None, mask=None, res=None, ...)

Arrays are batched: z (B, H, W), normals (B, 3, H, W), mask (B, H, W) bool, params (B, 6) in
`PARAM_ORDER`; a batch stride of 0 (np.broadcast_to) shares an operand across the batch without
a copy. Tangents are (B, K, ...) (t_params (B, K, 6)); outputs are dense and fully batched.

Each of the three takes `pixels=`: flat output-pixel indices row * W + col (1-D int64, strictly
increasing), the same for every batch item. The kernel then evaluates those pixels only: the
per-pixel arrays (H, W) of ao, res, t_ao and vjp's g become (N,), in the order of `pixels`, with
the bits of the whole image's there; vjp's gradients stay whole images, those of the whole
image's VJP with a zero cotangent elsewhere.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._errors import DTypeError, ParameterError, ShapeError
from .._frontend import check_pixel_values
from .._pattern import Recipe
from . import NPARAM, Config, Strides, check, check_image_size, gather_offsets, load, make_config


@dataclass
class NativeConfig:
    """An hdao_config together with the arrays its pointers address (kept alive with it)."""

    struct: Config
    h: int
    w: int
    normals: bool
    mask: bool
    soft: bool
    arrays: tuple = field(default_factory=tuple)

    @property
    def ref(self):
        return ctypes.byref(self.struct)


def config(rec: Recipe, h: int, w: int, *, normals: bool = False, mask: bool = False,
           soft: bool = False, n_threads: int = 0) -> NativeConfig:
    """The native call's configuration for an (h, w) image, the recipe and the effects."""
    check_image_size(h, w)
    offsets = gather_offsets(rec)
    weights = np.ascontiguousarray(rec.weights, dtype=np.float64).reshape(-1, 4)
    s = make_config(h, w, offsets.shape[0], offsets.ctypes.data, weights.ctypes.data, rec.total,
                    normals=normals, mask=mask, soft=soft, n_threads=n_threads)
    return NativeConfig(s, h, w, normals, mask, soft, (offsets, weights))


def params_vector(reject_radius, accept_radius, intensity, normal_scale=0.0, accept_angle=0.0,
                  temperature=None, dtype=np.float64) -> np.ndarray:
    """One batch item's parameters in PARAM_ORDER (temperature 0 in hard mode)."""
    t = 0.0 if temperature is None else temperature
    return np.array([reject_radius, accept_radius, intensity, normal_scale, accept_angle, t],
                    dtype=dtype)


# --- NumPy entry points ----------------------------------------------------------------------


def _dtype(z: np.ndarray) -> np.dtype:
    if z.dtype not in (np.float32, np.float64):
        raise DTypeError(f"z: expected float32 or float64, got {z.dtype}")
    return z.dtype


def _batched(name: str, a, inner: tuple[int, ...], dtype, batch: int | None = None):
    """(array, batch stride in elements) for a (B, *inner) operand with C-contiguous items."""
    if a is None:
        return None, 0
    a = np.asarray(a)
    if a.dtype != dtype:
        raise DTypeError(f"{name}: expected {np.dtype(dtype).name}, got {a.dtype}")
    if a.ndim != len(inner) + 1 or tuple(a.shape[1:]) != inner:
        raise ShapeError(f"{name}: expected shape (B, {', '.join(map(str, inner))}), got "
                         f"{a.shape}")
    if batch is not None and a.shape[0] != batch:
        raise ShapeError(f"{name}: expected batch {batch}, got {a.shape[0]}")
    if a.shape[0] and not a[0].flags.c_contiguous:
        a = np.ascontiguousarray(a)
    stride = 0 if a.shape[0] <= 1 else a.strides[0]
    if stride % a.itemsize:
        a, stride = np.ascontiguousarray(a), int(np.prod(inner)) * a.itemsize
    return a, stride // a.itemsize


def _ptr(a) -> int | None:
    return None if a is None else a.ctypes.data


def _operands(cfg: NativeConfig, z, params, normals, mask):
    z = np.asarray(z)
    dt = _dtype(z)
    h, w = cfg.h, cfg.w
    z, sz = _batched("z", z, (h, w), dt)
    b = z.shape[0]
    if cfg.normals != (normals is not None):
        raise ParameterError(f"normals: the config says normals={cfg.normals}, got "
                             f"{'an array' if normals is not None else 'None'}")
    if cfg.mask != (mask is not None):
        raise ParameterError(f"mask: the config says mask={cfg.mask}, got "
                             f"{'an array' if mask is not None else 'None'}")
    n, sn = _batched("normals", normals, (3, h, w), dt, b)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype == np.bool_:
            mask = mask.view(np.uint8)
    m, sm = _batched("mask", mask, (h, w), np.uint8, b)
    params = np.asarray(params)
    if params.ndim == 1:
        params = np.broadcast_to(params, (b, params.shape[0]))
    p, sp = _batched("params", params, (NPARAM,), dt, b)
    return dt, b, (z, n, m, p), Strides(sz, sn, sm, sp)


def _suffix(dt) -> str:
    return "f64" if dt == np.float64 else "f32"


def pixel_config(cfg: NativeConfig, pixels) -> tuple[Any, int, np.ndarray | None]:
    """(config reference, pixels per output plane, index array kept alive for the call) for
    `pixels`: None (every pixel), or flat indices row * W + col checked here (DTypeError,
    ShapeError, ParameterError naming `pixels`) and set on a copy of the config."""
    if pixels is None:
        return cfg.ref, cfg.h * cfg.w, None
    p = np.asarray(pixels)
    if p.dtype.kind not in "iu":
        raise DTypeError(f"pixels: expected integer flat indices row * W + col, got {p.dtype}")
    if p.ndim != 1:
        raise ShapeError(f"pixels: expected a 1-D array of flat indices row * W + col, got shape "
                         f"{p.shape}")
    if p.dtype.kind == "u" and p.size and p.max() > np.iinfo(np.int64).max:
        raise ParameterError(f"pixels: expected flat indices in [0, {cfg.h * cfg.w}) (H * W)")
    p = np.ascontiguousarray(p, dtype=np.int64)
    check_pixel_values(p, cfg.h * cfg.w)
    struct = Config.from_buffer_copy(cfg.struct)
    struct.has_pixels, struct.n_pixels, struct.pixels = 1, p.size, p.ctypes.data
    return ctypes.byref(struct), p.size, p


def _plane(cfg: NativeConfig, pixels) -> tuple[int, ...]:
    """The shape of one per-pixel plane: (H, W), or (N,) at `pixels`."""
    return (cfg.h, cfg.w) if pixels is None else (pixels.size,)


def forward(cfg: NativeConfig, z, params, normals=None, mask=None, residual: bool = False,
            pixels=None):
    """AO (B, H, W) of prepared camera Z (B, H, W) (+inf sky); with residual=True also the
    residual (B, 2, H, W) that `vjp` can reuse (res=) instead of recomputing the forward. With
    `pixels` (N,): ao (B, N) and res (B, 2, N) at those pixels."""
    lib = load()
    dt, b, (z, n, m, p), s = _operands(cfg, z, params, normals, mask)
    ref, _, px = pixel_config(cfg, pixels)
    plane = _plane(cfg, px)
    ao = np.empty((b, *plane), dtype=dt)
    if residual:
        res = np.empty((b, 2, *plane), dtype=dt)
        check(lib, getattr(lib, f"hdao_forward_res_{_suffix(dt)}")(
            ref, b, s, _ptr(z), _ptr(n), _ptr(m), _ptr(p), _ptr(ao), _ptr(res)))
        return ao, res
    check(lib, getattr(lib, f"hdao_forward_{_suffix(dt)}")(
        ref, b, s, _ptr(z), _ptr(n), _ptr(m), _ptr(p), _ptr(ao)))
    return ao


def jvp(cfg: NativeConfig, z, params, t_z=None, t_normals=None, t_params=None, normals=None,
        mask=None, k: int | None = None, pixels=None) -> tuple[np.ndarray, np.ndarray]:
    """(ao (B, H, W), t_ao (B, K, H, W)) for K tangents of z, normals and the parameters
    (absent ones zero); (B, N) and (B, K, N) at `pixels` (N,)."""
    lib = load()
    dt, b, (z, n, m, p), s = _operands(cfg, z, params, normals, mask)
    ref, _, px = pixel_config(cfg, pixels)
    if k is None:
        given = [a for a in (t_z, t_normals, t_params) if a is not None]
        if not given:
            raise ParameterError("jvp: expected at least one tangent (or k)")
        k = int(np.shape(given[0])[1])
    h, w = cfg.h, cfg.w
    tz, stz = _batched("t_z", t_z, (k, h, w), dt, b)
    tn, stn = _batched("t_normals", t_normals if normals is not None else None, (k, 3, h, w), dt,
                       b)
    if t_params is None:
        t_params = np.broadcast_to(np.zeros((k, NPARAM), dtype=dt), (b, k, NPARAM))
    tp, stp = _batched("t_params", t_params, (k, NPARAM), dt, b)
    ao = np.empty((b, *_plane(cfg, px)), dtype=dt)
    t_ao = np.empty((b, k, *_plane(cfg, px)), dtype=dt)
    check(lib, getattr(lib, f"hdao_jvp_{_suffix(dt)}")(
        ref, b, s, _ptr(z), _ptr(n), _ptr(m), _ptr(p), k, Strides(stz, stn, 0, stp),
        _ptr(tz), _ptr(tn), _ptr(tp), _ptr(ao), _ptr(t_ao)))
    return ao, t_ao


def vjp(cfg: NativeConfig, z, params, g, normals=None, mask=None, need_z: bool = True,
        need_normals: bool = True, need_params: bool = True, res=None, pixels=None):
    """(g_z (B, H, W), g_normals (B, 3, H, W), g_params (B, 6)) for the cotangent g (B, H, W);
    None for an output not needed (g_normals None without normals). res: the forward's
    residual for the same inputs (`forward(..., residual=True)`), or None to recompute it.
    With `pixels` (N,): g (B, N) and res (B, 2, N) at those pixels, the gradients whole."""
    lib = load()
    dt, b, (z, n, m, p), s = _operands(cfg, z, params, normals, mask)
    ref, _, px = pixel_config(cfg, pixels)
    h, w = cfg.h, cfg.w
    plane = _plane(cfg, px)
    g = np.ascontiguousarray(np.broadcast_to(np.asarray(g, dtype=dt), (b, *plane)))
    if np.asarray(g).dtype != dt:
        raise DTypeError(f"g: expected {np.dtype(dt).name}")
    gz = np.empty((b, h, w), dtype=dt) if need_z else None
    gn = np.empty((b, 3, h, w), dtype=dt) if need_normals and normals is not None else None
    gp = np.empty((b, NPARAM), dtype=dt) if need_params else None
    if res is not None:
        res = np.asarray(res)
        if res.dtype != dt or res.shape != (b, 2, *plane):
            raise ShapeError(f"res: expected {np.dtype(dt).name} (B, 2, H, W) ((B, 2, N) at "
                             f"pixels) = {(b, 2, *plane)}, got {res.dtype} {res.shape}")
        res = np.ascontiguousarray(res)
        check(lib, getattr(lib, f"hdao_vjp_res_{_suffix(dt)}")(
            ref, b, s, _ptr(z), _ptr(n), _ptr(m), _ptr(p), _ptr(res), _ptr(g), _ptr(gz),
            _ptr(gn), _ptr(gp)))
        return gz, gn, gp
    check(lib, getattr(lib, f"hdao_vjp_{_suffix(dt)}")(
        ref, b, s, _ptr(z), _ptr(n), _ptr(m), _ptr(p), _ptr(g), _ptr(gz), _ptr(gn),
        _ptr(gp)))
    return gz, gn, gp


def exp(x: np.ndarray) -> np.ndarray:
    """The kernel's vectorised exp (tests of its accuracy; the benchmark's bound)."""
    x = np.ascontiguousarray(x)
    dt = _dtype(x)
    y = np.empty_like(x)
    getattr(load(), f"hdao_exp_{_suffix(dt)}")(_ptr(x), _ptr(y), x.size)
    return y
