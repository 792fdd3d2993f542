"""Property test of the native kernel's NumPy-level entry points over their arguments.

Shapes, batch sizes and strides (shared and reversed items), dtypes, kernel scales up to the
32-bit offset limit, temperatures, radii, intensities, sky and NaN texels, normals and mask:
every call either raises a typed error (HDAOError) or returns finite values equal to the NumPy
reference (tests/helpers/reference.py); arguments drawn from the valid ranges never raise; the
JVP's value is the forward's, and JVP and VJP agree (dot-product test, float64).

Derandomised (a fixed sequence of examples); HDAO_FUZZ_EXAMPLES sets their number (`make
sanitize` runs many under ASan + UBSan). NumPy only: no torch or JAX import.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

try:
    from helpers import reference as ref
except ImportError:  # run from the repository root with tests/ not on sys.path
    from tests.helpers import reference as ref

from hdao_diff import _native as nat
from hdao_diff._errors import HDAOError
from hdao_diff._pattern import recipe

EXAMPLES = int(os.environ.get("HDAO_FUZZ_EXAMPLES", "60"))
F64_ATOL, F32_ATOL = 1e-9, 2e-4  # float32 against the float64 reference of its rounded inputs

BAD_FLOATS = [0.0, -0.5, math.nan, math.inf, -math.inf, 1e-300, 1e300]


def _maybe_bad(good, bad_prob_marker: list):
    """good values, or (rarely) a bad one; records in bad_prob_marker when a bad one is drawn."""
    return st.one_of(good, good, good, st.sampled_from(BAD_FLOATS).map(
        lambda v: (bad_prob_marker.append(v), v)[1]))


@st.composite
def cases(draw):
    bad: list = []
    case = {
        "dtype": draw(st.sampled_from([np.float64, np.float32])),
        "h": draw(st.integers(1, 24)), "w": draw(st.integers(1, 9)),
        "batch": draw(st.integers(0, 3)),
        "quality": draw(st.integers(1, 4)),
        "ks": tuple(draw(st.one_of(st.floats(0.0, 4.0), st.sampled_from([1e3, 3.0e8])))
                    for _ in range(2)),
        "soft": draw(st.booleans()),
        "normals": draw(st.booleans()), "mask": draw(st.booleans()),
        "share": draw(st.booleans()), "reverse": draw(st.booleans()),
        "sky": draw(st.floats(0.0, 0.5)), "nan": draw(st.booleans()),
        "seed": draw(st.integers(0, 2**31 - 1)),
    }
    case["reject"] = draw(_maybe_bad(st.floats(0.02, 1.5), bad))
    case["accept"] = draw(_maybe_bad(st.floats(0.0, 0.3), bad))
    case["intensity"] = draw(_maybe_bad(st.floats(0.0, 5.0), bad))
    case["normal_scale"] = draw(st.floats(-1.0, 1.0))
    case["accept_angle"] = draw(st.floats(-1.0, 1.0))
    case["temperature"] = draw(_maybe_bad(st.floats(0.002, 3.0), bad)) if case["soft"] else None
    # a bad value where the kernel ignores it (accept, intensity) may still be legal: zero,
    # negative and tiny accept radii and intensities are values like any other
    case["bad"] = bool(bad)
    return case


def _inputs(c):
    rng = np.random.default_rng(c["seed"])
    h, w, b = c["h"], c["w"], c["batch"]
    nb = 1 if c["share"] else b
    z = 1.0 + 0.2 * rng.random((nb, h, w)) + 0.02 * rng.standard_normal((nb, h, w))
    z[rng.random((nb, h, w)) < c["sky"]] = np.inf
    if c["nan"] and z.size:
        z.flat[rng.integers(z.size)] = np.nan
    n = rng.standard_normal((nb, 3, h, w)) if c["normals"] else None
    m = rng.random((nb, h, w)) < 0.8 if c["mask"] else None
    if c["share"]:
        z, n, m = (None if a is None else np.broadcast_to(a, (b, *a.shape[1:])) for a in (z, n, m))
    dt = c["dtype"]
    z = z.astype(dt)
    n = None if n is None else n.astype(dt)
    if c["reverse"]:  # items that are not C-contiguous
        z = z[:, ::-1]
        n = None if n is None else n[:, :, ::-1]
        m = None if m is None else m[:, ::-1]
    return z, n, m


def _params(c):
    """The parameters in the compute dtype (a huge value overflows to inf there, quietly)."""
    p = nat.params_vector(c["reject"], c["accept"], c["intensity"], c["normal_scale"],
                          c["accept_angle"], c["temperature"])
    with np.errstate(over="ignore"):
        return p.astype(c["dtype"])


def _reference(c, z, n, m, p):
    """The reference per item, from the values the kernel computes with (its dtype's)."""
    out = []
    f = [float(v) for v in p]
    for i in range(z.shape[0]):
        out.append(ref.reference_hdao(
            z[i].astype(np.float64), f[0], f[1], f[2], quality=c["quality"],
            kernel_scale=c["ks"], normals=None if n is None else n[i].astype(np.float64),
            normal_scale=f[3], accept_angle=f[4], mask=None if m is None else m[i],
            temperature=f[5] if c["soft"] else None))
    return np.stack(out) if out else np.zeros((0, c["h"], c["w"]))


def _threshold_free(c) -> bool:
    """Hard mode's thresholds may flip where float32 rounds a difference: compare exactly
    only in float64, or soft."""
    return c["soft"] or c["dtype"] == np.float64


@settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(cases())
def test_native_is_right_or_a_typed_error(c):
    z, n, m = _inputs(c)
    p = _params(c)
    h, w = c["h"], c["w"]
    cfg = nat.config(recipe(c["quality"], c["ks"]), h, w, normals=n is not None,
                     mask=m is not None, soft=c["soft"], n_threads=1 + c["seed"] % 3)
    try:
        ao = nat.forward(cfg, z, p, n, m)
    except HDAOError as e:
        assert c["bad"], f"valid arguments raised {type(e).__name__}: {e}"
        return
    assert ao.shape == (c["batch"], h, w) and ao.dtype == c["dtype"]
    assert np.isfinite(ao).all(), "a non-finite output without an error"
    if _threshold_free(c):
        want = _reference(c, z, n, m, p)
        atol = F64_ATOL if c["dtype"] == np.float64 else F32_ATOL
        # the kernel drops valley terms below the cutoff (the reference keeps them): at most
        # one per pair (4 lanes and 2 paths per gather), which the intensity scales
        cut = nat.kernel_constants(c["dtype"])["cut"]
        atol += abs(float(p[2])) * cut * 8 * len(recipe(c["quality"], c["ks"]).gathers)
        np.testing.assert_allclose(ao, want, rtol=0, atol=atol)
    else:
        assert ((ao >= 0) & (ao <= 1)).all()

    rng = np.random.default_rng(c["seed"] + 1)
    b, dt = c["batch"], c["dtype"]
    tz = rng.standard_normal((b, 2, h, w)).astype(dt)
    tn = rng.standard_normal((b, 2, 3, h, w)).astype(dt) if n is not None else None
    tp = rng.standard_normal((b, 2, nat.NPARAM)).astype(dt)
    tp[..., 5] = 0
    g = rng.standard_normal((b, h, w)).astype(dt)
    ao_j, t_ao = nat.jvp(cfg, z, p, tz, tn, tp, n, m)
    assert np.array_equal(ao_j, ao)
    gz, gn, gp = nat.vjp(cfg, z, p, g, n, m)
    for a in (t_ao, gz, gn, gp):
        assert a is None or np.isfinite(a).all()
    if dt == np.float64 and b:
        for k in range(2):
            lhs = float((t_ao[:, k] * g).sum())
            terms = [gz * tz[:, k], gp * tp[:, k]] + ([gn * tn[:, k]] if n is not None else [])
            rhs = sum(float(t.sum()) for t in terms)
            scale = sum(float(np.abs(t).sum()) for t in terms) + abs(lhs)
            assert abs(lhs - rhs) <= 1e-9 * scale + 1e-12, (lhs, rhs)


@pytest.fixture(scope="module", autouse=True)
def _library():
    assert nat.available(), nat.unavailable_reason()
