"""Shape and dtype guards shared by both backends (they pass shapes and dtype kinds in)."""

from __future__ import annotations

import math

import numpy as np

from ._errors import DTypeError, ParameterError, ShapeError

# dtype kinds as NumPy spells them: f float, i/u integer, c complex, b bool.
_KIND_NAMES = {"i": "an integer", "u": "an unsigned integer", "c": "a complex", "b": "a bool"}


def check_float(name: str, kind: str, dtype: object) -> None:
    if kind != "f":
        raise DTypeError(
            f"{name}: expected a floating-point dtype (float16/bfloat16/float32/float64), "
            f"got {_KIND_NAMES.get(kind, 'a non-float')} dtype {dtype}"
        )


def check_bool(name: str, kind: str, dtype: object) -> None:
    if kind != "b":
        raise DTypeError(f"{name}: expected a bool dtype (True where HDAO applies), got {dtype}")


def image_size(name: str, shape: tuple[int, ...], lead: tuple[str, ...], channels: int) -> None:
    """Check `shape` is lead dims + (channels, H, W) or lead + (H, W) when channels == 0."""
    want = (*lead, *(("C",) if channels else ()), "H", "W")
    if len(shape) != len(want):
        raise ShapeError(
            f"{name}: expected shape ({', '.join(want)})"
            + (f" with C={channels}" if channels else "")
            + f", got {tuple(shape)}"
        )
    if channels and shape[len(lead)] != channels:
        raise ShapeError(
            f"{name}: expected {channels} channel(s) at dim {len(lead)} "
            f"(shape ({', '.join(want)})), got {tuple(shape)}"
        )
    if shape[-1] < 1 or shape[-2] < 1:
        raise ShapeError(f"{name}: expected a non-empty image, got shape {tuple(shape)}")


def same_size(name: str, shape: tuple[int, ...], ref_name: str, ref: tuple[int, ...]) -> None:
    if tuple(shape) != tuple(ref):
        raise ShapeError(
            f"{name}: expected batch and spatial size {tuple(ref)} to match {ref_name}, "
            f"got {tuple(shape)}"
        )


def compute_dtype_name(dtype_name: str) -> str:
    """float64 stays float64; every other float (float16, bfloat16, float32) computes in float32."""
    return "float64" if dtype_name == "float64" else "float32"


def compute_value(name: str, value: float, dtype_name: str) -> float:
    """A concrete parameter as the kernel computes with it: `value` rounded to the compute
    dtype. A finite value that overflows there (to inf), or a nonzero one that underflows (to
    0), is a ParameterError: the range checks then run on what the kernel will see."""
    with np.errstate(over="ignore", under="ignore"):
        cast = float(np.asarray(value, dtype=dtype_name))
    info = np.finfo(dtype_name)
    if math.isfinite(value) and not math.isfinite(cast):
        raise ParameterError(f"{name}: {value!r} overflows {dtype_name}, the dtype the kernel "
                             f"computes in (largest {float(info.max):.4g})")
    if value != 0 and cast == 0:
        raise ParameterError(f"{name}: {value!r} underflows {dtype_name}, the dtype the kernel "
                             f"computes in, to 0 (smallest {float(info.smallest_subnormal):.4g})")
    return cast


def representable(xp, value, cast):
    """Element-wise: `cast` (`value` in the compute dtype) neither overflowed nor underflowed
    (`compute_value`'s test, for traced values)."""
    return ~((xp.isfinite(value) & ~xp.isfinite(cast)) | ((value != 0) & (cast == 0)))


def bad_values(xp, a, finite: bool):
    """(the forbidden values of a, what is expected): NaN and -inf; with finite, +inf too."""
    if finite:
        return ~xp.isfinite(a), "finite values (no NaN or inf)"
    return xp.isnan(a) | (a == -xp.inf), "no NaN or -inf values"


def check_array(name: str, x: object, ops) -> None:
    """x is an array of the backend `ops` (`ops.is_array`; `ops.ARRAY` says which)."""
    if not ops.is_array(x):
        raise ShapeError(f"{name}: expected {ops.ARRAY}, got {type(x).__name__}")
