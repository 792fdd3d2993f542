"""The comparisons the tests share, with their tolerances (kept here, in one place).

- `check_ao`: a backend's AO against the independent NumPy reference, pixel by pixel, naming the
  worst pixels on failure. Hard mode agrees to summation-order ulps, soft mode (sigmoids of
  ratios, evaluated in another order) a little less closely.
- `assert_close_scaled`: two float64 implementations of the same maths (a fast path and the
  plain kernel), compared relative to the expected array's largest magnitude: gradients with
  respect to short normals reach 1e13, so a fixed absolute tolerance would mean nothing there.
- `assert_close`: element-wise relative and absolute tolerance, for the native kernel against
  plain autodiff (`NATIVE_*`) and the framework bindings against each other (`BINDING_*`).
"""

from __future__ import annotations

import numpy as np
import pytest

__all__ = ["BINDING_ATOL", "BINDING_RTOL", "HARD_ATOL", "NATIVE_ATOL", "NATIVE_RTOL",
           "SCALED_ATOL", "SOFT_ATOL", "assert_bindings_close", "assert_close",
           "assert_close_scaled", "assert_native_close", "check_ao"]

HARD_ATOL = 1e-12
SOFT_ATOL = 1e-10
#: float64: the fast and plain paths differ only in summation order, a few 1e-15 of an array's
#: largest magnitude.
SCALED_ATOL = 1e-12
#: float64: the native kernel's values, JVPs and VJPs against plain autodiff of the definition.
NATIVE_RTOL = NATIVE_ATOL = 1e-9
#: float64: the torch and JAX bindings' kernels (native, compiled, plain) against each other.
BINDING_RTOL = BINDING_ATOL = 1e-10


def check_ao(out: np.ndarray, expected: np.ndarray, soft: bool, what: str = "") -> None:
    """out equals the reference to HARD_ATOL (hard mode) or SOFT_ATOL (soft mode)."""
    atol = SOFT_ATOL if soft else HARD_ATOL
    assert out.shape == expected.shape
    assert np.all(np.isfinite(out)), what
    err = np.abs(out - expected)
    if err.max() > atol:
        idx = np.unravel_index(int(np.argmax(err)), err.shape)
        bad = np.argwhere(err > atol)
        pytest.fail(
            f"{what}: {len(bad)} pixels differ by > {atol}; worst at {tuple(map(int, idx))}: "
            f"backend {out[idx]!r} vs reference {expected[idx]!r}; first few: "
            + ", ".join(
                f"{tuple(map(int, p))}: {out[tuple(p)]!r} vs {expected[tuple(p)]!r}"
                for p in bad[:5]
            )
        )


def assert_close_scaled(a, b, what: str, atol: float = SCALED_ATOL) -> None:
    """Same shape, a finite, and |a - b| <= atol * max(1, max |b|) everywhere."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    assert np.all(np.isfinite(a)), what
    scale = max(1.0, float(np.abs(b).max()))
    np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=atol, err_msg=what)


def assert_close(a, b, what: str, *, rtol: float, atol: float) -> None:
    """Same shape, a finite, and |a - b| <= atol + rtol * |b| everywhere."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    assert np.all(np.isfinite(a)), what
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=what)


def assert_native_close(a, b, what: str) -> None:
    """`assert_close` to the native kernel's tolerances (NATIVE_RTOL, NATIVE_ATOL)."""
    assert_close(a, b, what, rtol=NATIVE_RTOL, atol=NATIVE_ATOL)


def assert_bindings_close(a, b, what: str) -> None:
    """`assert_close` to the bindings' tolerances (BINDING_RTOL, BINDING_ATOL)."""
    assert_close(a, b, what, rtol=BINDING_RTOL, atol=BINDING_ATOL)
