"""Loader of the native CPU kernel (hdao_native.h) and its NumPy-level entry points.

The library is compiled by the install (CMakeLists.txt, scikit-build-core) as the extension
module `hdao_diff._native._lib`; it is found by module name (so editable installs work) and
loaded through ctypes, which releases the GIL during each call. Nothing compiles here: if the
library is absent, `available()` is False and `unavailable_reason()` says why.

`load()` returns the ctypes.CDLL with its prototypes set and the two structs attached as
`lib.hdao_config` and `lib.hdao_strides` (pointer fields take integer addresses), for bindings
that pass framework tensors' data pointers. The functions below take NumPy arrays:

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
import enum
import importlib.util
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._effects import Effects
from .._errors import DTypeError, HDAOError, ParameterError, ShapeError
from .._frontend import check_pixel_values
from .._params import ACCEPT_FLOOR, ANGLE_FLOOR, GATE_CENTRE, PARAM_NAMES
from .._pattern import LANES, NORMAL_PAIRS, Recipe

#: Parameter order of the native calls: PARAM_NAMES, then the temperature.
PARAM_ORDER: tuple[str, ...] = (*PARAM_NAMES, "temperature")
NPARAM = len(PARAM_ORDER)
MODULE = "hdao_diff._native._lib"
#: Test-only: the path of a library built elsewhere to load instead (`make sanitize`'s).
LIB_ENV = "HDAO_NATIVE_LIB"


class NativeError(HDAOError, RuntimeError):
    """The native library is absent, or a call failed for a reason other than its inputs."""


class Status(enum.IntEnum):
    """hdao_status (hdao_native.h): what a native call returns."""

    OK = 0
    PARAMS = 1  # a batch item's parameter values
    ARGUMENT = 2  # a configuration value or option
    SHAPE = 3  # an image size, batch size, tangent count or stride
    ENVIRONMENT = 4  # HDAO_NUM_THREADS or HDAO_ISA
    NO_MEMORY = 5
    INTERNAL = 6


#: The typed error of each status, by value.
STATUS_ERRORS: dict[int, type[HDAOError]] = {
    Status.PARAMS: ParameterError, Status.ARGUMENT: ParameterError, Status.SHAPE: ShapeError,
    Status.ENVIRONMENT: ParameterError, Status.NO_MEMORY: NativeError,
    Status.INTERNAL: NativeError,
}

#: hdao_native.h's size bounds (checked there too): image sides, texels, gathers, tangents.
MAX_SIDE = 1 << 24
MAX_TEXELS = 1 << 34
MAX_GATHERS = 1 << 16
MAX_TANGENTS = 1 << 20


_P = ctypes.c_void_p


class Config(ctypes.Structure):
    _fields_ = [
        ("h", ctypes.c_int32),
        ("w", ctypes.c_int32),
        ("n_gathers", ctypes.c_int32),
        ("offsets", _P),
        ("weights", _P),
        ("lanes", _P),
        ("normal_pairs", _P),
        ("norm", ctypes.c_double),
        ("accept_floor", ctypes.c_double),
        ("angle_floor", ctypes.c_double),
        ("gate_centre", ctypes.c_double),
        ("has_normals", ctypes.c_int32),
        ("has_mask", ctypes.c_int32),
        ("soft", ctypes.c_int32),
        ("n_threads", ctypes.c_int32),
        ("has_pixels", ctypes.c_int32),
        ("n_pixels", ctypes.c_int64),
        ("pixels", _P),
    ]


class Strides(ctypes.Structure):
    _fields_ = [(n, ctypes.c_int64) for n in ("z", "normals", "mask", "params")]


_I32, _I64 = ctypes.c_int32, ctypes.c_int64


def _prototypes(lib: ctypes.CDLL) -> None:
    cfg = ctypes.POINTER(Config)
    lib.hdao_last_error.restype = ctypes.c_char_p
    lib.hdao_last_error.argtypes = []
    lib.hdao_isa.restype = ctypes.c_char_p
    lib.hdao_isa.argtypes = []
    lib.hdao_default_threads.restype = _I32
    lib.hdao_default_threads.argtypes = []
    lib.hdao_check_environment.restype = _I32
    lib.hdao_check_environment.argtypes = []
    lib.hdao_kernel_constants.restype = _I32
    lib.hdao_kernel_constants.argtypes = [_I32, _P, _I32]
    for t in ("f32", "f64"):
        f = getattr(lib, f"hdao_forward_{t}")
        f.restype, f.argtypes = _I32, [cfg, _I64, Strides, _P, _P, _P, _P, _P]
        f = getattr(lib, f"hdao_jvp_{t}")
        f.restype = _I32
        f.argtypes = [cfg, _I64, Strides, _P, _P, _P, _P, _I32, Strides, _P, _P, _P, _P, _P]
        f = getattr(lib, f"hdao_vjp_{t}")
        f.restype, f.argtypes = _I32, [cfg, _I64, Strides, _P, _P, _P, _P, _P, _P, _P, _P]
        f = getattr(lib, f"hdao_forward_res_{t}")
        f.restype, f.argtypes = _I32, [cfg, _I64, Strides, _P, _P, _P, _P, _P, _P]
        f = getattr(lib, f"hdao_vjp_res_{t}")
        f.restype, f.argtypes = _I32, [cfg, _I64, Strides, _P, _P, _P, _P, _P, _P, _P, _P, _P]
        f = getattr(lib, f"hdao_exp_{t}")
        f.restype, f.argtypes = None, [_P, _P, _I64]
    lib.hdao_config = Config
    lib.hdao_strides = Strides


_state: dict[str, Any] = {}


def load() -> ctypes.CDLL:
    """The library (loaded once); raises NativeError saying why when it cannot be loaded, and
    ParameterError when HDAO_NUM_THREADS or HDAO_ISA holds an invalid value."""
    if "lib" in _state:
        lib = _state["lib"]
        check(lib, lib.hdao_check_environment())
        return lib
    if "why" in _state:
        raise NativeError(_state["why"])
    try:
        path = os.environ.get(LIB_ENV)
        if not path:
            spec = importlib.util.find_spec(MODULE)
            if spec is None or not spec.origin:
                raise NativeError(f"{MODULE} is not built (install the package with `pip "
                                  "install -e .` or `make setup` to compile it)")
            path = spec.origin
        lib = ctypes.CDLL(path)
        _prototypes(lib)
    except (OSError, AttributeError, ImportError, NativeError) as exc:
        _state["why"] = f"{type(exc).__name__}: {exc}"
        raise NativeError(_state["why"]) from exc
    _state["lib"] = lib
    check(lib, lib.hdao_check_environment())
    return lib


def available() -> bool:
    """Whether the library loaded (a bad HDAO_NUM_THREADS or HDAO_ISA still raises)."""
    try:
        load()
    except NativeError:
        return False
    return True


def unavailable_reason() -> str | None:
    """Why the library did not load (None when it did)."""
    return None if available() else _state["why"]


def isa() -> str:
    """The SIMD code path the library runs: "avx512", "avx2" or "baseline"."""
    return load().hdao_isa().decode()


def default_threads() -> int:
    return int(load().hdao_default_threads())


# --- configuration ---------------------------------------------------------------------------

_LANES = np.ascontiguousarray(LANES, dtype=np.int32)
_PAIRS = np.ascontiguousarray(NORMAL_PAIRS, dtype=np.int32)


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


def check_image_size(h: int, w: int) -> None:
    """ShapeError unless an (h, w) image is within the native kernel's size bounds."""
    if not (1 <= h <= MAX_SIDE and 1 <= w <= MAX_SIDE and h * w <= MAX_TEXELS):
        raise ShapeError(f"h, w: expected an image of 1..{MAX_SIDE} texels per side and at most "
                         f"{MAX_TEXELS} in all, got ({h}, {w})")


_INT32 = np.iinfo(np.int32)


def gather_offsets(rec: Recipe) -> np.ndarray:
    """The recipe's gather offsets as the kernel's (G, 2) int32 (ParameterError naming the
    kernel scale when they do not fit)."""
    g = np.asarray(rec.gathers, dtype=np.int64).reshape(-1, 2)
    if g.size and (g.min() < _INT32.min or g.max() > _INT32.max):
        raise ParameterError(f"kernel_scale: {rec.kernel_scale} gives gather offsets beyond "
                             "32 bits")
    return np.ascontiguousarray(g, dtype=np.int32)


def make_config(h: int, w: int, n_gathers: int, offsets: int, weights: int, total: float, *,
                normals: bool, mask: bool, soft: bool, n_threads: int) -> Config:
    """The hdao_config struct for a recipe at the addresses `offsets` ((G, 2) int32) and
    `weights` ((G, 4) float64), which the caller keeps alive; the tables the core shares
    (lanes, normal pairs, soft-test floors) filled in here, once for every binding."""
    check_image_size(h, w)
    return Config(
        h=h, w=w, n_gathers=n_gathers, offsets=offsets, weights=weights,
        lanes=_LANES.ctypes.data, normal_pairs=_PAIRS.ctypes.data,
        norm=Effects(normals=normals).normalisation * total, accept_floor=ACCEPT_FLOOR,
        angle_floor=ANGLE_FLOOR, gate_centre=GATE_CENTRE, has_normals=int(normals),
        has_mask=int(mask), soft=int(soft), n_threads=int(n_threads),
    )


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


def check(lib, rc: int) -> None:
    """Raises the typed error of a native call's status (by value), with its message."""
    if rc == Status.OK:
        return
    msg = lib.hdao_last_error().decode()
    raise STATUS_ERRORS.get(rc, NativeError)(f"native kernel: {msg}")


_check = check  # the bindings' name for it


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


KERNEL_CONSTANTS = ("cut", "lim", "sigmoid_arg", "reflect_arg", "reflect_margin", "reflect_cap",
                    "sky")


def kernel_constants(dtype) -> dict[str, float]:
    """The kernel's constants for a compute dtype (hdao_kernel_constants), by name."""
    out = np.zeros(len(KERNEL_CONSTANTS))
    n = load().hdao_kernel_constants(np.dtype(dtype).itemsize, out.ctypes.data, out.size)
    if n != len(KERNEL_CONSTANTS):
        raise NativeError(f"hdao_kernel_constants: expected {len(KERNEL_CONSTANTS)}, got {n}")
    return dict(zip(KERNEL_CONSTANTS, out.tolist(), strict=True))


def exp(x: np.ndarray) -> np.ndarray:
    """The kernel's vectorised exp (tests of its accuracy; the benchmark's bound)."""
    x = np.ascontiguousarray(x)
    dt = _dtype(x)
    y = np.empty_like(x)
    getattr(load(), f"hdao_exp_{_suffix(dt)}")(_ptr(x), _ptr(y), x.size)
    return y
