"""`hdao(..., pixels=)`: the AO at a subset of output pixels, in every kernel and both backends.

The subset op equals the whole image's op at those pixels exactly (hard and soft, with normals
and a mask); its VJP and JVP equal plain autodiff of the definition (`kernel="plain"` on the
whole image, then the selection), and the gradient w.r.t. the depth reaches texels outside the
subset (every texel a selected pixel gathers). Bad indices raise typed errors naming `pixels`,
eagerly and, under JAX's jit, at run time.
"""

from __future__ import annotations

import numpy as np
import pytest

from hdao_diff import DTypeError, ParameterError, ShapeError, kernel_info
from tests.helpers import scenes
from tests.helpers.compare import assert_close_scaled

torch = pytest.importorskip("torch")

import hdao_diff.torch as hdt  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script:DeprecationWarning")

H, W = 12, 20
KERNELS = ("plain", "compiled", "native")
PARAMS = (0.07, 0.00312, 2.14, 0.3, 0.9)  # reject, accept, intensity, normal_scale, angle
EXTRAS = ("none", "normals", "mask")


def _need(kernel):
    if kernel == "native" and kernel_info("native")["cpu"] != "native":
        pytest.skip("the native kernel did not load")


def _inputs(seed=3):
    z = scenes.add_sky(scenes.random_field(H, W, seed=seed), "blobs")
    n = scenes.flat_and_rough_normals(H, W, seed=seed)
    m = scenes.random_mask(H, W, seed=seed)
    rng = np.random.default_rng(seed)
    # short runs and singles, edges included: what a row-segment sample looks like
    p = np.unique(np.concatenate([np.arange(5, 13), [0, W - 1, H * W - 1],
                                  rng.choice(H * W, 25, replace=False)])).astype(np.int64)
    return z, n, m, p


def _kw(extras, n, m, to):
    kw = {}
    if extras == "normals":
        kw.update(normals=to(n), normal_scale=PARAMS[3], accept_angle=PARAMS[4])
    if extras == "mask":
        kw["mask"] = to(m)
    return kw


# --- torch ------------------------------------------------------------------------------------


def _torch_op(kernel, extras, temperature, pixels=None, b=1):
    """(f(z, params), z (b, 1, H, W), params): the op with its extras, a batch of b images."""
    z, n, m, _ = _inputs()
    kw = _kw(extras, np.stack([n] * b), np.stack([m[None]] * b), torch.tensor)
    z = np.stack([z[None] * (1.0 + 0.1 * i) for i in range(b)])

    def f(zt, p):
        return hdt.hdao(zt, p[0], p[1], p[2], quality=1, kernel_scale=(1.0, 1.0),
                        temperature=temperature, kernel=kernel, pixels=pixels, **kw)

    return f, torch.tensor(z), torch.tensor(PARAMS[:3], dtype=torch.float64)


@pytest.mark.parametrize("temperature", [None, 0.2], ids=["hard", "soft"])
@pytest.mark.parametrize("extras", EXTRAS)
@pytest.mark.parametrize("kernel", KERNELS)
def test_torch_subset_equals_full(kernel, extras, temperature):
    _need(kernel)
    p = torch.tensor(_inputs()[3])
    f_full, z, par = _torch_op(kernel, extras, temperature, b=2)
    f_sub, _, _ = _torch_op(kernel, extras, temperature, pixels=p, b=2)
    full = f_full(z, par)
    sub = f_sub(z, par)
    assert sub.shape == (2, len(p))
    assert torch.equal(sub, full.flatten(-2)[:, 0][:, p])


@pytest.mark.parametrize("extras", EXTRAS)
@pytest.mark.parametrize("kernel", KERNELS)
def test_torch_vjp_jvp_at_subset(kernel, extras):
    _need(kernel)
    pix = torch.tensor(_inputs()[3])
    f, z, par = _torch_op(kernel, extras, 0.2, pixels=pix)
    ref, _, _ = _torch_op("plain", extras, 0.2)

    def plain(zt, p):  # the definition: the whole image by plain autodiff, then the pixels
        return ref(zt, p).flatten(-2)[:, 0][:, pix]

    g = torch.linspace(0.5, 1.5, len(pix), dtype=torch.float64)[None]
    got = torch.func.vjp(f, z, par)[1](g)
    want = torch.autograd.grad(plain(z.requires_grad_(), par.requires_grad_()), (z, par), g)
    for a, b, what in zip(got, want, ("z", "params"), strict=True):
        assert_close_scaled(a.numpy(), b.numpy(), f"vjp {what}")
    gz = got[0][0, 0].numpy().reshape(-1)
    outside = np.setdiff1d(np.arange(H * W), pix.numpy())
    assert np.any(gz[outside] != 0), "the gradient reaches texels outside the subset"
    tz, tp = torch.ones_like(z) * 1e-3, torch.tensor([1e-3, 1e-5, 0.1], dtype=torch.float64)
    got_t = torch.func.jvp(f, (z.detach(), par.detach()), (tz, tp))[1]
    want_t = torch.autograd.functional.jvp(plain, (z.detach(), par.detach()), (tz, tp))[1]
    assert_close_scaled(got_t.numpy(), want_t.numpy(), "jvp")
    assert np.any(got_t.numpy() != 0)


@pytest.mark.parametrize("kernel", KERNELS)
def test_torch_vmap_and_compile(kernel):
    """vmap over images on every kernel, and torch.compile(fullgraph=True) of the subset op
    (the selection is the same for every kernel: compiled here on the native one)."""
    _need(kernel)
    pix = torch.tensor(_inputs()[3])
    f, zs, par = _torch_op(kernel, "none", None, pixels=pix, b=3)
    batched = torch.func.vmap(lambda zi: f(zi[None], par)[0])(zs)
    assert torch.equal(batched, f(zs, par))
    if kernel == "native":
        compiled = torch.compile(f, fullgraph=True, backend="aot_eager")
        assert torch.equal(compiled(zs, par), f(zs, par))


def test_torch_module_pixels():
    z, _, _, p = _inputs()
    zt, pt = torch.tensor(z)[None, None], torch.tensor(p)
    m = hdt.HDAO(quality=2, kernel_scale=(1.0, 1.0))
    full = m(zt)
    assert torch.equal(m(zt, pixels=pt), full.flatten(-2)[:, 0][:, pt])
    color = torch.rand(1, 3, H, W, dtype=torch.float64)
    assert torch.equal(m(zt, color=color, pixels=pt), (color * full).flatten(-2)[..., pt])
    with pytest.raises(ParameterError, match="^pixels: the blur"):
        hdt.HDAO(quality=2, blur=True)(zt, pixels=pt)


# --- JAX --------------------------------------------------------------------------------------


def _jax_op(hdj, kernel, extras, temperature, pixels=None):
    z, n, m, _ = _inputs()
    kw = _kw(extras, n, m, np.asarray)

    def f(zz, p):
        return hdj.hdao(zz, p[0], p[1], p[2], quality=1, kernel_scale=(1.0, 1.0),
                        temperature=temperature, kernel=kernel, pixels=pixels, **kw)

    return f, z, np.asarray(PARAMS[:3])


@pytest.mark.parametrize("temperature", [None, 0.2], ids=["hard", "soft"])
@pytest.mark.parametrize("extras", EXTRAS)
@pytest.mark.parametrize("kernel", KERNELS)
def test_jax_subset_equals_full(hdj, kernel, extras, temperature):
    _need(kernel)

    p = _inputs()[3]
    f_full, z, par = _jax_op(hdj, kernel, extras, temperature)
    full = np.asarray(f_full(z, par)).reshape(-1)[p]
    sub = np.asarray(_jax_op(hdj, kernel, extras, temperature, pixels=p)[0](z, par))
    assert sub.shape == (len(p),)
    assert np.array_equal(sub, full)


@pytest.mark.parametrize("kernel", ["compiled", "native"])
def test_jax_subset_under_jit(hdj, kernel):
    """int32 indices, traced under jit: the same selection of the same image."""
    _need(kernel)
    import jax

    p = _inputs()[3]
    f_full, z, par = _jax_op(hdj, kernel, "normals", 0.2)
    # against the whole image under jit: XLA's fusion may round differently from eager
    # op-by-op evaluation, the selection itself never does
    full = np.asarray(jax.jit(f_full)(z, par)).reshape(-1)[p]
    run = jax.jit(lambda zz, pp, q: _jax_op(hdj, kernel, "normals", 0.2, pixels=q)[0](zz, pp))
    for pix in (p, p.astype(np.int32)):
        assert np.array_equal(np.asarray(run(z, par, pix)), full)


# every kernel plain; the extras on the native kernel (XLA's compiles of the others are slow)
@pytest.mark.parametrize(("kernel", "extras"), [(k, "none") for k in KERNELS]
                         + [("native", e) for e in EXTRAS[1:]])
def test_jax_vjp_jvp_at_subset(hdj, kernel, extras):
    _need(kernel)
    import jax

    pix = _inputs()[3]
    f, z, par = _jax_op(hdj, kernel, extras, 0.2, pixels=pix)
    ref = _jax_op(hdj, "plain", extras, 0.2)[0]

    def plain(zz, p):
        return ref(zz, p).reshape(-1)[pix]

    g = np.linspace(0.5, 1.5, len(pix))
    got = jax.vjp(f, z, par)[1](g)
    want = jax.vjp(plain, z, par)[1](g)
    for a, b, what in zip(got, want, ("z", "params"), strict=True):
        assert_close_scaled(np.asarray(a), np.asarray(b), f"vjp {what}")
    outside = np.setdiff1d(np.arange(H * W), pix)
    assert np.any(np.asarray(got[0]).reshape(-1)[outside] != 0)
    tz, tp = np.full_like(z, 1e-3), np.asarray([1e-3, 1e-5, 0.1])
    got_t = jax.jvp(f, (z, par), (tz, tp))[1]
    want_t = jax.jvp(plain, (z, par), (tz, tp))[1]
    assert_close_scaled(np.asarray(got_t), np.asarray(want_t), "jvp")
    assert np.any(np.asarray(got_t) != 0)


def test_jax_module_pixels(hdj):
    z, _, _, p = _inputs()
    m = hdj.HDAO(quality=2, kernel_scale=(1.0, 1.0))
    full = np.asarray(m(z))
    assert np.array_equal(np.asarray(m(z, pixels=p)), full.reshape(-1)[p])
    color = np.random.default_rng(0).random((3, H, W))
    assert np.array_equal(np.asarray(m(z, color=color, pixels=p)),
                          (color * full).reshape(3, -1)[:, p])


# --- typed errors -----------------------------------------------------------------------------

_P = np.array([3, 7, 9, 40], np.int64)
#: (id, indices, error, the rule's message (also under jit), the eager message's detail)
BAD = [
    ("unsorted", _P[::-1].copy(), ParameterError, "sorted in increasing order",
     "got 9 at position 1"),
    ("duplicate", np.array([3, 7, 7, 40]), ParameterError, "unique indices",
     "got 7 at position 2"),
    ("negative", np.array([-1, 3]), ParameterError, r"in \[0, 240\) \(H \* W\)",
     "got -1 at position 0"),
    ("past the end", np.array([3, H * W]), ParameterError, r"in \[0, 240\)",
     "got 240 at position 1"),
    ("float", _P.astype(np.float64), DTypeError, "expected dtype", "got float64"),
    ("2-D", _P[None], ShapeError, "1-D", r"got shape \(1, 4\)"),
]


@pytest.mark.parametrize("case", BAD, ids=[b[0] for b in BAD])
def test_bad_pixels_torch(case):
    _, bad, err, rule, detail = case
    z = torch.tensor(_inputs()[0])[None, None]
    with pytest.raises(err, match=f"^pixels: .*{rule}.*{detail}"):
        hdt.hdao(z, pixels=torch.tensor(bad))
    if bad.dtype == np.int64 and bad.ndim == 1:
        with pytest.raises(DTypeError, match="^pixels: expected dtype int64 .*got int32"):
            hdt.hdao(z, pixels=torch.tensor(bad).int())
    with pytest.raises(ShapeError, match="^pixels: expected a torch.Tensor"):
        hdt.hdao(z, pixels=bad)


@pytest.mark.parametrize("case", BAD, ids=[b[0] for b in BAD])
def test_bad_pixels_jax(hdj, case):
    import equinox as eqx

    _, bad, err, rule, detail = case
    z = _inputs()[0]
    with pytest.raises(err, match=f"^pixels: .*{rule}.*{detail}"):
        hdj.hdao(z, pixels=bad)
    if err is ParameterError:  # values: checked at run time under jit
        run = eqx.filter_jit(lambda q: hdj.hdao(z, pixels=q))
        with pytest.raises(eqx.EquinoxRuntimeError, match=f"pixels: expected .*{rule}"):
            run(bad.astype(np.int32)).block_until_ready()
    with pytest.raises(ShapeError, match="^pixels: expected a JAX or NumPy array"):
        hdj.hdao(z, pixels=list(_P))


# --- the fit on a pixel budget ----------------------------------------------------------------

@pytest.fixture
def x32():
    """The fit as it runs (float32, x64 off), whatever the JAX tests above left enabled."""
    jax = pytest.importorskip("jax")
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", previous)


FIT_KS = (1.5, 1.5)
FIT_TRUE = {"reject_radius": 0.35, "accept_radius": 0.004, "intensity": 3.0}


def _fit_target(h=96, w=128, noise=0.03):
    """A noisy view whose AO HDAO made (so the optimum is known, though not an exact zero)."""
    import hdao_diff.jax as hdj
    from fit.objective import Target
    from hdao_diff import Effects

    z = scenes.add_sky(scenes.random_field(h, w, seed=5), "corner").astype(np.float32)
    ao = np.asarray(hdj.hdao(z, **FIT_TRUE, quality=4, kernel_scale=FIT_KS), np.float32)
    ao = np.clip(ao + np.random.default_rng(0).normal(0, noise, ao.shape), 0, 1)
    return Target(z, ao.astype(np.float32), np.isfinite(z).astype(np.float32),
                  effects=Effects())


def test_sampled_target_scores_on_its_sample(x32):
    """The hard scorer of a sampled target is the MSE over the sample of the whole view's AO;
    sky is never drawn."""
    pytest.importorskip("optimistix")
    from fit.baseline import hard_scorer
    from fit.objective import counted_pixels, sample_target, view_ao
    from fit.pixel_sample import sample_pixels

    t = _fit_target(48, 64)
    s = sample_pixels(counted_pixels(t), 700, seed=2)
    assert len(s) == 700 and counted_pixels(t).reshape(-1)[s.pixels].all()
    ts = sample_target(t, s.pixels)
    rows = np.asarray([[0.3, 0.01, 2.0], [1.0, 0.002, 4.0]])
    got = hard_scorer([ts], ("reject_radius", "accept_radius", "intensity"), FIT_KS, 4)(rows)
    for row, e in zip(rows, got, strict=True):
        p = dict(zip(("reject_radius", "accept_radius", "intensity"), row, strict=True))
        full = np.asarray(view_ao(t, p, FIT_KS, 4), np.float64).reshape(-1)[s.pixels]
        want = np.mean((full - np.asarray(t.ao, np.float64).reshape(-1)[s.pixels]) ** 2)
        assert e == pytest.approx(want, rel=1e-5)


@pytest.mark.slow
def test_budgeted_fit_within_the_full_fit(tmp_path, x32):
    """A fit on a quarter of the pixels: its full-image hard MSE within 1.002x of the all-pixels
    fit's, the sample recorded in run.json and params.json's report, and a rerun identical."""
    pytest.importorskip("optimistix")
    import json

    from fit.app import fit_targets
    from hdao_diff._params_file import load_report

    t = _fit_target()

    def run(name, pixels):
        return fit_targets([t], [None], [{}], scenes=["synthetic"], kernel_scale=FIT_KS,
                           grid=False, out=str(tmp_path / name), progress=False,
                           echo=lambda *_: None, pixels=pixels)

    full, part, again = run("all", None), run("part", 3000), run("again", 3000)
    assert part["mse_fitted"] <= 1.002 * full["mse_fitted"], (part, full)
    rep = load_report(tmp_path / "part" / "params.json")
    total = int(np.isfinite(t.z).sum())
    assert (rep["pixels_fitted"], rep["pixels_total"], rep["pixel_seed"]) == (3000, total, 0)
    assert rep["mse_of"] == "image" and rep["mse_sample_fitted_se"] > 0
    assert abs(rep["mse_sample_fitted"] - part["mse_fitted"]) < 4 * rep["mse_sample_fitted_se"]
    views = json.loads((tmp_path / "part" / "run.json").read_text())["pixels"]["views"]
    assert views == [{"pixels_fitted": 3000, "pixels_total": total, "seed": 0, "segment": 16}]
    assert load_report(tmp_path / "all" / "params.json")["pixels_fitted"] == total
    strip = lambda p: {k: v for k, v in p.items() if k not in ("seconds", "report")}
    assert strip(again) == strip(part)


def test_cli_pixels_argument():
    from fit.cli import fit_parser

    assert fit_parser().parse_args(["--pixels", "all"]).pixels is None
    assert fit_parser().parse_args([]).pixels == "auto"  # the default budget (README)
    assert fit_parser().parse_args(["--pixels", "AUTO"]).pixels == "auto"
    assert fit_parser().parse_args(["--pixels", "25000"]).pixels == 25000
    for bad in ("0", "-5", "1.5", "many"):
        with pytest.raises(SystemExit) as exc:
            fit_parser().parse_args(["--pixels", bad])
        assert exc.value.code == 2


def test_auto_budget_shares_its_total_among_a_parameter_sets_views():
    from fit._options import AUTO, AUTO_TOTAL_PIXELS, AUTO_VIEW_PIXELS, view_budget

    assert view_budget(AUTO, 1) == AUTO_TOTAL_PIXELS
    assert view_budget(AUTO, 3) == -(-AUTO_TOTAL_PIXELS // 3)  # rounded up: never below total
    assert view_budget(AUTO, 3) * 3 >= AUTO_TOTAL_PIXELS
    assert view_budget(AUTO, 1000) == AUTO_VIEW_PIXELS
    assert view_budget(None, 8) is None and view_budget(5000, 8) == 5000


def test_auto_budget_of_a_shared_and_a_per_scene_fit():
    from fit._options import AUTO, view_budget
    from fit.app import scene_budgets
    from fit.scenes import get_scene

    scs = [get_scene("crevices", views=3), get_scene("terrain", views=1)]
    assert scene_budgets(scs, AUTO, shared=True) == [view_budget(AUTO, 4)] * 2
    assert scene_budgets(scs, AUTO, shared=False) == [view_budget(AUTO, 3), view_budget(AUTO, 1)]
    assert scene_budgets(scs, None, shared=True) == [None, None]
