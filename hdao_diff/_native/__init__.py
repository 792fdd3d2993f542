"""Loader of the native CPU kernel (hdao_native.h): its library, structs, status codes, size
bounds and configuration builder. The NumPy-level entry points are in `numpy_binding` (and
re-exported here).

The library is compiled by the install (CMakeLists.txt, scikit-build-core) as the extension
module `hdao_diff._native._lib`; it is found by module name (so editable installs work) and
loaded through ctypes, which releases the GIL during each call. Nothing compiles here: if the
library is absent, `available()` is False and `unavailable_reason()` says why.

`load()` returns the ctypes.CDLL with its prototypes set and the two structs attached as
`lib.hdao_config` and `lib.hdao_strides` (pointer fields take integer addresses), for bindings
that pass framework tensors' data pointers; `numpy_binding`'s functions take NumPy arrays (its
docstring lists them).
"""

from __future__ import annotations

import ctypes
import enum
import importlib.util
import os
from typing import Any

import numpy as np

from .._effects import Effects
from .._errors import HDAOError, ParameterError, ShapeError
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
    lib.hdao_scratch_kept.restype = _I64
    lib.hdao_scratch_kept.argtypes = []
    lib.hdao_scratch_release.restype = None
    lib.hdao_scratch_release.argtypes = []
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


def check(lib, rc: int) -> None:
    """Raises the typed error of a native call's status (by value), with its message."""
    if rc == Status.OK:
        return
    msg = lib.hdao_last_error().decode()
    raise STATUS_ERRORS.get(rc, NativeError)(f"native kernel: {msg}")


_check = check  # the bindings' name for it


KERNEL_CONSTANTS = ("cut", "lim", "sigmoid_arg", "reflect_arg", "reflect_margin", "reflect_cap",
                    "sky")


def kernel_constants(dtype) -> dict[str, float]:
    """The kernel's constants for a compute dtype (hdao_kernel_constants), by name."""
    out = np.zeros(len(KERNEL_CONSTANTS))
    n = load().hdao_kernel_constants(np.dtype(dtype).itemsize, out.ctypes.data, out.size)
    if n != len(KERNEL_CONSTANTS):
        raise NativeError(f"hdao_kernel_constants: expected {len(KERNEL_CONSTANTS)}, got {n}")
    return dict(zip(KERNEL_CONSTANTS, out.tolist(), strict=True))


# The NumPy entry points, re-exported (they need the loader above).
from .numpy_binding import (  # noqa: E402, F401
    NativeConfig,
    config,
    exp,
    forward,
    jvp,
    params_vector,
    pixel_config,
    vjp,
)
