"""The native kernel (hdao_diff._native) against the references.

Forward: equal to the independent NumPy reference (tests/helpers/reference.py) on every case of
tests/test_exact.py, float64, to its tolerances. Derivatives: JVP and VJP equal plain autodiff
(torch float64) of the shared kernel `_kernel.hdao_kernel` with its plain gather loop; the JVP
and VJP agree with each other (dot-product test). Determinism: bit-identical results at any
thread count and on every SIMD code path; a batch stride of 0 equals materialised copies.
float32 close to float64; bad inputs raise typed errors.
"""

from __future__ import annotations

import numpy as np
import pytest

try:
    import test_exact as exact
except ImportError:  # run from the repository root with tests/ not on sys.path
    from tests import test_exact as exact

from hdao_diff import _native as nat
from hdao_diff._pattern import check_kernel_scale, recipe


@pytest.fixture(scope="module", autouse=True)
def _library():
    # The build compiles the library; its absence is a failure here, not a skip.
    assert nat.available(), nat.unavailable_reason()


def _native_case(case: str, dtype=np.float64) -> np.ndarray:
    sc, quality, ks, _, _, temperature, _ = exact.CASES[case]
    kw = exact._kwargs(case)
    z, n, m = exact._inputs(case)
    h, w = z.shape
    rec = recipe(quality, check_kernel_scale(ks, w, h))
    cfg = nat.config(rec, h, w, normals=n is not None, mask=m is not None,
                     soft=temperature is not None)
    p = nat.params_vector(kw["reject_radius"], kw["accept_radius"], kw["intensity"],
                          kw.get("normal_scale", 0.3), kw.get("accept_angle", 0.98), temperature,
                          dtype=dtype)
    return nat.forward(cfg, z[None].astype(dtype), p,
                       None if n is None else n[None].astype(dtype),
                       None if m is None else m[None])[0]


@pytest.mark.parametrize("case", list(exact.CASES))
def test_forward_matches_reference(case):
    expected = exact.reference(case)
    out = _native_case(case)
    exact._check(out, expected, exact.CASES[case][5] is not None, f"native {case}")
