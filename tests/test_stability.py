"""Hard cases stay numerically stable, in both backends, for values and gradients.

Sky / far plane in every encoding, huge and tiny depth jumps, scale invariance, temperature
extremes, degenerate parameters, near plane and float32 linearisation precision, degenerate
image sizes and batches, float16 / bfloat16 inputs, zero-length / non-unit normals and the
accept-angle threshold, and hypothesis property tests. Tolerances are measured (see the
comments); shapes come from a small fixed pool so JAX compiles stay few.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.helpers import reference as ref
from tests.helpers import scenes

torch = pytest.importorskip("torch")
jax = pytest.importorskip("jax")

import hdao_diff.torch as hdt  # noqa: E402

BACKENDS = ["torch", "jax"]
P = dict(reject_radius=0.07, accept_radius=0.00312, intensity=2.14)
PN = dict(normal_scale=0.3, accept_angle=0.98)
KS = (1.0, 1.0)


pytestmark = pytest.mark.usefixtures("jax_x64")


def _hdj():
    import hdao_diff.jax as hdj

    return hdj


def run(backend, z, *, normals=None, mask=None, grad=False, dtype="float64", **kw):
    """AO of one (H, W) buffer (numpy float64 out) and, with grad=True, the gradients of
    sum(c * AO) (fixed random c) w.r.t. z, normals and every parameter, as numpy arrays."""
    names = [k for k in ("reject_radius", "accept_radius", "intensity", "normal_scale",
                         "accept_angle") if k in kw]
    c = np.random.default_rng(0).uniform(0.5, 1.5, size=np.shape(z))
    if backend == "torch":
        tdt = getattr(torch, dtype)
        zt = torch.tensor(np.asarray(z), dtype=tdt)[None, None].requires_grad_(grad)
        nt = None
        if normals is not None:
            nt = torch.tensor(np.asarray(normals), dtype=tdt)[None].requires_grad_(grad)
        mt = None if mask is None else torch.from_numpy(np.asarray(mask))[None, None]
        pt = {k: torch.tensor(kw.pop(k), dtype=torch.float64, requires_grad=grad)
              for k in names}
        out = hdt.hdao(zt, normals=nt, mask=mt, **pt, **kw)
        ao = out.detach().double().numpy()[0, 0]
        if not grad:
            return ao
        leaves = [zt] + ([nt] if nt is not None else []) + [pt[k] for k in names]
        gs = torch.autograd.grad((out[0, 0] * torch.from_numpy(c).to(out.dtype)).sum(), leaves)
        keys = ["z"] + (["normals"] if nt is not None else []) + names
        shapes = {"z": np.shape(z), "normals": np.shape(normals) if nt is not None else None}
        return ao, {k: g.double().numpy().reshape(shapes.get(k, ()))
                    for k, g in zip(keys, gs, strict=True)}
    import jax.numpy as jnp

    jdt = {"float64": jnp.float64, "float32": jnp.float32, "float16": jnp.float16,
           "bfloat16": jnp.bfloat16}[dtype]
    zj = jnp.asarray(np.asarray(z), dtype=jdt)
    nj = None if normals is None else jnp.asarray(np.asarray(normals), dtype=jdt)
    mj = None if mask is None else jnp.asarray(mask)
    pj = {k: jnp.asarray(kw.pop(k), dtype=jnp.float64) for k in names}
    static = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in kw.items()))
    fn = _jax_compiled(static, grad)
    if not grad:
        return np.asarray(fn(zj, nj, mj, pj), dtype=np.float64)
    (_, ao), gs = fn(zj, nj, mj, pj, jnp.asarray(c))
    out = {"z": np.asarray(gs[0], dtype=np.float64)}
    if nj is not None:
        out["normals"] = np.asarray(gs[1], dtype=np.float64)
    out.update({k: np.asarray(gs[2][k], dtype=np.float64) for k in names})
    return np.asarray(ao, dtype=np.float64), out


@functools.cache
def _jax_compiled(static, grad):
    """One jitted function per set of static options; arrays and parameters are traced, so
    calls that differ only in values (radii, scale factors) reuse one compilation."""
    import jax.numpy as jnp

    hdj = _hdj()
    kw = dict(static)

    def ao_fn(zz, nn, mm, pp):
        return hdj.hdao(zz, normals=nn, mask=mm, **pp, **kw)

    if not grad:
        return jax.jit(ao_fn)

    def loss(zz, nn, mm, pp, c):
        ao = ao_fn(zz, nn, mm, pp)
        return jnp.sum(ao * c.astype(ao.dtype)), ao

    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 3), has_aux=True))


def finite_grads(grads):
    for k, g in grads.items():
        assert np.all(np.isfinite(g)), f"non-finite gradient w.r.t. {k}"


def in_unit(ao):
    assert np.all(np.isfinite(ao))
    assert ao.min() >= 0.0 and ao.max() <= 1.0


@functools.cache
def field(h=12, w=13, seed=2):
    return scenes.random_field(h, w, seed=seed)


@functools.cache
def normals(h=12, w=13, seed=2):
    return scenes.flat_and_rough_normals(h, w, seed=seed)


# --------------------------------------------------------------------------------------------
# Sky and far plane, in every encoding

NEAR, FAR = 0.5, 50.0


@pytest.mark.parametrize("temperature", [None, 0.3], ids=["hard", "soft"])
@pytest.mark.parametrize("kind", ["hardware", "reversed", "linear"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_sky_all_encodings(backend, kind, temperature):
    z = scenes.add_sky(field(), "blobs")
    depth = scenes.encode_depth(z, kind, NEAR, FAR)
    sky = ~np.isfinite(z)
    assert np.all(depth[sky] == {"hardware": 1.0, "reversed": 0.0, "linear": np.inf}[kind])
    hd = hdt if backend == "torch" else _hdj()
    if backend == "torch":
        dt = torch.from_numpy(depth)[None, None].requires_grad_()
        zl = hd.linearize_depth(dt, NEAR, FAR, kind)
        assert torch.isinf(zl[0, 0][torch.from_numpy(sky)]).all()
        out = hd.hdao(zl, quality=3, kernel_scale=KS, temperature=temperature, **P)
        if temperature is not None:
            (g,) = torch.autograd.grad(out.sum(), dt)
            g = g.numpy()[0, 0]
        zl = zl.detach().numpy()[0, 0]
        out = out.detach().numpy()[0, 0]
    else:
        import jax.numpy as jnp

        def f(d):
            zz = hd.linearize_depth(d, NEAR, FAR, kind)
            return hd.hdao(zz, quality=3, kernel_scale=KS, temperature=temperature, **P), zz

        out, zl = (np.asarray(a) for a in f(jnp.asarray(depth)))
        if temperature is not None:
            g = np.asarray(jax.grad(lambda d: jnp.sum(f(d)[0]))(jnp.asarray(depth)))
    assert np.all(np.isinf(zl[sky])) and np.all(zl[sky] > 0)
    assert np.all(out[sky] == 1.0)
    in_unit(out)
    # sky samples never make a valley: the same result as a finite but far-away background
    # (at the non-sky pixels: a far background's own pixels are not sky and, soft, not 1)
    far_bg = np.where(sky, 1e6, zl)
    expected = ref.reference_hdao(far_bg, quality=3, kernel_scale=KS, temperature=temperature,
                                  **P)
    np.testing.assert_allclose(out[~sky], expected[~sky], atol=1e-10)
    assert (out < 0.99).sum() >= 5
    if temperature is not None:
        assert np.all(np.isfinite(g))
        assert np.all(g[sky] == 0)  # nothing flows into the clear value
        assert np.abs(g).max() > 1e-6


@pytest.mark.parametrize("backend", BACKENDS)
def test_sky_gradients_with_normals_and_mask(backend):
    """+inf camera Z next to geometry: every gradient (z, normals, all parameters) finite."""
    z = scenes.add_sky(field(), "blobs")
    n = normals()
    n[:, ~np.isfinite(z)] = 0.0  # no normal on sky
    m = scenes.random_mask(12, 13, seed=3)
    ao, g = run(backend, z, normals=n, mask=m, grad=True, quality=2, kernel_scale=KS,
                temperature=0.2, **P, **PN)
    in_unit(ao)
    finite_grads(g)
    assert np.all(g["z"][~np.isfinite(z)] == 0)


# --------------------------------------------------------------------------------------------
# Huge (1e6) and tiny (1e-6) depth jumps


def _jumps(h=8, w=9):
    z = field(h, w, seed=5).copy()
    z[:, w // 2 :] += 1e6  # a silhouette 1e6 units deep
    z[h // 2, :] -= 1e6  # and a thin foreground bar 1e6 units in front
    z += 1e-6 * np.random.default_rng(1).standard_normal((h, w))  # 1e-6 ripples
    return z


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_huge_and_tiny_jumps(backend, dtype):
    z = _jumps()
    for t in (0.05, 1.0):
        ao, g = run(backend, z, grad=True, quality=3, kernel_scale=KS, temperature=t,
                    dtype=dtype, **P)
        in_unit(ao)
        finite_grads(g)
        assert (ao < 0.99).any()
    if dtype == "float64":  # the values agree with the reference across the jumps
        expected = ref.reference_hdao(z, quality=3, kernel_scale=KS, temperature=0.05, **P)
        ao = run(backend, z, quality=3, kernel_scale=KS, temperature=0.05, **P)
        np.testing.assert_allclose(ao, expected, atol=1e-10)


def test_huge_jumps_gradgradcheck():
    """No NaN or mismatch in second derivatives across 1e6 jumps (torch, float64)."""
    z = _jumps(6, 7)
    zt = torch.from_numpy(z)[None, None].requires_grad_()
    ps = [torch.tensor(P[k], dtype=torch.float64, requires_grad=True) for k in P]

    def f(zz, r, a, i):
        return hdt.hdao(zz, r, a, 1.0, quality=1, kernel_scale=KS, temperature=0.5) * i

    # slow (element-wise) mode: with Z ~ 1e6 a central difference of step 1e-6 keeps only ~4
    # digits (ulp(1e6) = 1.2e-10), and fast mode's random projection sums those errors over
    # every entry, so it fails spuriously for some random vectors.
    assert torch.autograd.gradgradcheck(f, (zt, *ps), fast_mode=False)
    out = f(zt, *ps)
    (g,) = torch.autograd.grad(out.sum(), zt, create_graph=True)
    (gg,) = torch.autograd.grad((g * g).sum(), zt)
    assert torch.isfinite(g).all() and torch.isfinite(gg).all()


# --------------------------------------------------------------------------------------------
# Scale invariance: Z, both radii and the normal scale times k; temperature is relative to the
# radii, so it needs no scaling. Measured: float64 <= 1.4e-14; float32 <= 1.3e-5 (T = 0.05) and
# <= 3e-6 (T = 0.5); hard mode exact on these scenes.

SCALE_ATOL = {"float64": 1e-12, "float32": 5e-5}


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("temperature", [None, 0.05, 0.5], ids=["hard", "T0.05", "T0.5"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_scale_invariance(backend, temperature, dtype):
    z, n = field(), normals()
    kw = dict(quality=2, kernel_scale=KS, temperature=temperature, dtype=dtype, **P, **PN)
    grad = temperature is not None and dtype == "float64"
    base = run(backend, z, normals=n, grad=grad, **kw)
    base_ao = base[0] if grad else base
    assert (base_ao < 0.99).sum() >= 5
    for k in (1e-3, 1e-1, 1e1, 1e3):
        kk = dict(kw)
        for name in ("reject_radius", "accept_radius", "normal_scale"):
            kk[name] = kw[name] * k
        out = run(backend, z * k, normals=n, grad=grad, **kk)
        ao = out[0] if grad else out
        np.testing.assert_allclose(ao, base_ao, atol=SCALE_ATOL[dtype], err_msg=f"k={k}")
        if grad:  # dAO/dz and dAO/dradius scale as 1/k; intensity, normals unchanged
            for name in ("z", "reject_radius", "accept_radius", "normal_scale"):
                np.testing.assert_allclose(out[1][name] * k, base[1][name], rtol=1e-8,
                                           atol=1e-10, err_msg=f"{name}, k={k}")
            for name in ("intensity", "normals", "accept_angle"):
                np.testing.assert_allclose(out[1][name], base[1][name], rtol=1e-8,
                                           atol=1e-10, err_msg=f"{name}, k={k}")


# --------------------------------------------------------------------------------------------
# Temperature extremes


@functools.cache
def quant():
    return scenes.quantised_scene(12, 13, seed=4)


QKW = dict(reject_radius=0.045, accept_radius=0.005, intensity=1.0, quality=2, kernel_scale=KS,
           normal_scale=0.05, accept_angle=0.9)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_tiny_temperature_is_hard(backend, dtype):
    z, n = quant()
    hard = run(backend, z, normals=n, dtype=dtype, temperature=None, **QKW)
    np.testing.assert_allclose(hard, ref.reference_hdao(z, normals=n, **QKW), atol=1e-6)
    ao, g = run(backend, z, normals=n, grad=True, dtype=dtype, temperature=1e-9, **QKW)
    np.testing.assert_allclose(ao, hard, atol=1e-6 if dtype == "float32" else 1e-12)
    finite_grads(g)
    # no sample near a threshold: the valley tests are flat, only intensity moves the AO
    for name in ("z", "reject_radius", "accept_radius", "normal_scale", "accept_angle"):
        assert np.abs(g[name]).max() < 1e-6, name
    # intensity and the normals (through the gate's smooth 1 - |dot| / 4) still move it
    assert np.abs(g["intensity"]) > 1e-3


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_huge_temperature_is_smooth(backend, dtype):
    z, n = field(), normals()
    ao, g = run(backend, z, normals=n, grad=True, dtype=dtype, quality=1, kernel_scale=KS,
                temperature=1e3, **P, **PN)
    in_unit(ao)
    finite_grads(g)
    assert np.abs(g["z"]).max() > 0
    # nearly constant: every valley test sits near sigmoid(0)^2 = 1/4
    assert np.ptp(ao) < 0.2


# --------------------------------------------------------------------------------------------
# Degenerate parameters


@pytest.mark.parametrize("temperature", [None, 0.2], ids=["hard", "soft"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_degenerate_parameters(backend, temperature):
    z, n = field(), normals()
    soft = temperature is not None
    kw = dict(quality=1, kernel_scale=KS, temperature=temperature, normals=n, grad=soft)
    for acc in (0.07, 0.2):  # accept == reject, accept > reject: nothing passes (hard)
        out = run(backend, z, reject_radius=0.07, accept_radius=acc, intensity=2.14, **PN, **kw)
        ao = out[0] if soft else out
        in_unit(ao)
        if soft:
            finite_grads(out[1])
        else:
            assert np.all(ao == 1.0)
    # zero intensity: AO = 1 everywhere; only the intensity gradient is non-zero
    out = run(backend, z, reject_radius=0.07, accept_radius=0.00312, intensity=0.0, **PN, **kw)
    ao = out[0] if soft else out
    assert np.all(ao == 1.0)
    if soft:
        finite_grads(out[1])
        assert np.all(out[1]["z"] == 0) and out[1]["intensity"] < 0
    # an intensity that saturates: AO clamps at 0 where occluded, gradients 0 there, not NaN
    out = run(backend, z, reject_radius=0.07, accept_radius=0.00312, intensity=1e12, **PN,
              **kw)
    ao = out[0] if soft else out
    in_unit(ao)
    assert (ao == 0).sum() >= 10
    if soft:
        finite_grads(out[1])
        # at T = 2 no valley weight underflows, so every pixel saturates: all gradients are 0
        kw2 = dict(kw, temperature=2.0)
        ao, g = run(backend, z, reject_radius=0.07, accept_radius=0.00312, intensity=1e12,
                    **PN, **kw2)
        assert np.all(ao == 0)
        for name, gg in g.items():
            assert np.all(gg == 0), name
    # accept radius 0 (soft: its temperature falls back to 1e-3 * reject)
    out = run(backend, z, reject_radius=0.07, accept_radius=0.0, intensity=2.14, **PN, **kw)
    ao = out[0] if soft else out
    in_unit(ao)
    if soft:
        finite_grads(out[1])


# --------------------------------------------------------------------------------------------
# Near plane, extreme far/near, float32 linearisation of hardware depth close to 1.
# Measured (float32 buffer values, float32 linearisation vs the float64 formula on the same
# values): relative error <= 2.2e-7 (about 2 ulps) at every depth, for far/near 1e3 .. 1e7, in
# both encodings. Bound used: 4 ulps = 4.8e-7. (The textbook Q - d form loses up to 8% at
# far/near = 1e7.) The buffer's own quantisation is separate: adjacent float32 hardware
# depths near 1 are 6e-8 apart, i.e. relative Z steps of 6e-8 * z * (far - near)/(far * near).

LIN_RTOL32 = 4.8e-7


def _lin(backend, d, near, far, kind):
    if backend == "torch":
        return hdt.linearize_depth(torch.from_numpy(d), near, far, kind).double().numpy()
    import jax.numpy as jnp

    return np.asarray(_hdj().linearize_depth(jnp.asarray(d), near, far, kind), np.float64)


@pytest.mark.parametrize("near,far", [(0.1, 100.0), (1e-3, 1e4), (1e-6, 1.0), (1e-7, 1e-3)])
@pytest.mark.parametrize("kind", ["hardware", "reversed"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_linearize_float32_precision(backend, kind, near, far):
    e = np.unique(np.concatenate([np.logspace(-7.2, 0, 3000), [1.0]]).astype(np.float32))
    e = e[(e > 0) & (e <= 1)]  # 1 - hardware depth (or reversed depth): 1 is the near plane
    d = (1.0 - e).astype(np.float32) if kind == "hardware" else e
    d = np.concatenate([d, np.asarray([1.0 if kind == "hardware" else 0.0], np.float32)])
    expected = ref.reference_linearize(d.astype(np.float64), near, far, kind)
    out = _lin(backend, d, near, far, kind)
    assert np.isinf(out[-1]) and out[-1] > 0 and np.isinf(expected[-1])
    out, expected = out[:-1], expected[:-1]
    assert np.all(np.isfinite(out))
    rel = np.abs(out - expected) / expected
    assert rel.max() <= LIN_RTOL32, (rel.max(), expected[np.argmax(rel)])
    # the near plane maps to near
    near_px = np.flatnonzero(d[:-1] == (0.0 if kind == "hardware" else 1.0))
    assert len(near_px) == 1 and out[near_px[0]] == pytest.approx(near, rel=LIN_RTOL32)
    # float64: the same formula to float64 round-off
    out64 = _lin(backend, d.astype(np.float64), near, far, kind)[:-1]
    np.testing.assert_allclose(out64, expected, rtol=1e-12 * max(1.0, far / near / 1e3))


@pytest.mark.parametrize("backend", BACKENDS)
def test_linearize_gradients_near_and_far(backend):
    """d z / d depth is finite at the near plane, one ulp before the far plane and on the
    clear value (0 there), with far / near = 1e7."""
    near, far = 1e-3, 1e4
    d = np.asarray([0.0, 0.5, np.nextafter(1.0, 0.0), 1.0])
    q = far / (far - near)
    expected = q * near / (q - d[:3]) ** 2  # dz/dd
    if backend == "torch":
        dt = torch.from_numpy(d).requires_grad_()
        (g,) = torch.autograd.grad(hdt.linearize_depth(dt, near, far, "hardware")[:3].sum(), dt)
        g = g.numpy()
    else:
        import jax.numpy as jnp

        lin = _hdj().linearize_depth
        g = np.asarray(jax.grad(lambda x: jnp.sum(lin(x, near, far, "hardware")[:3]))(
            jnp.asarray(d)))
    assert np.all(np.isfinite(g)) and g[3] == 0
    np.testing.assert_allclose(g[:3], expected, rtol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_near_plane_into_hdao(backend):
    """Depth 0 (the near plane) and near close to 0: hdao on the linearised buffer is finite."""
    near, far = 1e-6, 10.0
    rng = np.random.default_rng(3)
    d = np.clip(1.0 - 10 ** rng.uniform(-7, 0, size=(8, 9)), 0.0, 1.0)
    d[:2, :2] = 0.0
    d[-1, -1] = 1.0
    z = _lin(backend, d, near, far, "hardware")
    assert z[0, 0] == pytest.approx(near, rel=1e-12)
    radii = dict(reject_radius=10 * near, accept_radius=0.1 * near, intensity=1.0)
    ao, g = run(backend, z, grad=True, quality=2, kernel_scale=KS, temperature=0.3, **radii)
    in_unit(ao)
    finite_grads(g)


# --------------------------------------------------------------------------------------------
# Degenerate images and batches

SMALL = [(1, 1), (1, 9), (9, 1), (3, 4)]  # (3, 4): far smaller than the quality-4 footprint


@pytest.mark.parametrize("shape", SMALL, ids=[f"{h}x{w}" for h, w in SMALL])
@pytest.mark.parametrize("backend", BACKENDS)
def test_degenerate_sizes(backend, shape):
    h, w = shape
    z = field(h, w, seed=9)
    n = scenes.flat_and_rough_normals(h, w, seed=9)
    for temperature in (None, 0.3):
        kw = dict(quality=4, kernel_scale=(1.5, 1.5), temperature=temperature, **P, **PN)
        expected = ref.reference_hdao(z, normals=n, **kw)
        out = run(backend, z, normals=n, grad=temperature is not None, **kw)
        ao = out[0] if temperature is not None else out
        assert ao.shape == shape
        np.testing.assert_allclose(ao, expected, atol=1e-10)
        if temperature is not None:
            finite_grads(out[1])
        elif shape == (1, 1):  # every sample is the centre: no valley at all
            assert np.all(ao == 1.0)


@pytest.mark.parametrize("batch", [1, 16])
def test_torch_batch_sizes(batch):
    zs = np.stack([field(8, 9, seed=s) for s in range(batch)])
    zt = torch.from_numpy(zs)[:, None].requires_grad_()
    out = hdt.hdao(zt, quality=2, kernel_scale=KS, temperature=0.3, **P)
    assert tuple(out.shape) == (batch, 1, 8, 9)
    (g,) = torch.autograd.grad(out.sum(), zt)
    assert torch.isfinite(g).all()
    for b in {0, batch // 2, batch - 1}:
        single = hdt.hdao(zt[b : b + 1].detach(), quality=2, kernel_scale=KS, temperature=0.3,
                          **P)
        torch.testing.assert_close(out[b : b + 1].detach(), single, atol=1e-14, rtol=0)


@pytest.mark.parametrize("batch", [1, 16])
def test_jax_vmap_batch_sizes(batch):
    import jax.numpy as jnp

    hdj = _hdj()
    zs = jnp.asarray(np.stack([field(8, 9, seed=s) for s in range(batch)]))
    f = lambda z: hdj.hdao(z, quality=2, kernel_scale=KS, temperature=0.3, **P)  # noqa: E731
    out = jax.vmap(f)(zs)
    assert out.shape == (batch, 8, 9)
    g = jax.vmap(jax.grad(lambda z: jnp.sum(f(z))))(zs)
    assert bool(jnp.isfinite(g).all())
    for b in {0, batch // 2, batch - 1}:
        np.testing.assert_allclose(np.asarray(out[b]), np.asarray(f(zs[b])), atol=1e-14)


# --------------------------------------------------------------------------------------------
# Low precision. float16 / bfloat16 inputs compute in float32 and return float32, identical to
# the float32 run on the same (upcast) values. Against the float32 run on the unrounded values
# the difference is the inputs' own quantisation (z ~ 2: float16 spacing 2e-3, bfloat16 1.6e-2,
# next to an accept radius of 3e-3); measured max |dAO| at T = 0.5: float16 0.0084, bfloat16
# 0.25; mean 0.0012 / 0.013. Bounds below: float16 0.02 max / 0.004 mean, bfloat16 0.5 / 0.04.

LOWP_BOUNDS = {"float16": (0.02, 0.004), "bfloat16": (0.5, 0.04)}


@pytest.mark.parametrize("dtype", ["float16", "bfloat16"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_low_precision_inputs(backend, dtype):
    z = scenes.add_sky(field(), "corner")
    n = normals()
    kw = dict(quality=3, kernel_scale=KS, temperature=0.5, **P, **PN)
    if backend == "torch":
        tdt = getattr(torch, dtype)
        zl, nl = torch.from_numpy(z).to(tdt)[None, None], torch.from_numpy(n).to(tdt)[None]
        out = hdt.hdao(zl, normals=nl, **kw)
        assert out.dtype == torch.float32
        same = hdt.hdao(zl.float(), normals=nl.float(), **kw)
        full = hdt.hdao(torch.from_numpy(z).float()[None, None],
                        normals=torch.from_numpy(n).float()[None], **kw)
        out, same, full = (a.numpy()[0, 0] for a in (out, same, full))
        lin = hdt.linearize_depth(torch.rand(1, 1, 4, 4).to(tdt), 0.1, 10.0, "hardware")
        msaa = hdt.resolve_msaa(torch.rand(1, 4, 4, 4).to(tdt))
    else:
        import jax.numpy as jnp

        hdj = _hdj()
        jdt = getattr(jnp, dtype)
        zl, nl = jnp.asarray(z, dtype=jdt), jnp.asarray(n, dtype=jdt)
        out = hdj.hdao(zl, normals=nl, **kw)
        assert out.dtype == jnp.float32
        same = hdj.hdao(zl.astype(jnp.float32), normals=nl.astype(jnp.float32), **kw)
        full = hdj.hdao(jnp.asarray(z, jnp.float32), normals=jnp.asarray(n, jnp.float32), **kw)
        out, same, full = (np.asarray(a) for a in (out, same, full))
        lin = hdj.linearize_depth(jnp.full((4, 4), 0.5, dtype=jdt), 0.1, 10.0, "hardware")
        msaa = hdj.resolve_msaa(jnp.ones((4, 4, 4), dtype=jdt))
    assert str(lin.dtype).endswith("float32") and str(msaa.dtype).endswith("float32")
    in_unit(out)
    np.testing.assert_array_equal(out, same)
    err = np.abs(out - full)
    mx, mean = LOWP_BOUNDS[dtype]
    assert err.max() <= mx and err.mean() <= mean, (err.max(), err.mean())


# --------------------------------------------------------------------------------------------
# Normals: non-unit and zero-length (the kernel normalises, n / |n|; zero stays zero) and the
# accept-angle threshold with exactly parallel normals (dot == 1.0).


@pytest.mark.parametrize("backend", BACKENDS)
def test_non_unit_and_zero_normals(backend):
    z = field()
    n = normals()  # lengths in [0.5, 2] and one zero vector
    unit = n / np.maximum(np.linalg.norm(n, axis=0, keepdims=True), 1e-300)
    kw = dict(quality=2, kernel_scale=KS, **P, **PN)
    for temperature in (None, 0.2):
        a = run(backend, z, normals=n, temperature=temperature, **kw)
        b = run(backend, z, normals=unit, temperature=temperature, **kw)
        np.testing.assert_allclose(a, b, atol=1e-12)
        expected = ref.reference_hdao(z, normals=n, temperature=temperature, **kw)
        np.testing.assert_allclose(a, expected, atol=1e-10)
    # gradients stay finite with a zero normal present (n / |n| is not differentiable there;
    # the gradient at exactly 0 is finite, up to 1/sqrt(1e-30) = 1e15 times the upstream one)
    for dtype in ("float64", "float32"):
        _, g = run(backend, z, normals=n, grad=True, temperature=0.2, dtype=dtype, **kw)
        finite_grads(g)


@pytest.mark.parametrize("backend", BACKENDS)
def test_parallel_normals_at_threshold(backend):
    """All normals (0, 0, -2) (non-unit, exactly (0, 0, -1) after normalisation): every dot is
    exactly 1.0. accept_angle = 1.0 puts each dot on the threshold: `dot > accept_angle` is
    false, so every pair is rejected (s = 3, f = 1.25); accept_angle just below 1 accepts all
    pairs (s = 0: a flat region, AO = 1)."""
    z = field()
    n = np.zeros((3, *z.shape))
    n[2] = -2.0
    kw = dict(quality=2, kernel_scale=KS, **P)
    on = run(backend, z, normals=n, accept_angle=1.0, normal_scale=0.3, **kw)
    np.testing.assert_allclose(
        on, ref.reference_hdao(z, normals=n, accept_angle=1.0, normal_scale=0.3, **kw),
        atol=1e-12)
    assert (on < 0.99).sum() >= 5
    below = run(backend, z, normals=n, accept_angle=np.nextafter(1.0, 0.0), normal_scale=0.3,
                **kw)
    assert np.all(below == 1.0)
    # soft, exactly on the threshold: finite values and gradients (t = T * 1e-3 there)
    for aa in (1.0, 0.98):
        ao, g = run(backend, z, normals=n, grad=True, temperature=0.1, accept_angle=aa,
                    normal_scale=0.3, **kw)
        in_unit(ao)
        finite_grads(g)
        np.testing.assert_allclose(
            ao, ref.reference_hdao(z, normals=n, accept_angle=aa, normal_scale=0.3,
                                   temperature=0.1, **kw), atol=1e-10)


# --------------------------------------------------------------------------------------------
# Property tests (hypothesis, derandomised: tests/conftest.py's profile): a fixed shape pool.
# JAX compiles once per shape and set of static options (quality, temperature, normals), so it
# draws fewer examples than torch.

SHAPES = [(6, 7), (8, 5)]
EXAMPLES = {"torch": 50, "jax": 20}


@st.composite
def problems(draw):
    h, w = draw(st.sampled_from(SHAPES))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    z = draw(st.floats(0.1, 100.0)) * (1.0 + rng.uniform(0, draw(st.floats(0.0, 0.3)), (h, w)))
    if draw(st.booleans()):
        z[rng.random((h, w)) < 0.2] = np.inf
    reject = draw(st.floats(1e-3, 10.0))
    params = dict(reject_radius=reject,
                  accept_radius=reject * draw(st.floats(0.0, 1.5)),
                  intensity=draw(st.floats(0.0, 20.0)))
    n = None
    if draw(st.booleans()):
        n = rng.standard_normal((3, h, w))
        params.update(normal_scale=draw(st.floats(0.0, 1.0)) * reject,
                      accept_angle=draw(st.floats(-1.0, 1.0)))
    temperature = draw(st.sampled_from([1e-6, 1e-2, 0.1, 0.5, 2.0, 50.0]))
    quality = draw(st.integers(1, 2))
    return z, n, params, temperature, quality


@pytest.mark.parametrize("backend", BACKENDS)
def test_property_bounded_and_finite(backend):
    @settings(max_examples=EXAMPLES[backend])
    @given(problems())
    def check(problem):
        z, n, params, temperature, quality = problem
        ao, g = run(backend, z, normals=n, grad=True, quality=quality, kernel_scale=KS,
                    temperature=temperature, **params)
        in_unit(ao)
        finite_grads(g)
        assert np.all(ao[~np.isfinite(z)] == 1.0)

    check()


@st.composite
def lattice_problems(draw):
    """Z on multiples of 0.01 and radii half-way between multiples: no threshold ties."""
    h, w = draw(st.sampled_from(SHAPES))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    z = 1.0 + 0.01 * rng.integers(0, draw(st.integers(2, 12)), (h, w))
    a = draw(st.integers(0, 3))
    r = draw(st.integers(a + 1, 8))
    return z, dict(accept_radius=0.01 * (a + 0.5), reject_radius=0.01 * (r + 0.5),
                   intensity=draw(st.floats(0.1, 3.0)), quality=draw(st.integers(1, 2)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_property_soft_to_hard(backend):
    """As T -> 0 the soft result converges to the hard one (both backends agree with it)."""

    @settings(max_examples=EXAMPLES[backend])
    @given(lattice_problems())
    def check(problem):
        z, kw = problem
        hard = ref.reference_hdao(z, kernel_scale=KS, **kw)
        errs = [np.abs(run(backend, z, kernel_scale=KS, temperature=t, **kw) - hard).max()
                for t in (0.1, 1e-3, 1e-6)]
        # (a product of two sigmoids need not approach 0 monotonically at coarse T, so
        # monotonicity is asserted on the fixed scene of test_grad.py; here: convergence)
        assert errs[1] < 1e-9 and errs[2] < 1e-12 and errs[2] <= errs[0], errs
        np.testing.assert_allclose(run(backend, z, kernel_scale=KS, temperature=None, **kw),
                                   hard, atol=1e-12)

    check()

