"""torch.func's transforms on every kernel equal plain autodiff of the definition (float64).

The definition is `kernel="plain"` (the shared kernel's plain loop) differentiated by the
autograd engine alone: `torch.autograd.grad` (reverse), `torch.autograd.functional.jvp`
(forward, by the double-backward trick), Jacobians and Hessians row by row, vmap as a Python
loop. Each transform (grad, vjp, jvp, jacrev, jacfwd, hessian, vmap, vmap(grad), vmap(jvp),
grad(grad)) runs through kernel="plain", "compiled" and "native", without extras, with normals
and with a mask. The scene has sky and its soft AO is far from constant, so every gradient
compared is nonzero.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from tests.helpers import scenes

torch = pytest.importorskip("torch")
func = torch.func

import hdao_diff.torch as hdt  # noqa: E402
from hdao_diff import kernel_info  # noqa: E402
from hdao_diff._errors import UnsupportedTransformError  # noqa: E402

pytestmark = [
    pytest.mark.filterwarnings("ignore:`torch.jit.script:DeprecationWarning"),
    pytest.mark.skipif(kernel_info("native")["cpu"] != "native",
                       reason="the native kernel did not load"),
]

TOL = 1e-9  # relative to each compared array's largest magnitude
H, W = 10, 12
PARAMS = (0.07, 0.00312, 2.14, 0.3, 0.9)  # reject, accept, intensity, normal_scale, angle
KERNELS = ("plain", "compiled", "native")
EXTRAS = ("none", "normals", "mask")
V = 3  # the vmapped batch


def _scene(extras, seed=4):
    z = scenes.add_sky(scenes.random_field(H, W, seed=seed), "blobs")
    zt = torch.tensor(z)[None, None]
    n = torch.tensor(scenes.flat_and_rough_normals(H, W, seed=seed))[None]
    m = torch.tensor(scenes.random_mask(H, W, seed=seed))[None, None]
    p = torch.tensor(PARAMS[: 5 if extras == "normals" else 3], dtype=torch.float64)
    prim = (zt, n, p) if extras == "normals" else (zt, p)
    return prim, (m if extras == "mask" else None)


def _op(kernel, mask):
    """ao(z, [normals,] params): the operator as a function of its differentiable inputs."""

    def f(z, *rest):
        p = rest[-1]
        n = rest[0] if len(rest) == 2 else None
        kw = {} if n is None else {"normal_scale": p[3], "accept_angle": p[4]}
        return hdt.hdao(z, p[0], p[1], p[2], quality=1, kernel_scale=(1.0, 1.0), normals=n,
                        mask=mask, temperature=0.2, kernel=kernel, **kw)

    return f


def _weight(shape, seed=0):
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def _loss(f, w):
    return lambda *x: (f(*x) * w).sum()


def _tangents(prim, seed=1):
    gen = torch.Generator().manual_seed(seed)
    t = [torch.randn(x.shape, generator=gen, dtype=x.dtype) for x in prim]
    t[0] = torch.where(torch.isfinite(prim[0]), t[0], 0.0)  # no tangent on sky
    return tuple(t)


# --- plain autodiff of the definition, by the autograd engine ------------------------------


def _leaves(prim):
    return [x.detach().clone().requires_grad_(True) for x in prim]


def _ref_grad(f, prim, create_graph=False):
    x = _leaves(prim)
    return x, torch.autograd.grad(f(*x), x, create_graph=create_graph)


def _ref_vjp(f, prim, w):
    x = _leaves(prim)
    return torch.autograd.grad(f(*x), x, w)


def _ref_jvp(f, prim, t):
    return torch.autograd.functional.jvp(f, prim, t)[1]


def _ref_jacobian(f, prim):
    """Row by row: one reverse pass per output element."""
    x = _leaves(prim)
    out = f(*x).reshape(-1)
    rows = [torch.autograd.grad(o, x, retain_graph=True) for o in out]
    return [torch.stack([r[i] for r in rows]).reshape(*f(*prim).shape, *prim[i].shape)
            for i in range(len(prim))]


def _ref_hessian_params(loss, prim):
    x, g = _ref_grad(loss, prim, create_graph=True)
    gp = g[-1]
    return torch.stack([torch.autograd.grad(gp[i], x[-1], retain_graph=True)[0]
                        for i in range(gp.numel())])


def _batched(prim, seed=2):
    """V scenes: depth and normals jittered, parameters scaled, item by item."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for x in prim:
        k = 1.0 + 0.05 * torch.rand((V, *([1] * x.dim())), generator=gen, dtype=x.dtype)
        out.append(x[None] * k)
    return tuple(out)


# --- the comparison ----------------------------------------------------------------------


def _close(got, want, what):
    got = got if isinstance(got, (tuple, list)) else (got,)
    want = want if isinstance(want, (tuple, list)) else (want,)
    assert len(got) == len(want), what
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        a, b = a.detach().numpy(), b.detach().numpy()
        assert a.shape == b.shape, f"{what}[{i}]: {a.shape} vs {b.shape}"
        assert np.all(np.isfinite(a)), f"{what}[{i}]"
        scale = float(np.abs(b).max())
        assert scale > 0, f"{what}[{i}]: the reference is zero, the comparison vacuous"
        np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=TOL,
                                   err_msg=f"{what}[{i}]")


def _run(transform, kernel, extras):
    """(the transform through `kernel`, the same transform by plain autodiff of the
    definition) of the scene `extras` says."""
    prim, mask = _scene(extras)
    f = _op(kernel, mask)
    w = _weight(f(*prim).shape)
    args = tuple(range(len(prim)))
    # Jacobians of the depth and the parameters (the normals' columns: grad, vjp, jvp)
    jargs = (0, len(prim) - 1)
    if transform == "grad":
        return func.grad(_loss(f, w), argnums=args)(*prim)
    if transform == "vjp":
        return func.vjp(f, *prim)[1](w)
    if transform == "jvp":
        return func.jvp(f, prim, _tangents(prim))[1]
    if transform in ("jacrev", "jacfwd"):
        return getattr(func, transform)(f, argnums=jargs)(*prim)
    if transform == "hessian":
        return func.hessian(_loss(f, w), argnums=len(prim) - 1)(*prim)
    if transform == "vmap":
        return func.vmap(f)(*_batched(prim))
    if transform == "vmap_grad":
        return func.vmap(func.grad(_loss(f, w), argnums=args))(*_batched(prim))
    if transform == "vmap_jvp":
        tb = tuple(torch.stack(c) for c in zip(*_vtangents(prim), strict=True))
        return func.vmap(lambda *t: func.jvp(f, prim, t)[1])(*tb)
    if transform == "grad_grad":
        # the Hessian-vector product of the loss: grad of <grad, v>
        inner = func.grad(_loss(f, w), argnums=args)
        return func.grad(_dot(inner, _tangents(prim, seed=3)), argnums=args)(*prim)
    if transform == "grad_jvp":
        # reverse over forward: the gradient of <jvp, w> in the primals
        t = _tangents(prim)
        return func.grad(lambda *x: (func.jvp(f, x, t)[1] * w).sum(), argnums=args)(*prim)
    raise AssertionError(transform)


def _dot(g, v):
    return lambda *x: sum((gi * vi).sum() for gi, vi in zip(g(*x), v, strict=True))


def _vtangents(prim):
    return [_tangents(prim, seed=s) for s in range(V)]


@functools.cache
def _reference(transform, extras):
    prim, mask = _scene(extras)
    ref = _op("plain", mask)
    w = _weight(ref(*prim).shape)
    if transform == "grad":
        return _ref_grad(_loss(ref, w), prim)[1]
    if transform == "vjp":
        return _ref_vjp(ref, prim, w)
    if transform == "jvp":
        return _ref_jvp(ref, prim, _tangents(prim))
    if transform in ("jacrev", "jacfwd"):
        jac = _ref_jacobian(ref, prim)
        return jac[0], jac[-1]
    if transform == "hessian":
        return _ref_hessian_params(_loss(ref, w), prim)
    if transform == "vmap":
        return torch.stack([ref(*x) for x in zip(*_batched(prim), strict=True)])
    if transform == "vmap_grad":
        rows = [_ref_grad(_loss(ref, w), x)[1] for x in zip(*_batched(prim), strict=True)]
        return [torch.stack(c) for c in zip(*rows, strict=True)]
    if transform == "vmap_jvp":
        return torch.stack([_ref_jvp(ref, prim, t) for t in _vtangents(prim)])
    if transform == "grad_grad":
        x, g = _ref_grad(_loss(ref, w), prim, create_graph=True)
        return torch.autograd.grad(_dot(lambda *_: g, _tangents(prim, seed=3))(*x), x)
    if transform == "grad_jvp":
        # the jvp by double backward, itself built with create_graph, then reverse mode
        x = _leaves(prim)
        t = _tangents(prim)
        jv = torch.autograd.functional.jvp(ref, tuple(x), t, create_graph=True)[1]
        return torch.autograd.grad((jv * w).sum(), x)
    raise AssertionError(transform)


TRANSFORMS = ("grad", "vjp", "jvp", "jacrev", "jacfwd", "hessian", "vmap", "vmap_grad",
              "vmap_jvp", "grad_grad", "grad_jvp")


@pytest.mark.parametrize("extras", EXTRAS)
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("transform", TRANSFORMS)
def test_transform_equals_plain_autodiff(transform, kernel, extras):
    _close(_run(transform, kernel, extras), _reference(transform, extras),
           f"{transform} on kernel={kernel!r}, {extras}")


def _jvp_of_jvp(f, x):
    one = torch.ones_like(x)
    return func.jvp(lambda y: func.jvp(f, (y,), (one,))[1], (x,), (one,))[1]


@pytest.mark.parametrize("nest", ["jvp_jvp", "jacfwd_jacfwd"])
@pytest.mark.parametrize("kernel", ["compiled", "native"])
def test_forward_over_forward_is_a_typed_error(kernel, nest):
    """torch.func never differentiates an autograd.Function's jvp rule again (the tangent of
    the tangent would be 0): the two kernels with one refuse, naming what serves it."""
    (z, p), _ = _scene("none")
    f = _op(kernel, None)
    with pytest.raises(UnsupportedTransformError, match=f"kernel='{kernel}'.*'plain' serves"):
        if nest == "jvp_jvp":
            _jvp_of_jvp(lambda q: f(z, q), p)
        else:
            func.jacfwd(func.jacfwd(lambda q: f(z, q).sum()))(p)


def test_forward_over_forward_on_plain():
    (z, p), _ = _scene("none")
    got = _jvp_of_jvp(lambda q: _op("plain", None)(z, q), p)
    x = _leaves((p,))[0]
    g = torch.autograd.grad(_op("plain", None)(z, x).sum(), x, create_graph=True)[0].sum()
    want = torch.autograd.grad(g, x)[0].sum()  # 1' H 1, summed over the AO
    _close(got.sum(), want, "jvp of jvp on kernel='plain'")


# --- edges: an empty batch, parameters the compute dtype cannot hold, checks under vmap ----


@pytest.mark.parametrize("kernel", KERNELS)
def test_empty_batch_on_every_kernel(kernel):
    """(0, 1, H, W) gives an empty AO, and empty gradients, without calling into a kernel."""
    z = torch.ones((0, 1, H, W), dtype=torch.float64, requires_grad=True)
    n = torch.ones((0, 3, H, W), dtype=torch.float64)
    r = torch.tensor(0.07, dtype=torch.float64, requires_grad=True)
    ao = hdt.hdao(z, r, normals=n, quality=1, temperature=0.2, kernel=kernel)
    assert ao.shape == (0, 1, H, W)
    gz, gr = torch.autograd.grad(ao.sum(), (z, r), allow_unused=True, materialize_grads=True)
    assert gz.shape == z.shape and float(gr) == 0.0


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("name,value,tensor", [
    ("intensity", 1e39, False), ("intensity", 1e39, True), ("reject_radius", 1e-50, False),
    ("reject_radius", 1e-50, True), ("temperature", 1e-50, False),
], ids=["intensity-float", "intensity-tensor", "reject-float", "reject-tensor", "temperature"])
def test_a_parameter_float32_cannot_hold_is_a_parameter_error(kernel, name, value, tensor):
    """Checked as the kernel computes with it: float32 depth overflows 1e39 to inf and flushes
    1e-50 to 0 (float64 holds both)."""
    from hdao_diff._errors import ParameterError

    z = torch.full((1, 1, H, W), 2.0)
    kw = {"temperature": 0.2, name: torch.tensor(value, dtype=torch.float64) if tensor else value}
    with pytest.raises(ParameterError, match=f"{name}: .*float32"):
        hdt.hdao(z, quality=1, kernel=kernel, **kw)
    assert torch.isfinite(hdt.hdao(z.double(), quality=1, kernel=kernel, **kw)).all()


def test_value_checks_run_eagerly_and_are_skipped_under_vmap():
    """NaN depth: a NonFiniteError in eager; under vmap the checks are skipped (documented), as
    under torch.compile, and the kernel's finite mask takes the NaN texel for sky."""
    from hdao_diff._errors import NonFiniteError

    (z, p), _ = _scene("none")
    bad, sky = z.clone(), z.clone()
    bad[..., 3, 4], sky[..., 3, 4] = float("nan"), float("inf")
    ps = p[None].repeat(2, 1)
    for kernel in KERNELS:
        f = func.vmap(_op(kernel, None), in_dims=(None, 0))
        with pytest.raises(NonFiniteError, match="z:"):
            _op(kernel, None)(bad, p)
        assert torch.equal(f(bad, ps), f(sky, ps)), kernel


@pytest.mark.parametrize("kernel", KERNELS)
def test_vmap_over_a_batch_with_masks_and_normals(kernel):
    """vmap over V items of a (2, C, H, W) batch, the mask and the normals vmapped too and the
    parameters per item: the vmapped dim joins the kernel's batch."""
    gen = torch.Generator().manual_seed(5)
    zs, ns, ms = [], [], []
    for s in range(V * 2):
        (z, n, _), m = _scene("normals", seed=s)[0], torch.tensor(scenes.random_mask(H, W,
                                                                                    seed=s))
        zs.append(z[0])
        ns.append(n[0])
        ms.append(m[None])
    z = torch.stack(zs).reshape(V, 2, 1, H, W)
    n = torch.stack(ns).reshape(V, 2, 3, H, W)
    m = torch.stack(ms).reshape(V, 2, 1, H, W)
    p = torch.tensor(PARAMS, dtype=torch.float64) * (1 + 0.1 * torch.rand((V, 5), generator=gen,
                                                                          dtype=torch.float64))

    def f(kernel):
        return lambda z, n, m, p: _op(kernel, m)(z, n, p)

    got = func.vmap(f(kernel))(z, n, m, p)
    want = torch.stack([f("plain")(*x) for x in zip(z, n, m, p, strict=True)])
    _close(got, want, f"vmap over a batch on kernel={kernel!r}")
    w = _weight(z.shape[1:])
    got = func.vmap(func.grad(lambda *x: (f(kernel)(*x) * w).sum(), argnums=(0, 1, 3)))(
        z, n, m, p)
    rows = []
    for x in zip(z, n, m, p, strict=True):
        leaves = _leaves((x[0], x[1], x[3]))
        rows.append(torch.autograd.grad((f("plain")(leaves[0], leaves[1], x[2], leaves[2])
                                         * w).sum(), leaves))
    _close(got, [torch.stack(c) for c in zip(*rows, strict=True)],
           f"vmap(grad) over a batch on kernel={kernel!r}")
