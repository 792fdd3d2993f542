"""The native kernel's framework bindings and the kernel choice.

torch: the custom ops (opcheck, gradcheck, torch.compile(fullgraph=True) with the op opaque in
the graph, forward mode in eager, the create_graph fallback) against the plain loop under
autograd. JAX: the primitives (jit, grad, jvp, linearize, jacfwd, vmap over any operands,
second order through the compiled path) against the compiled path and per-item results.
Choice: kernel=, HDAO_KERNEL, kernel_info, and the errors when native cannot run.
float64, small images with sky, every optional input, hard and soft.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

try:
    from tests.helpers import scenes
    from tests.helpers.compare import assert_bindings_close as _close
    from tests.helpers.plain import PARAMS, grad_scene
except ImportError:  # tests/ is not a package: pytest put tests/ itself on sys.path
    from helpers import scenes
    from helpers.compare import assert_bindings_close as _close
    from helpers.plain import PARAMS, grad_scene

import hdao_diff
from hdao_diff import _dispatch

# torch's own JVP decompositions and inductor still call the deprecated torch.jit.script.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script:DeprecationWarning")

_ERROR_IF = "_error.<locals>."  # eqx.error_if's callbacks: the front-end's input checks
H, W = 11, 13

# (name, quality, kernel_scale, normals?, mask?, temperature)
CASES = [
    ("soft", 2, (1.0, 1.0), False, False, 0.2),
    ("soft_normals_mask", 1, (1.5, 0.7), True, True, 0.1),
    ("hard_normals_mask", 2, (1.0, 1.0), True, True, None),
    ("hard", 1, (1.0, 1.0), False, False, None),
]
IDS = [c[0] for c in CASES]


def _scene(seed=4):
    """Depth with sky, normals of all lengths but none zero (n / |n| is not smooth at 0, where
    kernels may differ by rounding), a random mask."""
    z, n, m = grad_scene(H, W, seed)
    zero = (n * n).sum(0) < 1e-6
    n[:, zero] = np.array([0.1, 0.2, -0.9])[:, None]
    return z, n, m


@pytest.fixture(scope="module")
def native():
    """The library; its absence fails these tests (the install always builds it)."""
    return _dispatch.native_library(required=True)


# --------------------------------------------------------------------------------------------
# torch


@pytest.fixture(scope="module")
def torch(native):
    return pytest.importorskip("torch")


def _torch_inputs(torch, normals, mask, batch=1):
    zs, ns, ms = zip(*(_scene(seed=4 + i) for i in range(batch)), strict=True)
    zt = torch.tensor(np.stack(zs))[:, None].requires_grad_()
    nt = torch.tensor(np.stack(ns)).requires_grad_() if normals else None
    mt = torch.tensor(np.stack(ms))[:, None] if mask else None
    ps = [torch.tensor(v, dtype=torch.float64, requires_grad=True)
          for v in PARAMS[: 5 if normals else 3]]
    return zt, nt, mt, ps


def _torch_call(q, ks, t, zt, nt, mt, ps, kernel):
    import hdao_diff.torch as hdt

    kw = {} if nt is None else {"normal_scale": ps[3], "accept_angle": ps[4]}
    return hdt.hdao(zt, *ps[:3], quality=q, kernel_scale=ks, normals=nt, mask=mt,
                    temperature=t, kernel=kernel, **kw)


@pytest.mark.parametrize("name,q,ks,normals,mask,t", CASES, ids=IDS)
def test_torch_native_equals_plain(torch, name, q, ks, normals, mask, t):
    """Values and reverse-mode gradients of every input, batch of 2."""
    out = {}
    for kernel in ("native", "plain"):
        zt, nt, mt, ps = _torch_inputs(torch, normals, mask, batch=2)
        leaves = [zt, *([nt] if nt is not None else []), *ps]
        ao = _torch_call(q, ks, t, zt, nt, mt, ps, kernel)
        weight = torch.linspace(0.5, 1.5, ao.numel(), dtype=ao.dtype).reshape(ao.shape)
        grads = torch.autograd.grad((ao * weight).sum(), leaves, allow_unused=True,
                                    materialize_grads=True)
        out[kernel] = (ao.detach(), [g.detach() for g in grads])
    (a_n, g_n), (a_p, g_p) = out["native"], out["plain"]
    assert (a_p < 1).sum() >= 10
    _close(a_n, a_p, f"{name}: values")
    for i, (x, y) in enumerate(zip(g_n, g_p, strict=True)):
        _close(x, y, f"{name}: gradient of input {i}")
    assert max(float(g.abs().max()) for g in g_p) > 0  # not vacuous (intensity even when hard)


@pytest.mark.parametrize("name,q,ks,normals,mask,t", CASES[:3], ids=IDS[:3])
def test_torch_forward_mode(torch, name, q, ks, normals, mask, t):
    """torch.func.jvp and forward_ad through the JVP kernel equal the plain loop's."""
    import torch.autograd.forward_ad as fwad

    zt, nt, mt, ps = _torch_inputs(torch, normals, mask)
    primals = [x.detach() for x in (zt, *([nt] if nt is not None else []), *ps)]
    gen = torch.Generator().manual_seed(1)
    tangents = [torch.randn(x.shape, generator=gen, dtype=x.dtype) for x in primals]
    tangents[0] = torch.where(torch.isfinite(primals[0]), tangents[0], 0.0)

    def fn(kernel):
        def g(*xs):
            zz, rest = xs[0], list(xs[1:])
            nn = rest.pop(0) if nt is not None else None
            return _torch_call(q, ks, t, zz, nn, mt, rest, kernel)

        return g

    (v_n, t_n), (v_p, t_p) = (torch.func.jvp(fn(k), tuple(primals), tuple(tangents))
                              for k in ("native", "plain"))
    _close(v_n, v_p, f"{name}: values")
    assert t_p.abs().max() > 0
    _close(t_n, t_p, f"{name}: tangents")
    with fwad.dual_level():
        duals = [fwad.make_dual(x, tx) for x, tx in zip(primals, tangents, strict=True)]
        t_d = fwad.unpack_dual(fn("native")(*duals)).tangent
    _close(t_d, t_p, f"{name}: forward_ad tangents")


def test_torch_gradcheck_and_gradgradcheck(torch):
    """The VJP op (gradcheck) and the create_graph fallback to the plain loop (gradgradcheck)."""
    ps = _torch_inputs(torch, True, True)[3]
    zt = torch.tensor(scenes.random_field(6, 7, seed=1))[None, None].requires_grad_()
    nt = torch.tensor(scenes.flat_and_rough_normals(6, 7, seed=3))[None]
    nt[:, :, 3, 5] = torch.tensor([0.1, 0.2, -0.9], dtype=torch.float64)  # no zero normal
    nt.requires_grad_()

    def f(z, n, *p):
        return _torch_call(1, (1.0, 1.0), 0.5, z, n, None, list(p), "native")

    torch.manual_seed(0)
    args = (zt, nt, *ps)
    assert torch.autograd.gradcheck(f, args, fast_mode=True, atol=1e-6, rtol=1e-5)
    assert torch.autograd.gradgradcheck(f, args, fast_mode=True, atol=1e-6, rtol=5e-5)


def test_torch_opcheck(torch):
    from hdao_diff._pattern import recipe
    from hdao_diff.torch import _native

    z, n, m = _scene()
    zt, nt, mt = torch.tensor(z)[None], torch.tensor(n)[None], torch.tensor(m)[None]
    params = torch.tensor([*PARAMS, 0.2], dtype=torch.float64, requires_grad=True)
    rec = _native._recipe(recipe(1, (1.0, 1.0)))
    torch.library.opcheck(_native.hdao_op, (zt.requires_grad_(), nt, mt, params, *rec, True))
    g = torch.ones_like(zt)
    res = _native.hdao_op(zt.detach(), nt, mt, params.detach(), *rec, True)[1]
    torch.library.opcheck(_native.vjp_op, (g, zt.detach(), nt, mt, params.detach(), *rec, True,
                                           res, True, True, True))
    torch.library.opcheck(_native.jvp_op, (zt.detach(), nt, mt, params.detach(), *rec, True,
                                           torch.ones_like(zt), None, None))


def test_torch_compile_fullgraph_runs_the_opaque_op(torch):
    """torch.compile(fullgraph=True) of the module (kernel auto on CPU): one opaque op in the
    graph, the same values and gradients as eager."""
    import hdao_diff.torch as hdt

    graphs = []

    def backend(gm, example_inputs):
        graphs.append(str(gm.graph))
        return gm

    module = hdt.HDAO(quality=1, temperature=0.3).double()
    zt = torch.tensor(_scene()[0])[None, None]
    compiled = torch.compile(module, fullgraph=True, backend=backend)
    out = compiled(zt)
    (g_c,) = torch.autograd.grad(out.sum(), module.u_reject_radius)
    ref = module(zt)
    (g_e,) = torch.autograd.grad(ref.sum(), module.u_reject_radius)
    assert len(graphs) == 1 and "hdao_diff.hdao" in graphs[0], graphs
    _close(out.detach(), ref.detach(), "compiled values")
    _close(g_c, g_e, "compiled gradient")
    assert float(g_e.abs()) > 0


def test_torch_module_and_choices(torch, monkeypatch):
    """The module follows HDAO_KERNEL; kernel= overrides it; every choice gives the same AO."""
    import hdao_diff.torch as hdt

    zt = torch.tensor(_scene()[0])[None, None]
    outs = {}
    for kernel in ("native", "compiled", "plain"):
        monkeypatch.setenv("HDAO_KERNEL", kernel)
        outs[kernel] = hdt.HDAO(quality=2, temperature=0.2).double()(zt).detach()
    _close(outs["native"], outs["plain"], "module native vs plain")
    _close(outs["compiled"], outs["plain"], "module compiled vs plain")
    monkeypatch.setenv("HDAO_KERNEL", "bogus")
    with pytest.raises(hdao_diff.ParameterError, match="HDAO_KERNEL"):
        hdt.hdao(zt, temperature=0.2)
    # the argument wins over the environment
    _close(hdt.hdao(zt, quality=2, temperature=0.2, kernel="native"),
           hdt.hdao(zt, quality=2, temperature=0.2, kernel="plain"), "kernel=")
    with pytest.raises(hdao_diff.ParameterError, match="kernel"):
        hdt.hdao(zt, kernel="fast")


# --------------------------------------------------------------------------------------------
# JAX


@pytest.fixture(scope="module")
def jax(native):
    jax = pytest.importorskip("jax")
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield jax
    jax.config.update("jax_enable_x64", previous)


def _only_checks(jaxpr: str) -> bool:
    """No Python callback in a jaxpr but the front-end's input checks."""
    return all(f.startswith(_ERROR_IF)
               for f in re.findall(r"callback_func=<function ([\w.<>]+)", jaxpr))


def _jax_fn(q, ks, normals, mask, t, kernel):
    """f(z, params (5,) or (3,), normals): the JAX hdao of one image."""
    import hdao_diff.jax as hdj

    m = _scene()[2] if mask else None

    def f(z, p, n):
        kw = {"normal_scale": p[3], "accept_angle": p[4]} if normals else {}
        return hdj.hdao(z, p[0], p[1], p[2], quality=q, kernel_scale=ks,
                        normals=n if normals else None, mask=m, temperature=t, kernel=kernel,
                        **kw)

    return f


def _jax_inputs(jax, normals):
    import jax.numpy as jnp

    z, n, _ = _scene()
    return jnp.asarray(z), jnp.asarray(PARAMS[: 5 if normals else 3]), jnp.asarray(n)


@pytest.mark.parametrize("name,q,ks,normals,mask,t", CASES, ids=IDS)
def test_jax_native_equals_compiled(jax, name, q, ks, normals, mask, t):
    """Values, jax.grad w.r.t. depth, parameters and normals, and jacfwd over the parameters."""
    import jax.numpy as jnp

    z, p, n = _jax_inputs(jax, normals)
    out = {}
    for kernel in ("native", "compiled"):
        f = _jax_fn(q, ks, normals, mask, t, kernel)
        weight = jnp.linspace(0.5, 1.5, z.size).reshape(z.shape)
        grads = jax.jit(jax.grad(lambda z, p, n, f=f, w=weight: (f(z, p, n) * w).sum(),
                                 argnums=(0, 1, 2)))(z, p, n)
        jac = jax.jit(jax.jacfwd(f, argnums=1))(z, p, n)
        out[kernel] = (jax.jit(f)(z, p, n), *grads, jac)
    assert (out["compiled"][0] < 1).sum() >= 10
    for what, a, b in zip(("values", "d/dz", "d/dparams", "d/dnormals", "jacfwd"),
                          out["native"], out["compiled"], strict=True):
        _close(a, b, f"{name}: {what}")


def test_jax_check_grads(jax):
    from jax.test_util import check_grads

    z, p, n = _jax_inputs(jax, True)
    f = _jax_fn(1, (1.5, 0.7), True, True, 0.5, "native")
    fin = np.isfinite(np.asarray(z))
    zf = jax.numpy.where(fin, z, 2.0)  # finite differences need finite depth
    check_grads(f, (zf, p, n), order=1, modes=("fwd", "rev"), eps=1e-6)


def test_jax_transformations_equal_per_item(jax):
    """jvp/linearize, vmap of parameters over a shared depth (values, grads, jacfwd), vmap of
    depth, nested vmap: each equals the per-item result; jacfwd and grad are one native call."""
    import jax.numpy as jnp

    z, p, n = _jax_inputs(jax, False)
    f = _jax_fn(2, (1.0, 1.0), False, True, 0.2, "native")
    ps = jnp.stack([p, p * jnp.asarray([1.2, 0.5, 0.8])])
    zs = jnp.stack([z, z * 1.1])
    loss = jax.grad(lambda z, p: f(z, p, n).sum(), argnums=(0, 1))
    checks = {
        "vmap params": (jax.vmap(lambda q: f(z, q, n))(ps), [f(z, q, n) for q in ps]),
        "vmap depth": (jax.vmap(lambda y: f(y, p, n))(zs), [f(y, p, n) for y in zs]),
        "vmap grad params": (jax.vmap(lambda q: loss(z, q)[1])(ps), [loss(z, q)[1] for q in ps]),
        "vmap grad depth": (jax.vmap(lambda q: loss(z, q)[0])(ps), [loss(z, q)[0] for q in ps]),
        "vmap jacfwd": (jax.vmap(jax.jacfwd(lambda q: f(z, q, n)))(ps),
                        [jax.jacfwd(lambda q: f(z, q, n))(q) for q in ps]),
        "nested vmap": (jax.vmap(jax.vmap(lambda y, q: f(y, q, n), (None, 0)), (0, None))(zs, ps),
                        [jnp.stack([f(y, q, n) for q in ps]) for y in zs]),
    }
    for what, (got, want) in checks.items():
        _close(got, jnp.stack(want), what)
    # shared depth, batched parameters: the depth gradient of the sum sums the items'
    g = jax.grad(lambda y: jax.vmap(lambda q: f(y, q, n))(ps).sum())(z)
    _close(g, sum(loss(z, q)[0] for q in ps), "grad of a vmap over a shared depth")
    # linearize and its transpose (what optimistix's least squares use) against jvp / vjp
    t = jnp.asarray([0.3, -0.2, 0.5])
    y, lin = jax.linearize(lambda q: f(z, q, n), p)
    _close(lin(t), jax.jvp(lambda q: f(z, q, n), (p,), (t,))[1], "linearize")
    ct = jnp.cos(z.size * jnp.arange(z.size).reshape(z.shape))
    (tr,) = jax.linear_transpose(lin, p)(ct)
    _close(tr, jax.vjp(lambda q: f(z, q, n), p)[1](ct)[0], "transpose")
    # no Python callback but the front-end's input checks (eqx.error_if); jacfwd over 3
    # parameters is one JVP call with K = 3
    jaxpr = str(jax.make_jaxpr(jax.jacfwd(lambda q: f(z, q, n)))(p))
    assert _only_checks(jaxpr)
    assert jaxpr.count("hdao_native_jvp[") == 1 and "f64[3,11,13] = hdao_native_jvp" in jaxpr
    hlo = jax.jit(jax.jacfwd(lambda q: f(z, q, n))).lower(p).as_text()
    assert hlo.count("custom_call @hdao_") == hlo.count("custom_call @hdao_jvp_f64(") == 1
    jaxpr = str(jax.make_jaxpr(loss)(z, p))
    assert _only_checks(jaxpr)
    assert jaxpr.count("hdao_native_vjp[") == 1


def test_jax_traced_temperature(jax):
    """A traced temperature reuses one compiled function; its derivative is a clear error."""
    import hdao_diff.jax as hdj

    z = jax.numpy.asarray(_scene()[0])
    f = jax.jit(lambda t: hdj.hdao(z, quality=1, temperature=t, kernel="native"))
    for t in (0.1, 0.2, 0.3):
        _close(f(t), hdj.hdao(z, quality=1, temperature=t, kernel="compiled"), f"T={t}")
    assert f._cache_size() == 1
    with pytest.raises(hdao_diff.HDAOError, match="temperature"):
        jax.grad(lambda t: hdj.hdao(z, quality=1, temperature=t, kernel="native").sum())(0.2)


def test_jax_rejected_parameters_give_nan_per_item(jax):
    """Below the front-end's checks, parameters the kernel rejects (here reject = 0, what a
    solver's all-zero placeholder state holds) give NaN for that item only, not an error."""
    import jax.numpy as jnp

    import hdao_diff.jax as hdj
    from hdao_diff.jax import _native
    from hdao_diff.pattern import recipe

    z = jnp.asarray(_scene()[0])
    rec = recipe(1, (1.0, 1.0))
    f = jax.jit(jax.vmap(lambda r: _native.hdao(z, rec, r, 0.003, 2.0, temperature=0.2)))
    out = np.asarray(f(jnp.asarray([0.07, 0.0])))
    assert np.isnan(out[1]).all()
    _close(out[0], hdj.hdao(z, 0.07, 0.003, 2.0, quality=1, kernel_scale=(1.0, 1.0),
                            temperature=0.2, kernel="compiled"), "the valid item")


@pytest.mark.slow  # second order under XLA: long compiles
def test_jax_second_order_runs_the_compiled_path(jax):
    """Hessians (reverse over forward and forward over reverse) equal the compiled path's."""
    z, p, n = _jax_inputs(jax, True)
    out = {}
    for kernel in ("native", "compiled"):
        f = _jax_fn(1, (1.0, 1.0), True, False, 0.5, kernel)

        def loss(q, f=f):
            return (f(z, q, n) ** 2).sum()

        out[kernel] = (jax.hessian(loss)(p), jax.jacrev(jax.jacfwd(loss))(p))
    for a, b in zip(out["native"], out["compiled"], strict=True):
        _close(a, b, "hessian")
    assert float(abs(out["compiled"][0]).max()) > 0


# --------------------------------------------------------------------------------------------
# the choice


def test_kernel_info_and_errors(native, monkeypatch):
    monkeypatch.delenv("HDAO_KERNEL", raising=False)
    info = hdao_diff.kernel_info()
    assert info["requested"] == "auto" and info["cpu"] == "native" and info["cuda"] == "compiled"
    assert info["native"]["loaded"] and info["native"]["isa"] in ("avx512", "avx2", "baseline")
    assert info["native"]["threads"] >= 1
    monkeypatch.setenv("HDAO_KERNEL", "plain")
    assert hdao_diff.kernel_info()["cpu"] == "plain"
    assert hdao_diff.kernel_info("compiled")["source"] == "the kernel= argument"
    with pytest.raises(hdao_diff.KernelUnavailableError, match="CPU only"):
        _dispatch.choose("native", "cuda")
    assert "error" in hdao_diff.kernel_info("native")["cuda"]
    monkeypatch.setenv("HDAO_KERNEL", "gpu")
    with pytest.raises(hdao_diff.ParameterError, match="HDAO_KERNEL"):
        hdao_diff.kernel_info()


_ABSENT = """
import json, sys
sys.modules["hdao_diff._native._lib"] = None  # as if the extension had not been built
import hdao_diff
info = hdao_diff.kernel_info()
try:
    hdao_diff._dispatch.choose("native", "cpu")
    err = None
except hdao_diff.KernelUnavailableError as exc:
    err = str(exc)
print(json.dumps({"info": info, "err": err, "frameworks": [m for m in ("torch", "jax")
                                                           if m in sys.modules]}))
"""


def test_without_the_library_auto_runs_compiled():
    """The extension absent: kernel_info says why, auto is compiled, native is a clear error;
    importing hdao_diff imports no framework."""
    env = {k: v for k, v in os.environ.items() if k != "HDAO_KERNEL"}
    res = subprocess.run([sys.executable, "-c", _ABSENT], capture_output=True, text=True,
                         check=True, env=env)
    out = json.loads(res.stdout)
    assert out["frameworks"] == []
    assert out["info"]["cpu"] == "compiled" and not out["info"]["native"]["loaded"]
    assert "did not load" in out["info"]["why"]
    assert out["err"] and "not available" in out["err"]


def test_jax_vmapped_least_squares(jax):
    """A vmapped Levenberg-Marquardt solve (its accept/reject step selects between two copies of
    the linearised function, which batches the recipe operands) equals the starts solved one
    by one, and the compiled kernel's solve."""
    import jax.numpy as jnp
    import optimistix as optx

    import hdao_diff.jax as hdj

    z = 1.0 + jax.random.uniform(jax.random.key(1), (24, 24), dtype=jnp.float64)
    target = hdj.hdao(z, 0.3, 0.01, 1.5, kernel_scale=(1.0, 1.0), temperature=0.5)

    def solve(y0, kernel):
        def res(y, _):
            ao = hdj.hdao(z, jnp.exp(y[0]), jnp.exp(y[1]), jnp.exp(y[2]),
                          kernel_scale=(1.0, 1.0), temperature=0.5, kernel=kernel)
            return (ao - target).ravel()

        sol = optx.least_squares(res, optx.LevenbergMarquardt(rtol=1e-8, atol=1e-8), y0,
                                 max_steps=12, throw=False)
        return sol.value

    y0 = jnp.log(jnp.asarray([[0.2, 0.02, 1.0], [0.5, 0.005, 2.0]]))
    got = jax.jit(jax.vmap(lambda y: solve(y, "native")))(y0)
    _close(got, jnp.stack([jax.jit(lambda y: solve(y, "native"))(y) for y in y0]), "per start")
    _close(got, jax.jit(jax.vmap(lambda y: solve(y, "compiled")))(y0), "compiled kernel")
