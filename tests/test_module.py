"""The HDAO modules (torch nn.Module, equinox Module) and the params.json format they load.

kornia-style classes: smoke, cardinality, exception, module equals function, gradients,
optimisation, round-trips, kernel-scale rescaling, blur, compile; then the equinox module.
Images are 16 x 16 (one 32 x 32 and one 16 x 32 for rescaling, torch only), quality 2 with an
explicit kernel scale, so each case is a few milliseconds and JAX compiles few shapes.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from hdao_diff import (
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    DTypeError,
    ParameterError,
    ShapeError,
    check_param_value,
    default_kernel_scale,
    from_unconstrained,
    load_params,
    rescale_kernel_scale,
    save_params,
    to_unconstrained,
)
from tests.helpers import scenes

torch = pytest.importorskip("torch")
import hdao_diff.torch as hdt  # noqa: E402

KW = dict(quality=2, kernel_scale=(1.0, 1.0))
SOFT = 0.3
ALL = ("reject_radius", "accept_radius", "intensity", "normal_scale", "accept_angle")
# Parameters of synthetic targets: away from the sample's defaults (0.07, 0.00312, 2.14, 0.3, 0.98).
OTHER = dict(reject_radius=0.15, accept_radius=0.006, intensity=3.5, normal_scale=0.1,
             accept_angle=0.9)
NEAR, FAR = 0.5, 20.0


@functools.cache
def scene(seed: int = 11, sky: bool = True):
    """(z, normals, mask) numpy: 16 x 16 float32 camera Z, (3, 16, 16) normals, bool mask."""
    z = scenes.random_field(16, 16, seed=seed)
    if sky:
        z = scenes.add_sky(z, "corner")
    n = scenes.normals_from_depth(z)
    n[:, :8] += 0.3 * np.random.default_rng(seed).standard_normal((3, 8, 16))  # rough half
    return z.astype(np.float32), n.astype(np.float32), scenes.random_mask(16, 16, seed=seed)


def batch(b: int = 2, sky: bool = True):
    """(B, 1, H, W) z, (B, 3, H, W) normals, (B, 1, H, W) mask as torch tensors."""
    items = [scene(11 + i, sky) for i in range(b)]
    z = torch.from_numpy(np.stack([i[0] for i in items]))[:, None]
    n = torch.from_numpy(np.stack([i[1] for i in items]))
    m = torch.from_numpy(np.stack([i[2] for i in items]))[:, None]
    return z, n, m


def encode(z: np.ndarray, kind: str) -> np.ndarray:
    """Camera Z -> depth buffer values at this module's near and far planes."""
    return scenes.encode_depth(z, kind, NEAR, FAR)


def num(t) -> float:
    return float(t.detach())


def call_fn(z, values, **kw):
    """hdao() with a module's current values."""
    return hdt.hdao(z, values["reject_radius"], values["accept_radius"], values["intensity"],
                    normal_scale=values["normal_scale"], accept_angle=values["accept_angle"], **kw)


def params_dict(**over):
    d = dict(reject_radius=0.1, accept_radius=0.004, intensity=2.5, quality=2,
             kernel_scale=[1.0, 1.0], resolution=[16, 16], normal_scale=0.25, accept_angle=0.95)
    d.update(over)
    return d


# --------------------------------------------------------------------------------------------
# torch


class TestSmoke:
    def test_smoke(self):
        z, _, _ = batch()
        m = hdt.HDAO(**KW)
        ao = m(z)
        assert ao.shape == (2, 1, 16, 16) and ao.dtype == torch.float32
        assert 0 <= num(ao.min()) < 1 and num(ao.max()) == 1.0
        assert torch.all(ao[:, :, :5, :4] == 1)  # sky corner
        r = repr(m)
        for text in ("reject_radius=0.07", "accept_radius=0.00312", "intensity=2.14",
                     "normal_scale=0.3", "accept_angle=0.98", "quality=2", "learnable="):
            assert text in r

    def test_learnable_storage(self):
        m = hdt.HDAO(**KW, learnable=("intensity", "accept_angle"))
        names = {n for n, _ in m.named_parameters()}
        bufs = {n for n, _ in m.named_buffers()}
        assert names == {"u_intensity", "u_accept_angle"}
        assert bufs == {"fixed_reject_radius", "fixed_accept_radius", "fixed_normal_scale"}
        assert hdt.HDAO(learnable=None).learnable == ()
        assert hdt.HDAO(learnable="intensity").learnable == ("intensity",)
        assert math.isclose(num(m.intensity), 2.14, rel_tol=1e-6)


class TestCardinality:
    @pytest.mark.parametrize("b", [1, 3])
    def test_batch_and_color(self, b):
        z, n, mask = batch(b)
        m = hdt.HDAO(**KW)
        ao = m(z, normals=n, mask=mask)
        assert ao.shape == (b, 1, 16, 16)
        color = torch.rand(b, 3, 16, 16, dtype=torch.float64)
        out = m(z, normals=n, mask=mask, color=color)
        assert out.shape == (b, 3, 16, 16) and out.dtype == torch.float64
        torch.testing.assert_close(out, color * ao.double(), rtol=0, atol=0)

    @pytest.mark.parametrize(
        "kind,mode,pick",
        [("hardware", "min", np.min), ("reversed", "min", np.min), ("reversed", "max", np.max),
         ("linear", "sample0", lambda s, axis: s[:, 0])],
    )
    def test_msaa_resolves_camera_z(self, kind, mode, pick):
        # Samples are linearised before the resolve: "min" is the nearest sample whatever the
        # encoding (in reversed-Z the nearest sample has the largest buffer value).
        z, _, _ = batch(2)
        jitter = np.random.default_rng(5).uniform(-0.02, 0.02, (2, 4, 16, 16))
        zs = z.numpy().astype(np.float64) + jitter  # sky stays +inf
        depth = torch.from_numpy(encode(zs, kind).astype(np.float32))
        m = hdt.HDAO(**KW, depth_kind=kind, near=NEAR, far=FAR, msaa_resolve=mode,
                     temperature=SOFT)
        out = m(depth)
        assert out.shape == (2, 1, 16, 16)
        zr = torch.from_numpy(pick(zs, axis=1).astype(np.float32)).reshape(2, 1, 16, 16)
        torch.testing.assert_close(out, call_fn(zr, m.values(), **KW, temperature=SOFT),
                                   rtol=0, atol=2e-5)

    @pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float64])
    def test_dtypes(self, dtype):
        z, _, _ = batch(1, sky=False)
        m = hdt.HDAO(**KW).to(dtype)
        assert m.u_intensity.dtype == dtype
        out = m(z.to(dtype), color=torch.ones(1, 3, 16, 16, dtype=dtype))
        assert out.dtype == dtype and torch.isfinite(out).all()
        ao = m(z.to(dtype))
        assert ao.dtype == (torch.float64 if dtype == torch.float64 else torch.float32)


class TestExceptions:
    def test_bad_inputs(self):
        z, n, mask = batch(1)
        m = hdt.HDAO(**KW)
        cases = [
            (lambda: m(z[0]), ShapeError, r"\(B, S, H, W\)"),
            (lambda: m(z.expand(1, 3, 16, 16)), ShapeError, "MSAA"),
            (lambda: m(z.numpy()), ShapeError, "torch.Tensor"),
            (lambda: m(z, normals=n[:, :2]), ShapeError, "normals"),
            (lambda: m(z, mask=mask[..., :8]), ShapeError, "mask"),
            (lambda: m(z, color=torch.ones(1, 3, 8, 16)), ShapeError, "color"),
            (lambda: m(z, color=torch.ones(1, 16, 16)), ShapeError, "color"),
            (lambda: m(z.to(torch.int32)), DTypeError, "depth"),
            (lambda: m(z, mask=mask.float()), DTypeError, "mask"),
            (lambda: m(z, color=torch.ones(1, 3, 16, 16, dtype=torch.uint8)), DTypeError,
             "color"),
            (lambda: m(-z), ParameterError, "linear camera Z must be > 0"),
            (lambda: hdt.HDAO(depth_kind="hardware", near=NEAR, far=FAR)(z), ParameterError,
             r"\[0, 1\]"),
        ]
        for fn, err, match in cases:
            with pytest.raises(err, match=match):
                fn()

    def test_bad_options(self):
        cases = [
            (dict(depth_kind="log"), "depth_kind"),
            (dict(depth_kind="hardware"), "near, far"),
            (dict(depth_kind="reversed", near=2.0, far=1.0), "near, far"),
            (dict(msaa_resolve="mean"), "msaa_resolve"),
            (dict(quality=5), "quality"),
            (dict(kernel_scale=(1.0,)), "kernel_scale"),
            (dict(temperature=0.0), "temperature"),
            (dict(learnable=("intensity", "radius")), "unknown parameter"),
            (dict(reject_radius=-1.0), "reject_radius"),
            (dict(accept_angle=1.5), "accept_angle"),
            # learnable values must lie inside their storage map's open range
            (dict(accept_radius=0.0, learnable=("accept_radius",)), "accept_radius"),
            (dict(accept_radius=0.08, learnable=("reject_radius",)), "reject_radius"),
            (dict(intensity=0.0, learnable=("intensity",)), "intensity"),
            (dict(accept_angle=1.0, learnable=("accept_angle",)), "accept_angle"),
            (dict(blur=4), "blur.kernel_size"),
            (dict(blur=dict(kernel_size=5, sigma=1.0)), "unknown option"),
            (dict(blur=dict(sigma_color=-1.0)), "blur.sigma_color"),
            (dict(blur="yes"), "blur"),
        ]
        for kw, match in cases:
            with pytest.raises(ParameterError, match=match):
                hdt.HDAO(**kw)
        # a fixed accept radius of 0 or intensity of 0 is valid for the operator
        hdt.HDAO(accept_radius=0.0, intensity=0.0, learnable="reject_radius")

    def test_bad_params_files(self, tmp_path):
        good = params_dict()
        load_params(good)
        cases = [
            ({k: v for k, v in good.items() if k != "resolution"}, "missing.*resolution"),
            ({**good, "reject_radus": 0.1}, "unknown.*reject_radus"),
            ({**good, "intensity": "2.5"}, "intensity"),
            ({**good, "intensity": float("nan")}, "intensity"),
            ({**good, "quality": 2.0}, "quality"),
            ({**good, "kernel_scale": [1.0]}, "kernel_scale"),
            ({**good, "kernel_scale": ["1", "1"]}, "kernel_scale"),
            ({**good, "resolution": [16.5, 16]}, "resolution"),
            ({**good, "resolution": [0, 16]}, "resolution"),
            ({**good, "accept_angle": 2.0}, "accept_angle"),
        ]
        for d, match in cases:
            with pytest.raises(ParameterError, match=match):
                load_params(d)
            with pytest.raises(ParameterError, match=match):
                hdt.HDAO.from_params(d)
        bad = tmp_path / "bad.json"
        bad.write_text("{not json")
        with pytest.raises(ParameterError, match="not valid JSON"):
            load_params(bad)
        bad.write_text("[1, 2]")
        with pytest.raises(ParameterError, match="JSON object"):
            load_params(bad)
        with pytest.raises(ParameterError, match="cannot read"):
            load_params(tmp_path / "missing.json")
        with pytest.raises(ParameterError, match="quality.*params file"):
            hdt.HDAO.from_params(good, quality=4)
        with pytest.raises(ParameterError, match="unknown"):
            save_params(tmp_path / "p.json", {**good, "extra": 1})
        assert not (tmp_path / "p.json").exists()


class TestModuleEqualsFunction:
    @pytest.mark.parametrize("temperature", [None, SOFT])
    def test_linear(self, temperature):
        z, n, mask = batch()
        m = hdt.HDAO(**OTHER, **KW, temperature=temperature, learnable=ALL[:2])
        v = m.values()
        for kw in (dict(), dict(normals=n, mask=mask)):
            expected = call_fn(z, v, **KW, temperature=temperature, **kw)
            torch.testing.assert_close(m(z, **kw), expected, rtol=0, atol=0)

    def test_encoded_depth(self):
        z, n, _ = batch()
        depth = torch.from_numpy(encode(z.numpy().astype(np.float64), "reversed")
                                 .astype(np.float32))
        m = hdt.HDAO(**KW, depth_kind="reversed", near=NEAR, far=FAR)
        expected = call_fn(hdt.linearize_depth(depth, NEAR, FAR, "reversed"), m.values(), **KW,
                           normals=n)
        torch.testing.assert_close(m(depth, normals=n), expected, rtol=0, atol=0)


class TestStorage:
    def test_matches_the_fits_reparameterisation(self):
        vals = {**OTHER}
        u = to_unconstrained(vals, ALL)
        acc, rej = vals["accept_radius"], vals["reject_radius"]
        assert u == pytest.approx({
            "reject_radius": math.log(rej - acc), "accept_radius": math.log(acc),
            "intensity": math.log(vals["intensity"]),
            "normal_scale": math.log(vals["normal_scale"]),
            "accept_angle": math.atanh(vals["accept_angle"])}, rel=1e-15)
        assert to_unconstrained(vals) == u  # the fit's default: every parameter given
        # accept learnable with reject fixed: accept = reject * sigmoid(u)
        p = acc / rej
        assert to_unconstrained(vals, ["accept_radius"]) == pytest.approx(
            {"accept_radius": math.log(p / (1 - p))}, rel=1e-12)
        back = from_unconstrained({k: torch.tensor(v, dtype=torch.float64) for k, v in u.items()},
                                  torch)
        m = hdt.HDAO(**vals, learnable=ALL).double()
        with torch.no_grad():
            for k, v in u.items():
                getattr(m, f"u_{k}").fill_(v)
        for k, v in m.values().items():
            assert num(v) == pytest.approx(num(back[k]), rel=1e-15)
            assert num(v) == pytest.approx(vals[k], rel=1e-12)

    @pytest.mark.parametrize("learnable", [ALL, ("accept_radius",), ("reject_radius",)])
    def test_any_u_gives_valid_parameters(self, learnable):
        # Whatever an optimiser does to u, the values stay valid: strictly inside their ranges
        # for moderate u, and still accepted by the operator where float rounding saturates.
        z, n, _ = batch(1)
        m = hdt.HDAO(**KW, learnable=learnable)
        for u in (-5.0, 5.0, -60.0, 60.0):
            with torch.no_grad():
                for p in m.parameters():
                    p.fill_(u)
            v = {k: num(t) for k, t in m.values().items()}
            for k, x in v.items():
                check_param_value(k, x)
            assert v["accept_radius"] <= v["reject_radius"]
            if abs(u) == 5.0:
                assert 0 < v["accept_radius"] < v["reject_radius"]
                assert v["intensity"] > 0 and -1 < v["accept_angle"] < 1
            assert torch.isfinite(m(z, normals=n)).all()


class TestGradients:
    @pytest.mark.parametrize("learnable", [ALL, ("accept_radius", "intensity")])
    def test_reach_every_learnable_and_depth(self, learnable):
        z, n, mask = batch()
        depth = z.clone().requires_grad_(True)
        m = hdt.HDAO(**KW, temperature=SOFT, learnable=learnable, blur=True)
        m(depth, normals=n, mask=mask).square().mean().backward()
        assert {k for k, _ in m.named_parameters()} == {f"u_{k}" for k in learnable}
        for k, p in m.named_parameters():
            assert p.grad is not None and torch.isfinite(p.grad), k
            assert float(p.grad) != 0, k
        assert torch.isfinite(depth.grad).all() and depth.grad.abs().sum() > 0

    def test_gradcheck_parameters(self):
        z, n, _ = batch(1, sky=False)
        z, n = z.double(), n.double()
        for learnable in (ALL, ("accept_radius", "normal_scale")):
            m = hdt.HDAO(**OTHER, **KW, temperature=SOFT, learnable=learnable).double()
            names = [k for k, _ in m.named_parameters()]

            def f(*us, m=m, names=names):
                state = dict(zip(names, us, strict=True))
                return torch.func.functional_call(m, state, (z,), dict(normals=n))

            inputs = [p.detach().clone().requires_grad_(True) for p in m.parameters()]
            assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, fast_mode=True)

    def test_optimiser_steps_reduce_loss(self):
        z, n, _ = batch()
        target = call_fn(z, {k: torch.tensor(v) for k, v in OTHER.items()}, **KW, normals=n,
                         temperature=SOFT)
        m = hdt.HDAO(**KW, temperature=SOFT, learnable=ALL)
        opt = torch.optim.Adam(m.parameters(), lr=0.1)
        losses = []
        for _ in range(15):
            opt.zero_grad()
            loss = (m(z, normals=n) - target).square().mean()
            loss.backward()
            opt.step()
            losses.append(num(loss))
        assert losses[-1] < 0.5 * losses[0], losses


class TestRoundTrips:
    def test_from_to_params(self, tmp_path):
        d = params_dict(mse_default=0.02, mse_fitted=np.float32(0.01), mse_grid=float("nan"),
                        evaluations=12, scenes=["sphere"], solver_result="successful")
        m = hdt.HDAO.from_params(d, temperature=SOFT, depth_kind="linear")
        assert m.kernel_scale == (1.0, 1.0) and m.kernel_scale_resolution == (16, 16)
        assert m.temperature == SOFT and m.quality == 2
        p = m.to_params()
        assert set(p) == set(REQUIRED_KEYS) | set(OPTIONAL_KEYS)
        for k in p:  # float32 storage: values read back within a float32 ulp or two
            assert p[k] == (pytest.approx(d[k], rel=3e-7) if isinstance(d[k], float) else d[k])
        path = tmp_path / "params.json"
        save_params(path, d)  # what hdao-fit writes, report keys included
        raw = json.loads(path.read_text())
        assert raw["mse_grid"] is None and raw["mse_fitted"] == pytest.approx(0.01)
        assert load_params(path) == load_params(d)
        assert [f.name for f in tmp_path.iterdir()] == ["params.json"]  # no temp file left
        z, n, _ = batch()
        m2 = hdt.HDAO.from_params(path, temperature=SOFT)
        torch.testing.assert_close(m2(z, normals=n), m(z, normals=n), rtol=0, atol=0)
        m.save_params(path)  # atomically replaces the file
        assert load_params(path) == m.to_params()
        # normal_scale / accept_angle are optional: absent ones keep the defaults
        d2 = {k: v for k, v in params_dict().items() if k not in OPTIONAL_KEYS}
        assert hdt.HDAO.from_params(d2).to_params()["accept_angle"] == 0.98

    def test_state_dict(self):
        z, n, _ = batch()
        kw = dict(**KW, depth_kind="linear", temperature=SOFT, learnable=ALL[1:])
        m = hdt.HDAO(**kw)
        opt = torch.optim.SGD(m.parameters(), lr=1.0)
        m(z, normals=n).mean().backward()
        opt.step()  # move away from the constructor's values
        m2 = hdt.HDAO(**kw)
        assert not torch.equal(m2(z, normals=n), m(z, normals=n))
        m2.load_state_dict(m.state_dict())
        torch.testing.assert_close(m2(z, normals=n), m(z, normals=n), rtol=0, atol=0)
        with pytest.raises(RuntimeError):  # a different learnable set stores different keys
            hdt.HDAO(**{**kw, "learnable": ALL}).load_state_dict(m.state_dict())


class TestKernelScale:
    def test_rescale_function(self):
        assert rescale_kernel_scale([1.5, 1.5], [256, 192], [512, 384]) == (3.0, 3.0)
        assert rescale_kernel_scale((1.0, 2.0), (16, 16), (32, 8)) == (2.0, 1.0)
        for w, h in ((640, 480), (300, 1000)):  # [1, 1] at 1024x768 is the shader's default
            assert rescale_kernel_scale((1, 1), (1024, 768), (w, h)) == pytest.approx(
                default_kernel_scale(w, h), rel=1e-15)

    def test_from_params_rescales_at_forward(self):
        m = hdt.HDAO.from_params(params_dict(kernel_scale=[1.0, 1.0], resolution=[16, 16]),
                                 temperature=SOFT)
        v = m.values()
        rng = np.random.default_rng(3)
        for (h, w), ks in (((16, 16), (1.0, 1.0)), ((32, 32), (2.0, 2.0)),
                           ((16, 32), (2.0, 1.0))):
            z = torch.from_numpy(scenes.random_field(h, w, seed=int(rng.integers(100)))
                                 .astype(np.float32))[None, None]
            expected = call_fn(z, v, quality=2, kernel_scale=ks, temperature=SOFT)
            torch.testing.assert_close(m(z), expected, rtol=0, atol=0)
        assert m.to_params(resolution=(32, 32))["kernel_scale"] == [2.0, 2.0]

    def test_default_and_fixed_scales_in_params(self):
        z = torch.from_numpy(scenes.random_field(32, 32, seed=4).astype(np.float32))[None, None]
        m = hdt.HDAO(quality=2)  # the shader's default scale
        p = m.to_params()
        assert p["kernel_scale"] == [1.0, 1.0] and p["resolution"] == [1024, 768]
        torch.testing.assert_close(hdt.HDAO.from_params(p)(z), m(z), rtol=0, atol=0)
        fixed = hdt.HDAO(**KW)  # (1, 1) at every size: the file needs the size it was chosen at
        with pytest.raises(ParameterError, match="resolution"):
            fixed.to_params()
        assert fixed.to_params(resolution=(32, 32))["resolution"] == [32, 32]


class TestBlur:
    def test_on_off(self):
        from kornia.filters import joint_bilateral_blur

        z, n, mask = batch(2, sky=False)
        off = hdt.HDAO(**KW)
        on = hdt.HDAO(**KW, blur=dict(kernel_size=5, sigma_space=1.5))
        ao = off(z, normals=n, mask=mask)
        out = on(z, normals=n, mask=mask)
        # documented: kornia's joint bilateral filter guided by camera Z, sigma_color = reject
        # radius, replicate borders; masked-out pixels still get no AO
        expected = joint_bilateral_blur(ao, z, 5, 0.07, (1.5, 1.5), border_type="replicate")
        torch.testing.assert_close(out, torch.where(mask, expected, 1.0), rtol=1e-6, atol=1e-6)
        assert (out - ao).abs().max() > 1e-3
        assert torch.all(out[~mask] == 1)

    def test_sky_stays_open_and_gradients_finite(self):
        z, _, _ = batch(1, sky=True)
        depth = z.clone().requires_grad_(True)
        m = hdt.HDAO(**KW, temperature=SOFT, blur=True)
        out = m(depth)
        sky = torch.isinf(z)
        assert torch.all(out[sky] == 1) and torch.isfinite(out).all()
        out.mean().backward()
        assert torch.isfinite(depth.grad).all()
        # range weights across the sky boundary are 0: geometry next to the sky is not lifted
        # towards the sky's AO of 1 more than the blur of geometry alone would
        assert num(out[~sky].min()) < 1


class TestCompile:
    # Dynamo itself instantiates every autograd.Function it traces (hdao's fused gather loop is
    # one), and torch 2.13 warns about that instantiation: torch's warning, not ours.
    @pytest.mark.filterwarnings("ignore:.*should not be instantiated:DeprecationWarning")
    def test_fullgraph(self):
        # fullgraph=True fails on any graph break. aot_eager traces forward and backward like
        # inductor but skips code generation (inductor takes ~30 s here; it works too).
        torch._dynamo.reset()
        z, n, mask = batch(2)
        depth = torch.from_numpy(encode(np.repeat(z.numpy(), 2, axis=1).astype(np.float64),
                                        "hardware").astype(np.float32))  # (B, 2, H, W) MSAA
        color = torch.rand(2, 3, 16, 16)
        m = hdt.HDAO(**KW, depth_kind="hardware", near=NEAR, far=FAR, temperature=SOFT,
                     blur=3)
        cm = torch.compile(m, fullgraph=True, backend="aot_eager")
        out = cm(depth, normals=n, mask=mask, color=color)
        out.mean().backward()
        g = m.u_reject_radius.grad.clone()
        m.zero_grad()
        ref = m(depth, normals=n, mask=mask, color=color)
        ref.mean().backward()
        torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(g, m.u_reject_radius.grad, rtol=1e-5, atol=1e-7)
        torch._dynamo.reset()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_cuda_matches_cpu():
    z, n, mask = batch()
    m = hdt.HDAO(**KW, temperature=SOFT, blur=True)
    ref = m(z, normals=n, mask=mask)
    mc = m.to("cuda")
    out = mc(z.cuda(), normals=n.cuda(), mask=mask.cuda())
    assert out.device.type == "cuda"
    torch.testing.assert_close(out.cpu(), ref, rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------------------------
# equinox


@pytest.fixture(scope="module")
def jx():
    pytest.importorskip("jax")
    pytest.importorskip("equinox")
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import hdao_diff.jax as hdj

    return jax, jnp, eqx, hdj


@pytest.mark.xdist_group("jax_module")
class TestEquinox:
    def test_module_equals_function_and_torch(self, jx):
        jax, jnp, eqx, hdj = jx
        z, n, mask = scene()
        # fitted at 8 x 8 with scale 0.5: rescaled to (1, 1) at 16 x 16
        d = params_dict(kernel_scale=[0.5, 0.5], resolution=[8, 8], **OTHER)
        m = hdj.HDAO.from_params(d)
        v = m.values()
        out = m(z, normals=n, mask=mask)
        expected = hdj.hdao(z, v["reject_radius"], v["accept_radius"], v["intensity"], **KW,
                            normals=n, normal_scale=v["normal_scale"],
                            accept_angle=v["accept_angle"], mask=mask)
        assert out.shape == (16, 16)
        np.testing.assert_array_equal(np.asarray(out), np.asarray(expected))
        mt = hdt.HDAO.from_params(d)
        ref = mt(torch.from_numpy(z)[None, None], normals=torch.from_numpy(n)[None],
                 mask=torch.from_numpy(mask)[None, None])
        np.testing.assert_allclose(np.asarray(out), ref[0, 0].detach().numpy(), atol=1e-6)
        p = m.to_params()
        assert p == mt.to_params()
        assert hdj.HDAO.from_params(p).to_params() == p
        color = np.ones((3, 16, 16), np.float32) * 0.5
        np.testing.assert_allclose(np.asarray(m(z, normals=n, mask=mask, color=color)),
                                   0.5 * np.asarray(out)[None].repeat(3, 0), rtol=1e-7)

    def test_vmap_and_msaa(self, jx):
        jax, jnp, eqx, hdj = jx
        z = np.stack([scene(11)[0], scene(12)[0]])
        m = hdj.HDAO(**KW, temperature=SOFT)
        out = jax.vmap(m)(z)
        assert out.shape == (2, 16, 16)
        for b in range(2):
            np.testing.assert_allclose(np.asarray(out[b]), np.asarray(m(z[b])), atol=1e-6)
        zs = z[0].astype(np.float64)[None] + np.random.default_rng(2).uniform(
            -0.02, 0.02, (4, 16, 16))
        depth = encode(zs, "reversed").astype(np.float32)
        mr = hdj.HDAO(**KW, temperature=SOFT, depth_kind="reversed", near=NEAR, far=FAR)
        np.testing.assert_allclose(np.asarray(mr(depth)),
                                   np.asarray(m(zs.min(0).astype(np.float32))), atol=2e-5)

    def test_filter_grad(self, jx):
        jax, jnp, eqx, hdj = jx
        z, n, mask = scene()
        m = hdj.HDAO(**KW, temperature=SOFT, learnable=ALL)
        assert len(eqx.filter(m, eqx.is_array).u) == 5

        @eqx.filter_jit
        def grads(mod, depth):
            def loss(mod, depth):
                return jnp.mean(mod(depth, normals=n, mask=mask) ** 2)

            return eqx.filter_grad(loss)(mod, depth), jax.grad(loss, argnums=1)(mod, depth)

        gm, gz = grads(m, jnp.asarray(z))
        for k in ALL:
            assert np.isfinite(gm.u[k]) and float(gm.u[k]) != 0, k
        assert np.isfinite(np.asarray(gz)).all() and float(jnp.abs(gz).sum()) > 0

    def test_exceptions(self, jx):
        jax, jnp, eqx, hdj = jx
        z, n, _ = scene()
        m = hdj.HDAO(**KW)
        cases = [
            (lambda: hdj.HDAO(blur=True), ParameterError, "blur"),
            (lambda: hdj.HDAO(learnable=("gain",)), ParameterError, "unknown"),
            (lambda: hdj.HDAO(depth_kind="hardware"), ParameterError, "near, far"),
            (lambda: m(np.stack([z] * 3)), ShapeError, "MSAA"),
            (lambda: m(z[None, None]), ShapeError, "depth"),
            (lambda: m(np.ones((16, 16), np.int32)), DTypeError, "depth"),
            (lambda: m(z, color=np.ones((3, 8, 16), np.float32)), ShapeError, "color"),
            (lambda: hdj.HDAO.from_params({**params_dict(), "gain": 1}), ParameterError,
             "unknown"),
        ]
        for fn, err, match in cases:
            with pytest.raises(err, match=match):
                fn()
