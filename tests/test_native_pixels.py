"""The native kernel at a subset of output pixels (`pixels=`), against its whole image.

At every pixel of the subset the forward (hard and soft, reflected and direct), its residual
and the JVP have the bits of the whole image's there, and the VJP of a cotangent given at the
subset has the bits of the whole image's VJP with the cotangent zero elsewhere: at 1, 2 and 3
threads, float32 and float64, with and without normals and mask, on subsets of short runs,
single pixels, image borders and runs that wrap from one row to the next. Bad indices are typed
errors, from the NumPy binding and from the C entry points (by status value); an empty subset
gives empty outputs and zero gradients.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from hdao_diff import _native as nat
from hdao_diff._errors import DTypeError, ParameterError, ShapeError
from hdao_diff._pattern import recipe
from tests.test_native_identity import EFFECTS, SCENES

THREADS = (1, 2, 3)
DTYPES = (np.float64, np.float32)
K = 5  # more tangents than one chunk of spatial tangents


@pytest.fixture(scope="module", autouse=True)
def _library():
    assert nat.available(), nat.unavailable_reason()


def subset(h: int, w: int, seed: int) -> np.ndarray:
    """Sorted unique flat indices: short runs at random places, single pixels, the four corners,
    whole border rows and columns' ends, and a run that wraps from one row into the next."""
    rng = np.random.default_rng(seed)
    n = h * w
    starts = rng.choice(n, size=max(n // 40, 1), replace=False)
    runs = [np.arange(s, min(s + int(rng.integers(1, 17)), n)) for s in starts]
    single = rng.choice(n, size=max(n // 30, 1), replace=False)
    border = [0, w - 1, n - w, n - 1, *range(w), *range(n - w, n), 2 * w - 2, 2 * w - 1, 2 * w,
              2 * w + 1]
    p = np.unique(np.concatenate([*runs, single, np.asarray(border) % n]))
    return p.astype(np.int64)


def _case(scene, normals: bool, mask: bool, dt, n_threads: int, seed: int = 7):
    """(cfg, z, params, normals, mask, tangents (t_z, t_n, t_p), cotangent g, pixels) of a
    two-item batch: the second item flipped, with other parameters."""
    _, q, ks, (h, w), t, params = scene
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    z = 2.0 + 0.5 * np.sin(xx / 4.0) * np.cos(yy / 6.0) + 0.04 * rng.standard_normal((h, w))
    z[rng.random((h, w)) < 0.07] = np.inf
    n = rng.standard_normal((3, h, w))
    n[2] = -np.abs(n[2]) - 0.5
    m = rng.random((h, w)) < 0.8
    zb = np.stack([z, z[::-1]]).astype(dt)
    nb = np.stack([n, n[:, ::-1]]).astype(dt) if normals else None
    mb = np.stack([m, m[::-1]]) if mask else None
    p1 = list(params)
    p1[0] *= 1.2
    p = np.stack([nat.params_vector(*params, t, dtype=dt),
                  nat.params_vector(*p1, None if t is None else 1.5 * t, dtype=dt)])
    tz = np.where(np.isfinite(zb[:, None]), rng.standard_normal((2, K, h, w)), 0.0).astype(dt)
    tn = rng.standard_normal((2, K, 3, h, w)).astype(dt) if normals else None
    tp = rng.standard_normal((2, K, nat.NPARAM)).astype(dt)
    tp[..., 5] = 0.0
    g = rng.standard_normal((2, h, w)).astype(dt)
    cfg = nat.config(recipe(q, ks), h, w, normals=normals, mask=mask, soft=t is not None,
                     n_threads=n_threads)
    return cfg, zb, p, nb, mb, (tz, tn, tp), g, subset(h, w, seed)


def _at(a: np.ndarray, px: np.ndarray) -> np.ndarray:
    """A whole image's per-pixel array (..., H, W) at flat indices: (..., N)."""
    return a.reshape(*a.shape[:-2], -1)[..., px]


def _equal(got, want, what: str) -> None:
    assert got.dtype == want.dtype and got.shape == want.shape, what
    assert np.array_equal(got, want), f"{what}: {np.sum(got != want)} values differ"


CASES = [(s, ne, me) for s in SCENES for ne, me in EFFECTS]
IDS = [f"{s[0]}-n{int(ne)}m{int(me)}" for s, ne, me in CASES]


@pytest.mark.parametrize("n_threads", THREADS)
@pytest.mark.parametrize(("scene", "normals", "mask"), CASES, ids=IDS)
def test_subset_is_the_whole_image_there(scene, normals, mask, n_threads):
    for dt in DTYPES:
        cfg, z, p, n, m, (tz, tn, tp), g, px = _case(scene, normals, mask, dt, n_threads)
        what = f"{np.dtype(dt).name}, {px.size} of {z[0].size} pixels"
        ao, res = nat.forward(cfg, z, p, n, m, residual=True)
        ao_s, res_s = nat.forward(cfg, z, p, n, m, residual=True, pixels=px)
        _equal(ao_s, _at(ao, px), f"forward, {what}")
        _equal(res_s, _at(res, px), f"residual, {what}")
        _equal(nat.forward(cfg, z, p, n, m, pixels=px), ao_s, f"forward without residual, {what}")

        for tangents in ((tz, tn, tp), (None, None, tp)):
            full = nat.jvp(cfg, z, p, *tangents, n, m)
            sub = nat.jvp(cfg, z, p, *tangents, n, m, pixels=px)
            _equal(sub[0], _at(full[0], px), f"jvp's ao, {what}")
            _equal(sub[1], _at(full[1], px), f"jvp's t_ao, {what}")

        g_s = _at(g, px)
        g_full = np.zeros_like(g)
        g_full.reshape(2, -1)[:, px] = g_s
        want = nat.vjp(cfg, z, p, g_full, n, m)
        for got in (nat.vjp(cfg, z, p, g_s, n, m, pixels=px),
                    nat.vjp(cfg, z, p, g_s, n, m, res=res_s, pixels=px)):
            for name, a, b in zip(("g_z", "g_normals", "g_params"), got, want, strict=True):
                if b is None:
                    assert a is None, name
                else:
                    _equal(a, b, f"vjp's {name}, {what}")


def test_vjp_subset_bits_do_not_depend_on_threads():
    # the scatter's order is fixed by the tiles, not by which thread runs them
    scene = SCENES[1]
    outs = []
    for n_threads in THREADS:
        cfg, z, p, n, m, _, g, px = _case(scene, True, True, np.float32, n_threads, seed=3)
        outs.append(nat.vjp(cfg, z, p, _at(g, px), n, m, pixels=px))
    for other in outs[1:]:
        for a, b in zip(outs[0], other, strict=True):
            _equal(a, b, "vjp at 1 thread vs more")


@pytest.mark.parametrize("dt", DTYPES)
def test_empty_subset(dt):
    cfg, z, p, n, m, (tz, tn, tp), g, _ = _case(SCENES[1], True, True, dt, 2)
    none = np.zeros(0, dtype=np.int64)
    ao, res = nat.forward(cfg, z, p, n, m, residual=True, pixels=none)
    assert ao.shape == (2, 0) and res.shape == (2, 2, 0)
    _, t_ao = nat.jvp(cfg, z, p, tz, tn, tp, n, m, pixels=none)
    assert t_ao.shape == (2, K, 0)
    gz, gn, gp = nat.vjp(cfg, z, p, np.zeros((2, 0), dtype=dt), n, m, pixels=none)
    want = nat.vjp(cfg, z, p, np.zeros_like(g), n, m)
    for a, b in zip((gz, gn, gp), want, strict=True):
        _equal(a, b, "vjp of an empty subset")
        assert not np.any(a)


def test_every_pixel_as_a_subset():
    cfg, z, p, n, m, _, _, _ = _case(SCENES[0], True, False, np.float64, 2)
    every = np.arange(z[0].size, dtype=np.int64)
    _equal(nat.forward(cfg, z, p, n, m, pixels=every), nat.forward(cfg, z, p, n, m).reshape(2, -1),
           "every pixel")


@pytest.mark.parametrize(("pixels", "error", "says"), [
    (np.array([3, -1]), ParameterError, "in [0,"),
    (np.array([0, 37 * 29]), ParameterError, "in [0,"),
    (np.array([5, 4]), ParameterError, "sorted"),
    (np.array([4, 4]), ParameterError, "unique"),
    (np.array([[1, 2]]), ShapeError, "1-D"),
    (np.array([1.0, 2.0]), DTypeError, "integer"),
])
def test_bad_pixels_are_typed_errors(pixels, error, says):
    cfg, z, p, *_ = _case(SCENES[0], False, False, np.float64, 1)
    for call in (lambda: nat.forward(cfg, z, p, pixels=pixels),
                 lambda: nat.jvp(cfg, z, p, t_params=np.zeros((2, 1, nat.NPARAM)), pixels=pixels),
                 lambda: nat.vjp(cfg, z, p, np.zeros((2, pixels.size)), pixels=pixels)):
        with pytest.raises(error, match="pixels") as e:
            call()
        assert says in str(e.value)


@pytest.mark.parametrize(("pixels", "says"), [
    ([2, 1], "strictly increasing"),
    ([0, 37 * 29], "in [0, 1073)"),
    ([-4], "got -4 at position 0"),
])
def test_the_c_entry_points_check_pixels(pixels, says):
    # past the binding's checks: the kernel's own, by status value
    cfg, z, p, *_ = _case(SCENES[0], False, False, np.float64, 1)
    lib = nat.load()
    px = np.asarray(pixels, dtype=np.int64)
    struct = nat.Config.from_buffer_copy(cfg.struct)
    struct.has_pixels, struct.n_pixels, struct.pixels = 1, px.size, px.ctypes.data
    ao = np.empty((2, px.size))
    z = np.ascontiguousarray(z)
    strides = nat.Strides(z[0].size, 0, 0, nat.NPARAM)
    rc = lib.hdao_forward_f64(ctypes.byref(struct), 2, strides, z.ctypes.data, None, None,
                              p.ctypes.data, ao.ctypes.data)
    assert rc == nat.Status.ARGUMENT
    with pytest.raises(ParameterError, match="pixels") as e:
        nat.check(lib, rc)
    assert says in str(e.value)


# --- through the frameworks: hdao(kernel="native", pixels=) runs the subset kernel -----------
# Against the native whole image then the selection, whose VJP is the whole image's with the
# cotangent zero elsewhere: the same bits, under every transform.

_FW = dict(quality=4, kernel_scale=(1.0, 1.0), temperature=0.15, kernel="native")


def _fw_inputs(b=2):
    _, _, ks, (h, w), _, params = SCENES[1]
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:h, 0:w]
    z = 2.0 + 0.5 * np.sin(xx / 4.0) * np.cos(yy / 6.0) + 0.04 * rng.standard_normal((b, h, w))
    z[:, 3:6, 4:9] = np.inf
    return z, np.asarray(params[:3]), subset(h, w, 5)


@pytest.mark.filterwarnings("ignore:`torch.jit.script:DeprecationWarning")
def test_torch_native_subset_under_autograd_and_func():
    torch = pytest.importorskip("torch")
    import hdao_diff.torch as hdt

    z, par, px = _fw_inputs()
    zt, pt, pxt = torch.tensor(z[:, None]), torch.tensor(par), torch.tensor(px)

    def sub(zz, p):
        return hdt.hdao(zz, p[0], p[1], p[2], pixels=pxt, **_FW)

    def full(zz, p):
        return hdt.hdao(zz, p[0], p[1], p[2], **_FW).flatten(-2)[:, 0][:, pxt]

    assert torch.equal(sub(zt, pt), full(zt, pt))
    g = torch.linspace(-1.0, 1.0, 2 * px.size, dtype=torch.float64).reshape(2, -1)
    for a, b in zip(torch.func.vjp(sub, zt, pt)[1](g), torch.func.vjp(full, zt, pt)[1](g),
                    strict=True):
        assert torch.equal(a, b)
    tz, tp = torch.full_like(zt, 1e-3), torch.tensor([1e-3, 1e-5, 0.1], dtype=torch.float64)
    assert torch.equal(torch.func.jvp(sub, (zt, pt), (tz, tp))[1],
                       torch.func.jvp(full, (zt, pt), (tz, tp))[1])
    one = torch.func.vmap(lambda zi: sub(zi[None], pt)[0])(zt)
    assert torch.equal(one, sub(zt, pt))


def test_jax_native_subset_under_transforms(hdj):
    import jax
    import jax.numpy as jnp

    z, par, px = _fw_inputs()
    zj, pj, pxj = jnp.asarray(z), jnp.asarray(par), jnp.asarray(px)

    def sub(zz, p, idx=pxj):
        return hdj.hdao(zz, p[0], p[1], p[2], pixels=idx, **_FW)

    def full(zz, p, idx=pxj):
        return hdj.hdao(zz, p[0], p[1], p[2], **_FW).reshape(-1)[idx]

    def same(a, b):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            assert np.array_equal(np.asarray(x), np.asarray(y))

    same(jax.jit(sub)(zj[0], pj), full(zj[0], pj))
    same(jax.vmap(sub, (0, None))(zj, pj), jax.vmap(full, (0, None))(zj, pj))
    g = jnp.linspace(-1.0, 1.0, px.size)
    same(jax.vjp(sub, zj[0], pj)[1](g), jax.vjp(full, zj[0], pj)[1](g))
    same(jax.jit(jax.grad(lambda zz, p: jnp.sum(sub(zz, p) ** 2), (0, 1)))(zj[0], pj),
         jax.grad(lambda zz, p: jnp.sum(full(zz, p) ** 2), (0, 1))(zj[0], pj))
    same(jax.jacfwd(sub, 1)(zj[0], pj), jax.jacfwd(full, 1)(zj[0], pj))
    tz = jnp.full_like(zj[0], 1e-3)
    same(jax.jvp(lambda zz: sub(zz, pj), (zj[0],), (tz,)),
         jax.jvp(lambda zz: full(zz, pj), (zj[0],), (tz,)))
    # a subset per item (vmapped indices): one call per item
    other = np.sort(np.random.default_rng(1).choice(z[0].size, px.size, replace=False))
    per_item = jnp.stack([pxj, jnp.asarray(other)])
    same(jax.vmap(sub)(zj, pj[None].repeat(2, 0), per_item),
         jax.vmap(full)(zj, pj[None].repeat(2, 0), per_item))
