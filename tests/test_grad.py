"""Differentiation of the soft operator (float64): gradcheck / gradgradcheck (torch),
check_grads order 2 fwd + rev (JAX), torch vs JAX gradient parity, JAX transformations,
torch.compile, and soft -> hard convergence as the temperature shrinks.

Images are tiny (6 x 7, quality 1-2) and the scenes avoid the AO clamp and zero-length normals,
where the operator is not differentiable (a kink / n / |n| at 0), so the finite differences
are meaningful. Shapes come from a fixed pool so JAX compiles each function once.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from tests.helpers import reference as ref
from tests.helpers import scenes

torch = pytest.importorskip("torch")
jax = pytest.importorskip("jax")

import hdao_diff.torch as hdt  # noqa: E402

# Parameter values used throughout: inside the valid range, no AO clamp on these scenes.
P = dict(reject_radius=0.07, accept_radius=0.00312, intensity=1.0, normal_scale=0.3,
         accept_angle=0.9)
NAMES = tuple(P)
T = 0.5
KS = (1.0, 1.0)
H, W = 6, 7


@functools.cache
def inputs():
    """(z, normals, mask) numpy: a rough random field (many soft valleys), normals of all
    lengths but none zero, a random mask."""
    z = scenes.random_field(H, W, seed=1)
    n = scenes.flat_and_rough_normals(H, W, seed=3)
    n[:, H // 2, W - 2] = (0.1, 0.2, -0.9)  # replace the zero vector: n / |n| is not smooth at 0
    m = scenes.random_mask(H, W, seed=1)
    return z, n, m


CONFIGS = {  # name: (quality, normals?, mask?)
    "plain_q2": (2, False, False),
    "mask_q2": (2, False, True),
    "normals_q1": (1, True, False),
    "normals_mask_q2": (2, True, True),
}


def _torch_fn(quality, with_n, with_m):
    z, n, m = inputs()
    mt = torch.from_numpy(m)[None, None] if with_m else None

    def f(zt, nt, *params):
        kw = dict(zip(NAMES, params, strict=False))
        if not with_n:
            kw.pop("normal_scale", None)
            kw.pop("accept_angle", None)
        return hdt.hdao(zt, quality=quality, kernel_scale=KS, normals=nt if with_n else None,
                        mask=mt, temperature=T, **kw)

    zt = torch.from_numpy(z)[None, None].requires_grad_()
    nt = torch.from_numpy(n)[None].requires_grad_(with_n)
    k = 5 if with_n else 3
    params = [torch.tensor(P[name], dtype=torch.float64, requires_grad=True)
              for name in NAMES[:k]]
    return f, (zt, nt, *params)


def _assert_informative(f, args):
    """The check must be about something: some pixels occluded, none clamped, all finite."""
    out = f(*args).detach()
    assert torch.isfinite(out).all()
    assert (out < 0.999).sum() >= 5
    assert (out > 0).all()


@pytest.mark.xdist_group("grad_torch")
@pytest.mark.parametrize("config", list(CONFIGS))
def test_torch_gradcheck(config):
    f, args = _torch_fn(*CONFIGS[config])
    _assert_informative(f, args)
    # the full Jacobian (slow mode) for one configuration, random projections for the rest
    fast = config != "plain_q2"
    torch.manual_seed(0)  # the projections: the same whichever tests ran before in this worker
    assert torch.autograd.gradcheck(f, args, fast_mode=fast, atol=1e-6, rtol=1e-5)


@pytest.mark.xdist_group("gradgrad_torch")
@pytest.mark.parametrize("config", list(CONFIGS))
def test_torch_gradgradcheck(config):
    f, args = _torch_fn(*CONFIGS[config])
    # fast mode projects on random vectors: seeded, so the outcome does not depend on which
    # tests ran before in this worker. rtol 5e-5: finite differences of the steep soft tests'
    # first derivatives are off by up to ~1.5e-5 on some projections (a wrong second
    # derivative is off by O(1)).
    torch.manual_seed(0)
    assert torch.autograd.gradgradcheck(f, args, fast_mode=True, atol=1e-6, rtol=5e-5)


def _jax_fn(hdj, quality, with_n, with_m):
    import jax.numpy as jnp

    z, n, m = inputs()
    mj = jnp.asarray(m) if with_m else None

    if with_n:

        def f(zj, nj, r, a, i, ns, aa):
            return hdj.hdao(zj, r, a, i, quality=quality, kernel_scale=KS, normals=nj,
                            normal_scale=ns, accept_angle=aa, mask=mj, temperature=T)

        args = (jnp.asarray(z), jnp.asarray(n), *(jnp.asarray(P[k]) for k in NAMES))
    else:

        def f(zj, r, a, i):
            return hdj.hdao(zj, r, a, i, quality=quality, kernel_scale=KS, mask=mj,
                            temperature=T)

        args = (jnp.asarray(z), *(jnp.asarray(P[k]) for k in NAMES[:3]))
    return f, args


@pytest.mark.slow  # second order under XLA: long compiles
@pytest.mark.xdist_group("grad_jax")
@pytest.mark.parametrize("mode", ["fwd", "rev"])
@pytest.mark.parametrize("config", ["mask_q2", "normals_mask_q2"])
def test_jax_check_grads(hdj, config, mode):
    """Second order through the scan's custom_jvp, at quality 1: order 2 compiles slowly with
    the number of gathers, and ring 1's two gathers already carry the scan from one to the next
    (every gather runs the same scan body)."""
    from jax.test_util import check_grads

    f, args = _jax_fn(hdj, 1, *CONFIGS[config][1:])
    check_grads(jax.jit(f), args, order=2, modes=[mode], eps=1e-6, atol=1e-5, rtol=1e-5)


@pytest.mark.xdist_group("grad_parity")
@pytest.mark.parametrize("config", ["plain_q2", "normals_mask_q2"])
def test_torch_jax_gradient_parity(hdj, config):
    """d(sum(weights * AO)) / d(z, normals, every parameter): torch autograd == jax.grad."""
    import jax.numpy as jnp

    quality, with_n, with_m = CONFIGS[config]
    wgt = np.random.default_rng(5).uniform(0.5, 1.5, size=(H, W))
    f, args = _torch_fn(quality, with_n, with_m)
    loss = (f(*args)[0, 0] * torch.from_numpy(wgt)).sum()
    targets = [a for a in args if a.requires_grad]
    g_torch = [g.numpy() for g in torch.autograd.grad(loss, targets)]

    fj, args_j = _jax_fn(hdj, quality, with_n, with_m)
    lossj = lambda *a: jnp.sum(fj(*a) * wgt)  # noqa: E731
    g_jax = jax.jit(jax.grad(lossj, argnums=tuple(range(len(args_j)))))(*args_j)
    assert len(g_jax) == len(g_torch)
    for gt, gj in zip(g_torch, g_jax, strict=True):
        gj = np.asarray(gj).reshape(gt.shape)
        assert np.all(np.isfinite(gj))
        np.testing.assert_allclose(gj, gt, rtol=1e-9, atol=1e-12)
    # every parameter and z carries a gradient (the check is not vacuous)
    for g in g_torch:
        assert np.abs(g).max() > 1e-8


@pytest.mark.xdist_group("grad_parity")
def test_jax_transformations(hdj):
    """jit == eager; vmap == per-item; jvp == linearize == grad . tangent (forward = reverse)."""
    import jax.numpy as jnp

    f, args = _jax_fn(hdj, 2, False, True)
    eager = f(*args)
    f = jax.jit(f)  # the transformations below compile once each
    np.testing.assert_allclose(np.asarray(jax.jit(f)(*args)), np.asarray(eager), atol=1e-13)

    # vmap over a batch of three depth buffers (and over a batched parameter)
    z = np.asarray(args[0])
    zb = jnp.asarray(np.stack([z, z + 0.013 * np.arange(W), z[::-1].copy()]))
    rb = jnp.asarray([0.07, 0.05, 0.09])
    vm = jax.vmap(f, in_axes=(0, 0, None, None))(zb, rb, *args[2:])
    for b in range(3):
        np.testing.assert_allclose(np.asarray(vm[b]), np.asarray(f(zb[b], rb[b], *args[2:])),
                                   atol=1e-13)

    rng = np.random.default_rng(7)
    tangents = tuple(jnp.asarray(rng.standard_normal(np.shape(a))) for a in args)
    primal, tan = jax.jvp(f, args, tangents)
    np.testing.assert_allclose(np.asarray(primal), np.asarray(eager), atol=1e-13)
    primal2, lin = jax.linearize(f, *args)
    np.testing.assert_allclose(np.asarray(lin(*tangents)), np.asarray(tan), atol=1e-12)
    # reverse mode: <grad of <c, f>, tangent> equals <c, jvp>
    c = jnp.asarray(rng.standard_normal((H, W)))
    grads = jax.grad(lambda *a: jnp.sum(c * f(*a)), argnums=(0, 1, 2, 3))(*args)
    lhs = sum(float(jnp.sum(g * t)) for g, t in zip(grads, tangents, strict=True))
    assert lhs == pytest.approx(float(jnp.sum(c * tan)), rel=1e-9, abs=1e-12)
    assert abs(lhs) > 1e-6
    # and the forward derivative matches a central finite difference
    eps = 1e-6
    plus = f(*(a + eps * t for a, t in zip(args, tangents, strict=True)))
    minus = f(*(a - eps * t for a, t in zip(args, tangents, strict=True)))
    np.testing.assert_allclose(np.asarray(tan), np.asarray((plus - minus) / (2 * eps)),
                               atol=1e-6)


@pytest.mark.slow
@pytest.mark.xdist_group("compile")
@pytest.mark.filterwarnings("ignore:.*torch.jit.script_method.*:DeprecationWarning")
# dynamo itself reads `.grad` of the non-leaf 0-d parameter views while tracing; pytest's
# warnings-as-errors would turn that benign UserWarning into an InternalTorchDynamoError
@pytest.mark.filterwarnings("ignore:The .grad attribute of a Tensor that is not a leaf")
def test_torch_compile_matches_eager():
    """torch.compile (inductor, CPU) of the soft op: values and gradients equal eager."""
    z, _, m = inputs()
    zt = torch.from_numpy(z).float()[None, None]
    mt = torch.from_numpy(m)[None, None]

    def f(zz, r, i):
        return hdt.hdao(zz, r, 0.00312, i, quality=1, kernel_scale=KS, mask=mt, temperature=T)

    def run(fn):
        zz = zt.clone().requires_grad_()
        r = torch.tensor(0.07, requires_grad=True)
        i = torch.tensor(1.0, requires_grad=True)
        out = fn(zz, r, i)
        out.sum().backward()
        return out.detach(), zz.grad, r.grad, i.grad

    torch._dynamo.reset()
    compiled = run(torch.compile(f, backend="inductor"))
    eager = run(f)
    for c, e in zip(compiled, eager, strict=True):
        torch.testing.assert_close(c, e, atol=1e-5, rtol=1e-5)
    assert eager[1].abs().max() > 1e-4


# --------------------------------------------------------------------------------------------
# Soft -> hard: on a quantised scene (every depth difference a multiple of 0.01, radii half-way
# between multiples, normal dots in {1, 0.8, 0.64, 0.28}, accept angle 0.9) no sample sits on a
# threshold, so the soft result converges to the hard one, monotonically, normals included.

TEMPS = (1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001)
QKW = dict(reject_radius=0.045, accept_radius=0.005, intensity=1.0, quality=3,
           kernel_scale=(1.0, 1.0), normal_scale=0.05, accept_angle=0.9)


@functools.cache
def quant():
    z, n = scenes.quantised_scene(12, 13, seed=4)
    return z, n


def _errors(run, with_n):
    z, n = quant()
    nn = n if with_n else None
    hard = run(z, nn, None)
    expected = ref.reference_hdao(z, normals=nn, **QKW)
    np.testing.assert_allclose(hard, expected, atol=1e-12)
    assert (hard < 1).sum() >= 10
    return [float(np.abs(run(z, nn, t) - hard).max()) for t in TEMPS]


def _check_convergence(errs):
    assert all(np.isfinite(errs))
    assert errs[0] > 1e-2  # a large temperature is visibly soft
    for a, b in zip(errs, errs[1:], strict=False):
        assert b <= a * 1.0000001, errs
    assert errs[-1] < 1e-8, errs


@pytest.mark.xdist_group("soft_hard")
@pytest.mark.parametrize("with_n", [False, True], ids=["plain", "normals"])
def test_soft_to_hard_torch(with_n):
    def run(z, n, t):
        kw = dict(QKW)
        nt = None if n is None else torch.from_numpy(n)[None]
        return hdt.hdao(torch.from_numpy(z)[None, None], normals=nt, temperature=t,
                        **kw).numpy()[0, 0]

    _check_convergence(_errors(run, with_n))


@pytest.mark.xdist_group("soft_hard")
@pytest.mark.parametrize("with_n", [False, True], ids=["plain", "normals"])
def test_soft_to_hard_jax(hdj, with_n):
    import jax.numpy as jnp

    def run(z, n, t):
        kw = dict(QKW)
        nj = None if n is None else jnp.asarray(n)
        return np.asarray(hdj.hdao(jnp.asarray(z), normals=nj, temperature=t, **kw))

    _check_convergence(_errors(run, with_n))
