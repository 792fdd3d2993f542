"""The fast paths equal the shared kernel under plain autodiff: values, reverse and forward mode.

torch: `hdao_diff.torch.hdao` (the recomputing autograd.Function of `_compiled`, eager here and
compiled in one test) against `_kernel.ao_definition` with the plain gather loop and autograd.
JAX: `hdao_diff.jax.hdao` (the scan over gathers with its hand-written custom_jvp, `_compiled`)
against the same kernel unrolled under plain autodiff.
float64, small images with sky, every optional input, hard and soft; and one float32 check of
the torch closed form against float32 sigmoids.
"""

from __future__ import annotations

import numpy as np
import pytest

from hdao_diff._pattern import recipe
from tests.helpers import scenes
from tests.helpers.compare import assert_close_scaled as _close
from tests.helpers.plain import PARAMS, grad_scene, plain_hdao

# torch's own JVP decompositions and inductor still call the deprecated torch.jit.script.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script:DeprecationWarning")

# (name, quality, kernel_scale, normals?, mask?, temperature). Low qualities: the plain JAX
# reference unrolls every gather, and its reverse-mode compile grows fast with them (the scan
# and the per-gather torch functions run the same code at every quality).
CASES = [
    ("soft", 2, (1.0, 1.0), False, False, 0.2),
    ("soft_normals_mask", 1, (1.5, 0.7), True, True, 0.1),
    ("soft_normals_q1", 1, (2.0, 1.5), True, False, 0.5),
    ("hard_normals_mask", 2, (1.0, 1.0), True, True, None),
]
IDS = [c[0] for c in CASES]


# --------------------------------------------------------------------------------------------
# torch


@pytest.fixture(scope="module")
def torch():
    return pytest.importorskip("torch")


def _torch_inputs(torch, normals, mask):
    z, n, m = grad_scene()
    zt = torch.tensor(z)[None, None]
    nt = torch.tensor(n)[None] if normals else None
    mt = torch.tensor(m)[None, None] if mask else None
    ps = [torch.tensor(v, dtype=torch.float64) for v in PARAMS[: 5 if normals else 3]]
    return zt, nt, mt, ps


def _torch_fast(torch, q, ks, t, zt, nt, mt, ps):
    import hdao_diff.torch as hdt

    kw = {} if nt is None else {"normal_scale": ps[3], "accept_angle": ps[4]}
    return hdt.hdao(zt, *ps[:3], quality=q, kernel_scale=ks, normals=nt, mask=mt,
                    temperature=t, kernel="compiled", **kw)


def _torch_plain(torch, q, ks, t, zt, nt, mt, ps):
    from hdao_diff.torch import _ops

    ao = plain_hdao(_ops, zt[:, 0], recipe(q, ks), ps, normals=nt,
                    mask=None if mt is None else mt[:, 0], temperature=t)
    return ao[:, None]


@pytest.mark.parametrize("name,q,ks,normals,mask,t", CASES, ids=IDS)
def test_torch_values_and_reverse_mode(torch, monkeypatch, name, q, ks, normals, mask, t):
    results = []
    for f in (_torch_fast, _torch_plain):
        zt, nt, mt, ps = _torch_inputs(torch, normals, mask)
        leaves = [zt, *([nt] if nt is not None else []), *ps]
        for x in leaves:
            x.requires_grad_(True)
        ao = f(torch, q, ks, t, zt, nt, mt, ps)
        weight = torch.linspace(0.5, 1.5, ao.numel(), dtype=ao.dtype).reshape(ao.shape)
        grads = torch.autograd.grad((ao * weight).sum(), leaves, allow_unused=True,
                                    materialize_grads=True)
        results.append((ao.detach(), [g.detach() for g in grads]))
    (a_fast, g_fast), (a_plain, g_plain) = results
    assert (a_plain < 1).sum() >= 10
    _close(a_fast, a_plain, f"{name}: values")
    for i, (gf, gp) in enumerate(zip(g_fast, g_plain, strict=True)):
        _close(gf, gp, f"{name}: gradient of input {i}")
    if t is not None:
        assert g_plain[0].abs().max() > 0  # the comparison is not vacuous


@pytest.mark.parametrize("name,q,ks,normals,mask,t", CASES[:2], ids=IDS[:2])
def test_torch_depth_only_backward(torch, monkeypatch, name, q, ks, normals, mask, t):
    """Parameters that need no gradient (e.g. the module's buffers): the backward leaves their
    terms out, and the depth and normal gradients are unchanged."""
    results = []
    for f in (_torch_fast, _torch_plain):
        zt, nt, mt, ps = _torch_inputs(torch, normals, mask)
        leaves = [zt, *([nt] if nt is not None else [])]
        for x in leaves:
            x.requires_grad_(True)
        ao = f(torch, q, ks, t, zt, nt, mt, ps)
        weight = torch.linspace(0.5, 1.5, ao.numel(), dtype=ao.dtype).reshape(ao.shape)
        results.append(torch.autograd.grad((ao * weight).sum(), leaves))
    assert results[1][0].abs().max() > 0
    for i, (gf, gp) in enumerate(zip(*results, strict=True)):
        _close(gf, gp, f"{name}: gradient of input {i}")


@pytest.mark.parametrize("name,q,ks,normals,mask,t", CASES[:2], ids=IDS[:2])
def test_torch_forward_mode(torch, monkeypatch, name, q, ks, normals, mask, t):
    zt, nt, mt, ps = _torch_inputs(torch, normals, mask)
    primals = [zt, *([nt] if nt is not None else []), *ps]
    gen = torch.Generator().manual_seed(1)
    tangents = [torch.randn(x.shape, generator=gen, dtype=x.dtype) for x in primals]
    tangents[0] = torch.where(torch.isfinite(zt), tangents[0], 0.0)  # no tangent on sky

    def call(f):
        def g(*xs):
            zz, rest = xs[0], list(xs[1:])
            nn = rest.pop(0) if nt is not None else None
            return f(torch, q, ks, t, zz, nn, mt, rest)

        return torch.func.jvp(g, tuple(primals), tuple(tangents))

    (v_fast, t_fast), (v_plain, t_plain) = call(_torch_fast), call(_torch_plain)
    _close(v_fast, v_plain, f"{name}: values")
    assert t_plain.abs().max() > 0
    _close(t_fast / t_plain.abs().max(), t_plain / t_plain.abs().max(), f"{name}: tangents")


def test_torch_gradcheck_and_gradgradcheck(torch, monkeypatch):
    """The hand-written backward (gradcheck) and the create_graph fallback (gradgradcheck)."""
    import hdao_diff.torch as hdt

    z = torch.tensor(scenes.random_field(5, 6, seed=2))[None, None].requires_grad_(True)
    reject = torch.tensor(0.07, dtype=torch.float64, requires_grad=True)
    accept = torch.tensor(0.01, dtype=torch.float64, requires_grad=True)

    def f(z, reject, accept):
        return hdt.hdao(z, reject, accept, quality=1, kernel_scale=(1.0, 1.0), temperature=0.5)

    assert torch.autograd.gradcheck(f, (z, reject, accept))
    assert torch.autograd.gradgradcheck(f, (z, reject, accept))


@pytest.mark.parametrize("t", [0.05, 1e-3])
def test_torch_float32_closed_form_is_as_accurate_as_sigmoids(torch, monkeypatch, t):
    """float32: the fast path's closed-form pair (no subnormals, terms below 2.3e-13 dropped)
    is as close to float64 as the plain kernel's float32 sigmoids are, values and gradients,
    on the same float32-rounded inputs. Steep temperatures put most samples far out on the
    sigmoids' tails, where the dropping happens."""
    out = {}
    for key, f, dt in (("fast", _torch_fast, torch.float32), ("plain", _torch_plain, torch.float32),
                       ("ref", _torch_plain, torch.float64)):
        zt, nt, mt, ps = _torch_inputs(torch, True, True)

        def rounded(x, dt=dt):
            return x.float().to(dt).requires_grad_(True)

        zt, nt, ps = rounded(zt), rounded(nt), [rounded(x) for x in ps]
        ao = f(torch, 2, (1.0, 1.0), t, zt, nt, mt, ps)
        grads = torch.autograd.grad(ao.sum(), [zt, nt, *ps])
        out[key] = [ao.detach().double(), *(g.double() for g in grads)]
    assert (out["ref"][0] < 1).sum() >= 10
    assert float(out["ref"][1].abs().max()) > 1e-3  # the depth gradient is not vacuous
    for i, (fast, plain, ref) in enumerate(zip(*out.values(), strict=True)):
        # a gradient below 1e-6 is float32 noise (at T = 1e-3 d/d(accept) is ~1e-14)
        scale = max(float(ref.abs().max()), 1e-6)
        err_fast = float((fast - ref).abs().max()) / scale
        err_plain = float((plain - ref).abs().max()) / scale
        assert np.isfinite(err_fast) and err_fast <= 2 * err_plain + 1e-6, (i, err_fast, err_plain)


@pytest.mark.slow  # inductor compiles the per-gather functions
def test_torch_compiled_path_matches(torch, monkeypatch):
    """The torch.compile'd per-gather functions give the eager functions' values and grads."""
    from hdao_diff.torch import _compiled

    results = []
    for min_pixels in (0, _compiled.COMPILE_MIN_PIXELS):  # compiled at every size, then eager
        monkeypatch.setattr(_compiled, "COMPILE_MIN_PIXELS", min_pixels)
        zt, nt, mt, ps = _torch_inputs(torch, True, False)
        for x in (zt, nt, *ps):
            x.requires_grad_(True)
        ao = _torch_fast(torch, 2, (1.0, 1.0), 0.2, zt, nt, mt, ps)
        grads = torch.autograd.grad(ao.sum(), [zt, nt, *ps])
        results.append((ao.detach(), grads))
        if min_pixels == 0:
            assert not _compiled._compiled_fns.get("broken"), _compiled._compiled_fns.get("broken")
    (a1, g1), (a0, g0) = results
    _close(a1, a0, "compiled values")
    for i, (x, y) in enumerate(zip(g1, g0, strict=True)):
        _close(x, y, f"compiled gradient {i}")


# --------------------------------------------------------------------------------------------
# JAX


@pytest.fixture(scope="module")
def jax(jax_x64):
    return jax_x64


def _jax_fns(jax, q, ks, normals, mask, t):
    import jax.numpy as jnp

    import hdao_diff.jax as hdj
    from hdao_diff.jax import _ops

    z, n, m = grad_scene()
    z, n, m = jnp.asarray(z), jnp.asarray(n) if normals else None, jnp.asarray(m)
    m = m if mask else None
    k = 5 if normals else 3

    def fast(z, p):
        kw = {} if n is None else {"normals": n, "normal_scale": p[3], "accept_angle": p[4]}
        return hdj.hdao(z, p[0], p[1], p[2], quality=q, kernel_scale=ks, mask=m,
                        temperature=t, kernel="compiled", **kw)

    def plain(z, p):
        return plain_hdao(_ops, z, recipe(q, ks), p, normals=n, mask=m, temperature=t)

    return fast, plain, z, jnp.asarray(PARAMS[:k])


# soft_normals_q1 is left out: it runs the same scan and jvp as soft_normals_mask (the mask and
# the kernel scale act outside the gather loop), and each case compiles for seconds.
JAX_CASES = [c for c in CASES if c[0] != "soft_normals_q1"]


@pytest.mark.parametrize("name,q,ks,normals,mask,t", JAX_CASES, ids=[c[0] for c in JAX_CASES])
def test_jax_values_reverse_and_forward_mode(jax, name, q, ks, normals, mask, t):
    import jax.numpy as jnp

    fast, plain, z, p = _jax_fns(jax, q, ks, normals, mask, t)
    zf = jnp.where(jnp.isfinite(z), z, 0.0)
    zsky = jnp.isfinite(z)

    def lift(f):  # differentiate w.r.t. finite depths only (sky stays +inf)
        return lambda zz, pp: f(jnp.where(zsky, zz, jnp.inf), pp)

    weight = jnp.linspace(0.5, 1.5, z.size).reshape(z.shape)
    tz = jnp.where(zsky, jnp.sin(jnp.arange(z.size).reshape(z.shape)), 0.0)

    def everything(f):  # one jit per implementation: XLA compiles dominate this test
        def run(zz, pp):
            g = jax.grad(lambda a, b: (f(a, b) * weight).sum(), argnums=(0, 1))(zz, pp)
            # forward mode along depth and parameters at once (what jax.linearize gives LM)
            _, tan = jax.jvp(f, (zz, pp), (tz, jnp.linspace(-1.0, 1.0, pp.size) * pp))
            return (f(zz, pp), *g, tan)

        return jax.jit(run)(zf, p)

    out = {"fast": everything(lift(fast)), "plain": everything(lift(plain))}
    names = ("values", "grad z", "grad params", "jvp z and params")
    for what, a, b in zip(names, out["fast"], out["plain"], strict=True):
        scale = max(1.0, float(jnp.abs(b).max()))
        _close(np.asarray(a) / scale, np.asarray(b) / scale, f"{name}: {what}")
    if t is not None:
        assert float(jnp.abs(out["plain"][1]).max()) > 0
