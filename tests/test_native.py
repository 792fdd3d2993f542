"""The native kernel (hdao_diff._native) against the references.

Forward: equal to the independent NumPy reference (tests/helpers/reference.py) on every case of
tests/test_exact.py, float64, to its tolerances. Derivatives: JVP and VJP equal plain autodiff
(torch float64) of the shared kernel `_kernel.ao_definition` with its plain gather loop; the JVP
and VJP agree with each other (dot-product test). Determinism: bit-identical results at any
thread count and on every SIMD code path; a batch stride of 0 equals materialised copies.
float32 close to float64; bad inputs raise typed errors.
"""

from __future__ import annotations

import numpy as np
import pytest

try:
    import test_exact as exact
    from helpers.compare import assert_native_close as _close
    from helpers.plain import PARAMS, grad_scene, plain_hdao
except ImportError:  # run from the repository root with tests/ not on sys.path
    from tests import test_exact as exact
    from tests.helpers.compare import assert_native_close as _close
    from tests.helpers.plain import PARAMS, grad_scene, plain_hdao

from hdao_diff import _native as nat
from hdao_diff._errors import ShapeError
from hdao_diff._pattern import check_kernel_scale, recipe

# torch's own JVP decompositions still call the deprecated torch.jit.script.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script:DeprecationWarning")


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


# --------------------------------------------------------------------------------------------
# Derivatives against plain autodiff of the shared kernel (torch, float64)

# (name, quality, kernel_scale, normals?, mask?, temperature, parameter overrides)
GRAD_CASES = [
    ("soft", 2, (1.0, 1.0), False, False, 0.2, {}),
    ("soft_normals_mask", 1, (1.5, 0.7), True, True, 0.1, {}),
    ("soft_normals_q1", 1, (2.0, 1.5), True, False, 0.5, {}),
    ("soft_accept_floor", 2, (1.0, 1.0), True, False, 0.3, {1: 0.0}),  # max(.) on its floor
    ("soft_angle_floor", 1, (1.0, 1.0), True, True, 0.2, {4: 1.0}),  # clip(.) on its floor
    # steep enough that the derivative pass cannot reflect exponentials (float64: T < 0.0044)
    ("soft_steep_direct", 1, (1.0, 1.0), True, True, 0.004, {0: 0.3, 1: 0.01}),
    ("hard_normals_mask", 2, (1.0, 1.0), True, True, None, {}),
    ("hard_mask", 2, (1.0, 1.0), False, True, None, {}),
]
GRAD_IDS = [c[0] for c in GRAD_CASES]
K = 3


def _setup(case):
    _, q, ks, normals, mask, t, over = case
    z, n, m = grad_scene()
    h, w = z.shape
    rec = recipe(q, ks)
    vals = list(PARAMS)
    for i, v in over.items():
        vals[i] = v
    p = nat.params_vector(*vals, t)
    cfg = nat.config(rec, h, w, normals=normals, mask=mask, soft=t is not None)
    return rec, cfg, z, (n if normals else None), (m if mask else None), p


@pytest.fixture(scope="module")
def torch():
    return pytest.importorskip("torch")


def _plain(torch, rec, normals_on, mask, t):
    """The shared kernel's plain loop under torch autodiff, as a function of (z, n, params)."""
    from hdao_diff.torch import _ops

    mt = None if mask is None else torch.tensor(mask)
    return lambda z, n, p: plain_hdao(_ops, z, rec, p, normals=n if normals_on else None,
                                      mask=mt, temperature=t)


def _tangents(z, n, seed=0):
    rng = np.random.default_rng(seed)
    h, w = z.shape
    tz = rng.standard_normal((K, h, w))
    tn = rng.standard_normal((K, 3, h, w)) if n is not None else None
    tp = rng.standard_normal((K, nat.NPARAM))
    tp[:, 5] = 0.0  # the temperature is not differentiated
    if n is None:
        tp[:, 3:5] = 0.0
    return tz, tn, tp


@pytest.mark.parametrize("case", GRAD_CASES, ids=GRAD_IDS)
def test_jvp_matches_autodiff(torch, case):
    rec, cfg, z, n, m, p = _setup(case)
    f = _plain(torch, rec, n is not None, m, case[5])
    tz, tn, tp = _tangents(z, n)
    b = None if n is None else n[None]
    mm = None if m is None else m[None]
    ao, tao = nat.jvp(cfg, z[None], p, tz[None], None if tn is None else tn[None], tp[None], b, mm)
    # params-only tangents: the path without spatial tangent planes
    _, tao_p = nat.jvp(cfg, z[None], p, t_params=tp[None], normals=b, mask=mm)
    zt, pt = torch.tensor(z), torch.tensor(p)
    nt = torch.tensor(n) if n is not None else torch.zeros(3, *z.shape)
    _close(ao[0], f(zt, nt, pt).numpy(), "ao")
    any_nonzero = False
    for k in range(K):
        # the tangent of a sky texel's z is not used (the kernel reads zf = 0 there)
        dz = torch.tensor(np.where(np.isfinite(z), tz[k], 0.0))
        dn = torch.tensor(tn[k]) if tn is not None else torch.zeros_like(nt)
        _, want = torch.func.jvp(f, (zt, nt, pt), (dz, dn, torch.tensor(tp[k])))
        _close(tao[0, k], want.numpy(), f"t_ao[{k}]")
        zero = (torch.zeros_like(zt), torch.zeros_like(nt))
        _, want_p = torch.func.jvp(f, (zt, nt, pt), (*zero, torch.tensor(tp[k])))
        _close(tao_p[0, k], want_p.numpy(), f"t_ao[{k}], parameter tangents only")
        any_nonzero |= bool(np.abs(want.numpy()).max() > 1e-3)
    assert any_nonzero, "the tangents should not all vanish on this scene"


@pytest.mark.parametrize("case", GRAD_CASES, ids=GRAD_IDS)
def test_vjp_matches_autodiff(torch, case):
    rec, cfg, z, n, m, p = _setup(case)
    f = _plain(torch, rec, n is not None, m, case[5])
    g = np.random.default_rng(1).standard_normal(z.shape)
    zr = torch.tensor(z, requires_grad=True)
    nr = torch.tensor(n if n is not None else np.zeros((3, *z.shape)), requires_grad=True)
    pr = torch.tensor(p, requires_grad=True)
    (f(zr, nr, pr) * torch.tensor(g)).sum().backward()
    b = None if n is None else n[None]
    mm = None if m is None else m[None]
    gz, gn, gp = nat.vjp(cfg, z[None], p, g[None], b, mm)
    zgrad = zr.grad.numpy() if zr.grad is not None else np.zeros_like(z)
    _close(gz[0], zgrad, "g_z")
    if n is not None:
        _close(gn[0], nr.grad.numpy(), "g_normals")
    pgrad = pr.grad.numpy()
    for i, name in enumerate(nat.PARAM_ORDER):
        _close(gp[0, i], pgrad[i], f"g_params[{name}]")
    soft = case[5] is not None
    assert (np.abs(zgrad).max() > 1e-3) == soft  # hard mode: no depth derivative
    assert abs(pgrad[2]) > 1e-3  # intensity, in both modes
    # parameters only (no scatter, one pass over all tiles): the same sums
    _, _, gp_only = nat.vjp(cfg, z[None], p, g[None], b, mm, need_z=False, need_normals=False)
    np.testing.assert_array_equal(gp_only, gp)


@pytest.mark.parametrize("case", GRAD_CASES[:3], ids=GRAD_IDS[:3])
def test_jvp_vjp_dot_product(case):
    rec, cfg, z, n, m, p = _setup(case)
    tz, tn, tp = _tangents(z, n, seed=5)
    tz = np.where(np.isfinite(z), tz, 0.0)
    g = np.random.default_rng(6).standard_normal(z.shape)
    b = None if n is None else n[None]
    mm = None if m is None else m[None]
    _, tao = nat.jvp(cfg, z[None], p, tz[None], None if tn is None else tn[None], tp[None], b, mm)
    gz, gn, gp = nat.vjp(cfg, z[None], p, g[None], b, mm)
    for k in range(K):
        lhs = float((tao[0, k] * g).sum())
        rhs = float((gz[0] * tz[k]).sum() + (gp[0] * tp[k]).sum())
        if n is not None:
            rhs += float((gn[0] * tn[k]).sum())
        assert lhs == pytest.approx(rhs, rel=1e-10, abs=1e-10)


# --------------------------------------------------------------------------------------------
# Determinism: threads, SIMD code paths, batch strides


def _big_inputs(h=80, w=53, seed=9, dtype=np.float64):
    z, n, m = grad_scene(h, w, seed)
    return z.astype(dtype), n.astype(dtype), m


def _all_outputs(n_threads: int, dtype=np.float64, soft=True):
    """Forward, JVP (2 tangents) and VJP outputs of one soft call with normals and mask; the
    VJP's tiles are several times the rows a pixel reaches, so the two-phase scatter runs."""
    z, n, m = _big_inputs(dtype=dtype)
    h, w = z.shape
    cfg = nat.config(recipe(4, (1.0, 1.0)), h, w, normals=True, mask=True, soft=soft,
                     n_threads=n_threads)
    p = nat.params_vector(*PARAMS, 0.15 if soft else None, dtype=dtype)
    rng = np.random.default_rng(3)
    tz = np.where(np.isfinite(z), rng.standard_normal((2, h, w)), 0).astype(dtype)
    tn = rng.standard_normal((2, 3, h, w)).astype(dtype)
    tp = rng.standard_normal((2, nat.NPARAM)).astype(dtype)
    g = rng.standard_normal((h, w)).astype(dtype)
    ao = nat.forward(cfg, z[None], p, n[None], m[None])
    ao2, tao = nat.jvp(cfg, z[None], p, tz[None], tn[None], tp[None], n[None], m[None])
    gz, gn, gp = nat.vjp(cfg, z[None], p, g[None], n[None], m[None])
    return {"ao": ao, "ao_jvp": ao2, "t_ao": tao, "g_z": gz, "g_n": gn, "g_p": gp}


@pytest.mark.parametrize("soft", [True, False], ids=["soft", "hard"])
def test_bit_identical_at_any_thread_count(soft):
    base = _all_outputs(1, soft=soft)
    assert np.array_equal(base["ao"], base["ao_jvp"])
    assert np.abs(base["g_z"]).max() > 0 if soft else np.abs(base["g_n"]).max() > 0
    for nt in (2, 3, 7):
        out = _all_outputs(nt, soft=soft)
        for key, v in base.items():
            assert np.array_equal(out[key], v), f"{key} differs with {nt} threads"


def test_bit_identical_on_every_simd_path(tmp_path):
    """The kernel copies (baseline, AVX2, AVX-512) give the same bits: no FP contraction but
    the explicit fma of exp. Each forced path runs in its own process (HDAO_ISA)."""
    import os
    import subprocess
    import sys

    here = _all_outputs(2)
    script = (
        "import sys, numpy as np; sys.path[:0] = [sys.argv[1], sys.argv[1] + '/tests'];"
        "import test_native as t; from hdao_diff import _native as nat;"
        "np.savez(sys.argv[2], isa=nat.isa(), **t._all_outputs(2))"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    seen = {nat.isa()}
    for isa in ("baseline", "avx2"):
        out = tmp_path / f"{isa}.npz"
        subprocess.run([sys.executable, "-c", script, root, str(out)], check=True,
                       env={**os.environ, "HDAO_ISA": isa})
        got = np.load(out)
        seen.add(str(got["isa"]))
        for key, v in here.items():
            assert np.array_equal(got[key], v), f"{key} differs on {got['isa']} vs {nat.isa()}"
    assert "baseline" in seen


def test_shared_batch_operands_equal_copies():
    """Batch stride 0 (np.broadcast_to: one z and normals, per-item parameters) == copies."""
    z, n, m = _big_inputs(h=30, w=21)
    h, w = z.shape
    cfg = nat.config(recipe(3, (1.0, 1.0)), h, w, normals=True, mask=True, soft=True)
    p = np.stack([nat.params_vector(*PARAMS, t) for t in (0.1, 0.2, 0.4)])
    p[1, 0] = 0.05
    zb, nb, mb = (np.broadcast_to(a, (3, *a.shape)) for a in (z, n, m))
    assert zb.strides[0] == 0
    zc, nc, mc = (np.ascontiguousarray(a) for a in (zb, nb, mb))
    g = np.random.default_rng(2).standard_normal((3, h, w))
    tp = np.random.default_rng(3).standard_normal((3, 2, nat.NPARAM))

    def run(zz, nn, mm):
        return [nat.forward(cfg, zz, p, nn, mm), *nat.vjp(cfg, zz, p, g, nn, mm),
                *nat.jvp(cfg, zz, p, t_params=tp, normals=nn, mask=mm)]

    shared, copied = run(zb, nb, mb), run(zc, nc, mc)
    for a, b in zip(shared, copied, strict=True):
        assert np.array_equal(a, b)
    # and each item equals its own single call
    for i in range(3):
        single = nat.forward(cfg, z[None], p[i], n[None], m[None])[0]
        assert np.array_equal(single, shared[0][i])
    assert not np.array_equal(shared[0][0], shared[0][1])


def test_concurrent_callers():
    from concurrent.futures import ThreadPoolExecutor

    want = _all_outputs(2)
    with ThreadPoolExecutor(4) as ex:
        results = list(ex.map(lambda _: _all_outputs(2), range(4)))
    for out in results:
        for key, v in want.items():
            assert np.array_equal(out[key], v), key


# --------------------------------------------------------------------------------------------
# float32, exp, bad input


def test_float32_close_to_float64():
    a64 = _all_outputs(2, np.float64)
    a32 = _all_outputs(2, np.float32)
    assert a32["ao"].dtype == np.float32
    np.testing.assert_allclose(a32["ao"], a64["ao"], atol=2e-5)
    for key in ("t_ao", "g_z", "g_n"):
        scale = np.abs(a64[key]).max()
        assert np.abs(a32[key] - a64[key]).max() <= 1e-3 * scale, key
    gp32, gp64 = a32["g_p"][0, :5], a64["g_p"][0, :5]
    assert np.abs(gp32 - gp64).max() <= 1e-3 * np.abs(gp64).max()


@pytest.mark.parametrize("dtype,ulps", [(np.float64, 2), (np.float32, 2)])
def test_exp_accuracy(dtype, ulps):
    lim = 700.0 if dtype == np.float64 else 80.0
    x = np.concatenate([np.linspace(-lim, lim, 200001), np.linspace(-1, 1, 100001)]).astype(dtype)
    y = nat.exp(x)
    want = np.exp(x.astype(np.longdouble))
    err = np.abs(y.astype(np.longdouble) - want) / (np.spacing(np.abs(want).astype(dtype)))
    assert float(err.max()) <= ulps


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_kernel_constants_match_the_definition(dtype):
    """The kernel's cutoff is _kernel.cutoff's; its other bounds have the properties it needs."""
    import math
    from types import SimpleNamespace

    from hdao_diff import _kernel

    k = nat.kernel_constants(dtype)
    cut = _kernel.cutoff(SimpleNamespace(tiny=lambda x: float(np.finfo(x.dtype).tiny)),
                         np.zeros(1, dtype))
    assert k["cut"] == cut and k["lim"] == -math.log(cut)
    one, fi = dtype(1), np.finfo(dtype)
    assert one / (one + one / dtype(k["reflect_cap"])) == one  # the reflected B sigmoid is 1
    for bound in ("sigmoid_arg", "reflect_arg"):  # exp stays finite and normal within +-bound
        assert math.exp(k[bound]) < fi.max and math.exp(-k[bound]) > fi.tiny
    assert 2 / (k["reflect_arg"] - k["lim"] - k["reflect_margin"]) > 0
    assert np.isfinite(dtype(k["sky"])) and k["sky"] < -1e29


def test_bad_inputs():
    from hdao_diff._errors import DTypeError, ParameterError

    z, n, m = grad_scene()
    h, w = z.shape
    cfg = nat.config(recipe(2, (1.0, 1.0)), h, w, normals=True, soft=True)
    p = nat.params_vector(*PARAMS, 0.2)
    with pytest.raises(DTypeError, match="z: expected float32 or float64"):
        nat.forward(cfg, np.ones((1, h, w), dtype=np.int32), p, n[None])
    with pytest.raises(ShapeError, match="normals: expected shape"):
        nat.forward(cfg, z[None], p, n[None, :2])
    with pytest.raises(ParameterError, match="normals: the config says normals=True"):
        nat.forward(cfg, z[None], p)
    with pytest.raises(ParameterError, match="reject radius"):
        nat.forward(cfg, z[None], nat.params_vector(0.0, *PARAMS[1:], 0.2), n[None])
    with pytest.raises(ParameterError, match="temperature"):
        nat.forward(cfg, z[None], nat.params_vector(*PARAMS, -1.0), n[None])
    with pytest.raises(ParameterError, match="finite"):
        nat.vjp(cfg, z[None], nat.params_vector(0.07, np.nan, *PARAMS[2:], 0.2), z[None],
                n[None])
    with pytest.raises(DTypeError, match="mask"):
        cm = nat.config(recipe(2, (1.0, 1.0)), h, w, mask=True)
        nat.forward(cm, z[None], p, mask=m[None].astype(np.float64))
    with pytest.raises(ShapeError, match="h, w"):
        nat.config(recipe(2, (1.0, 1.0)), 0, w)


@pytest.mark.parametrize("normals", [True, False], ids=["normals", "plain"])
def test_vjp_from_the_forward_residual(normals):
    """The forward's residual saves the VJP its forward pass; the results keep their bits."""
    z, n, m = _big_inputs(h=40, w=23)
    h, w = z.shape
    cfg = nat.config(recipe(3, (1.0, 1.0)), h, w, normals=normals, mask=True, soft=True,
                     n_threads=3)
    p = np.stack([nat.params_vector(*PARAMS, t) for t in (0.1, 0.3)])
    zb = np.stack([z, z[::-1]])
    nb = np.stack([n, n[:, ::-1]]) if normals else None
    mb = np.stack([m, m])
    g = np.random.default_rng(4).standard_normal((2, h, w))
    ao, res = nat.forward(cfg, zb, p, nb, mb, residual=True)
    assert np.array_equal(ao, nat.forward(cfg, zb, p, nb, mb))
    want = nat.vjp(cfg, zb, p, g, nb, mb)
    got = nat.vjp(cfg, zb, p, g, nb, mb, res=res)
    for a, b in zip(got, want, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            assert np.array_equal(a, b)
    with pytest.raises(ShapeError, match="res"):
        nat.vjp(cfg, zb, p, g, nb, mb, res=res[:, :1])


def test_jvp_tangent_chunks():
    """Many tangents run in chunks (spatial ones) or in one pass (parameters only); each
    tangent's result does not depend on which others share its call."""
    z, n, m = _big_inputs(h=24, w=19)
    h, w = z.shape
    cfg = nat.config(recipe(2, (1.0, 1.0)), h, w, normals=True, mask=True, soft=True)
    p = nat.params_vector(*PARAMS, 0.2)
    rng = np.random.default_rng(8)
    tz = rng.standard_normal((1, 9, h, w))
    tn = rng.standard_normal((1, 9, 3, h, w))
    tp = rng.standard_normal((1, 9, nat.NPARAM))
    ao, all9 = nat.jvp(cfg, z[None], p, tz, tn, tp, n[None], m[None])
    _, all9_p = nat.jvp(cfg, z[None], p, t_params=tp, normals=n[None], mask=m[None])
    for lo, hi in ((0, 2), (2, 7), (7, 9)):
        part = nat.jvp(cfg, z[None], p, tz[:, lo:hi], tn[:, lo:hi], tp[:, lo:hi], n[None],
                       m[None])[1]
        assert np.array_equal(part, all9[:, lo:hi])
        part_p = nat.jvp(cfg, z[None], p, t_params=tp[:, lo:hi], normals=n[None], mask=m[None])
        assert np.array_equal(part_p[1], all9_p[:, lo:hi])
    assert np.array_equal(ao, nat.forward(cfg, z[None], p, n[None], m[None]))


def test_caller_keeps_its_subnormals():
    """Denormals are flushed only while the kernel runs: the calling thread (which also runs
    tiles) gets its floating-point state back."""
    tiny = np.array([np.finfo(np.float64).tiny, np.finfo(np.float32).tiny])
    assert np.all(tiny / 4 > 0)  # subnormal results, not flushed
    _all_outputs(1)
    _all_outputs(2)
    assert np.all(tiny / 4 > 0)
    assert np.float32(np.finfo(np.float32).tiny) / np.float32(4) > 0


@pytest.mark.parametrize("shape", [(1, 1), (1, 6), (7, 1), (2, 3), (40, 2)])
def test_tiny_images(torch, shape):
    """Every read clamped (images narrower or shorter than the pattern), against the reference
    (forward) and autodiff (VJP), soft with normals and sky."""
    h, w = shape
    rng = np.random.default_rng(h * 31 + w)
    z = 2.0 + 0.03 * rng.standard_normal(shape)
    z.flat[0] = np.inf
    n = rng.standard_normal((3, h, w))
    rec = recipe(2, (1.0, 1.0))
    cfg = nat.config(rec, h, w, normals=True, soft=True)
    p = nat.params_vector(*PARAMS, 0.3)
    want = exact.ref.reference_hdao(z, *PARAMS[:3], quality=2, kernel_scale=(1.0, 1.0),
                                    normals=n, normal_scale=PARAMS[3], accept_angle=PARAMS[4],
                                    temperature=0.3)
    exact._check(nat.forward(cfg, z[None], p, n[None])[0], want, True, f"native {shape}")
    f = _plain(torch, rec, True, None, 0.3)
    zr, nr, pr = (torch.tensor(a, requires_grad=True) for a in (z, n, p))
    g = rng.standard_normal(shape)
    (f(zr, nr, pr) * torch.tensor(g)).sum().backward()
    gz, gn, gp = nat.vjp(cfg, z[None], p, g[None], n[None])
    _close(gz[0], zr.grad.numpy(), "g_z")
    _close(gn[0], nr.grad.numpy(), "g_normals")
    _close(gp[0], pr.grad.numpy(), "g_params")
