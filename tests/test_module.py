"""The torch HDAO module (nn.Module), kornia-style: smoke, cardinality, exceptions, module equals
function, storage, gradients, optimisation, state dicts, kernel-scale rescaling, blur, compile.

Images are 16 x 16 (one 32 x 32 and one 16 x 32 for rescaling), quality 2 with an explicit
kernel scale, so each case is a few milliseconds. The params.json format: tests/test_params_file.py;
the equinox module: tests/test_module_jax.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdao_diff import (
    DTypeError,
    ParameterError,
    ShapeError,
    check_param_value,
    from_unconstrained,
    to_unconstrained,
)
from tests.helpers import scenes
from tests.helpers.modules import ALL, FAR, KW, NEAR, OTHER, SOFT, batch, encode, params_dict

torch = pytest.importorskip("torch")
import hdao_diff.torch as hdt  # noqa: E402


def num(t) -> float:
    return float(t.detach())


def call_fn(z, values, **kw):
    """hdao() with a module's current values."""
    return hdt.hdao(z, values["reject_radius"], values["accept_radius"], values["intensity"],
                    normal_scale=values["normal_scale"], accept_angle=values["accept_angle"], **kw)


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


class TestStateDict:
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
