"""The equinox HDAO module: equal to the function and to the torch module, params.json round
trips, vmap and MSAA, filter_grad, exceptions."""

from __future__ import annotations

import numpy as np
import pytest

from hdao_diff import DTypeError, ParameterError, ShapeError
from tests.helpers.modules import ALL, FAR, KW, NEAR, OTHER, SOFT, encode, params_dict, scene

torch = pytest.importorskip("torch")
import hdao_diff.torch as hdt  # noqa: E402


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
