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

import numpy as np
import pytest

from tests.helpers import scenes

torch = pytest.importorskip("torch")
func = torch.func

import hdao_diff.torch as hdt  # noqa: E402
from hdao_diff import kernel_info  # noqa: E402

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


def _case(transform, kernel, extras):
    prim, mask = _scene(extras)
    f, ref = _op(kernel, mask), _op("plain", mask)
    w = _weight(f(*prim).shape)
    args = tuple(range(len(prim)))
    if transform == "grad":
        return func.grad(_loss(f, w), argnums=args)(*prim), _ref_grad(_loss(ref, w), prim)[1]
    if transform == "vjp":
        return func.vjp(f, *prim)[1](w), _ref_vjp(ref, prim, w)
    if transform == "jvp":
        t = _tangents(prim)
        return func.jvp(f, prim, t)[1], _ref_jvp(ref, prim, t)
    if transform in ("jacrev", "jacfwd"):
        jac = getattr(func, transform)(f, argnums=args)(*prim)
        return jac, _ref_jacobian(ref, prim)
    if transform == "hessian":
        return (func.hessian(_loss(f, w), argnums=len(prim) - 1)(*prim),
                _ref_hessian_params(_loss(ref, w), prim))
    if transform == "vmap":
        xs = _batched(prim)
        return func.vmap(f)(*xs), torch.stack([ref(*x) for x in zip(*xs, strict=True)])
    if transform == "vmap_grad":
        xs = _batched(prim)
        got = func.vmap(func.grad(_loss(f, w), argnums=args))(*xs)
        rows = [_ref_grad(_loss(ref, w), x)[1] for x in zip(*xs, strict=True)]
        return got, [torch.stack(c) for c in zip(*rows, strict=True)]
    if transform == "vmap_jvp":
        ts = [_tangents(prim, seed=s) for s in range(V)]
        tb = tuple(torch.stack(c) for c in zip(*ts, strict=True))
        got = func.vmap(lambda *t: func.jvp(f, prim, t)[1])(*tb)
        return got, torch.stack([_ref_jvp(ref, prim, t) for t in ts])
    if transform == "grad_grad":
        # the Hessian-vector product of the loss: grad of <grad, v>
        v = _tangents(prim, seed=3)
        inner = func.grad(_loss(f, w), argnums=args)

        def hv(*x):
            return sum((gi * vi).sum() for gi, vi in zip(inner(*x), v, strict=True))

        x, g = _ref_grad(_loss(ref, w), prim, create_graph=True)
        want = torch.autograd.grad(sum((gi * vi).sum() for gi, vi in zip(g, v, strict=True)), x)
        return func.grad(hv, argnums=args)(*prim), want
    raise AssertionError(transform)


TRANSFORMS = ("grad", "vjp", "jvp", "jacrev", "jacfwd", "hessian", "vmap", "vmap_grad",
              "vmap_jvp", "grad_grad")


@pytest.mark.parametrize("extras", EXTRAS)
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("transform", TRANSFORMS)
def test_transform_equals_plain_autodiff(transform, kernel, extras):
    got, want = _case(transform, kernel, extras)
    _close(got, want, f"{transform} on kernel={kernel!r}, {extras}")
