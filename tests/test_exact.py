"""Both backends, float64, against the independent NumPy reference (tests/helpers/reference.py).

Hard mode must agree to summation-order ulps, soft mode a little less closely (the tolerances of
tests/helpers/compare.py). The cases and their cached references are tests/helpers/cases.py's.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from tests.helpers import reference as ref
from tests.helpers.cases import CASES, INT, TRIVIAL, A, R, scene
from tests.helpers.cases import case_inputs as _inputs
from tests.helpers.cases import case_kwargs as _kwargs
from tests.helpers.cases import case_reference as reference
from tests.helpers.compare import check_ao as _check

# tests/test_native.py reads CASES, _kwargs, _inputs, reference, _check and ref from here.
__all__ = ["CASES", "_check", "_inputs", "_kwargs", "ref", "reference"]

# --------------------------------------------------------------------------------------------
# Backends


def run_torch(hdt, z, normals=None, mask=None, **kw) -> np.ndarray:
    import torch

    zt = torch.from_numpy(np.asarray(z, dtype=np.float64))
    batched = zt.ndim == 3
    zt = zt[:, None] if batched else zt[None, None]
    nt = mt = None
    if normals is not None:
        nt = torch.from_numpy(np.asarray(normals, dtype=np.float64))
        nt = nt if batched else nt[None]
    if mask is not None:
        mt = torch.from_numpy(np.asarray(mask, dtype=bool))
        mt = mt[:, None] if batched else mt[None, None]
    out = hdt.hdao(zt, normals=nt, mask=mt, **kw)
    assert out.dtype == torch.float64
    assert tuple(out.shape) == tuple(zt.shape)
    out = out.detach().numpy()
    return out[:, 0] if batched else out[0, 0]


def run_jax(hdj, z, normals=None, mask=None, **kw) -> np.ndarray:
    import jax.numpy as jnp

    out = hdj.hdao(
        jnp.asarray(z, dtype=jnp.float64),
        normals=None if normals is None else jnp.asarray(normals, dtype=jnp.float64),
        mask=None if mask is None else jnp.asarray(mask, dtype=bool),
        **kw,
    )
    assert out.dtype == jnp.float64
    assert out.shape == np.shape(z)
    return np.asarray(out)


_PARAMS = [
    pytest.param(backend, case, id=f"{backend}-{case}", marks=pytest.mark.xdist_group(case))
    for case in CASES
    for backend in ("torch", "jax")
]


@pytest.mark.parametrize("backend,case", _PARAMS)
def test_backend_matches_reference(backend, case, request):
    expected = reference(case)
    if case not in TRIVIAL:
        assert (expected < 1).sum() >= 5, "scene too trivial for this case"
        assert (expected > 0).any()
    else:
        assert np.array_equal(expected, np.ones_like(expected))
    z, n, m = _inputs(case)
    kw = _kwargs(case)
    mod = request.getfixturevalue("hdt" if backend == "torch" else "hdj")
    run = run_torch if backend == "torch" else run_jax
    out = run(mod, z, normals=n, mask=m, **kw)
    _check(out, expected, kw["temperature"] is not None, f"{backend} {case}")


# --------------------------------------------------------------------------------------------
# Batches: torch (B, 1, H, W) item by item; jax.vmap equals per-item calls.

BATCH_SCENES = ("rand_a", "rand_d", "rand_e")  # all 17 x 11
BATCH_KW = {
    mode: dict(reject_radius=R, accept_radius=A, intensity=INT, quality=3,
               kernel_scale=(1.0, 1.0), temperature=temperature)
    for mode, temperature in (("hard", None), ("soft", 0.2))
}


@functools.cache
def batch_reference(mode: str) -> np.ndarray:
    return np.stack(
        [
            ref.reference_hdao(scene(s)[0], normals=scene(s)[1], mask=scene(s)[2], **BATCH_KW[mode])
            for s in BATCH_SCENES
        ]
    )


def _batch_inputs():
    z = np.stack([scene(s)[0] for s in BATCH_SCENES])
    n = np.stack([scene(s)[1] for s in BATCH_SCENES])
    m = np.stack([scene(s)[2] for s in BATCH_SCENES])
    return z, n, m


@pytest.mark.xdist_group("batch")
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_torch_batch_items_match_reference(hdt, mode):
    z, n, m = _batch_inputs()
    out = run_torch(hdt, z, normals=n, mask=m, **BATCH_KW[mode])
    expected = batch_reference(mode)
    for b in range(len(BATCH_SCENES)):
        _check(out[b], expected[b], mode == "soft", f"torch batch item {b}")


@pytest.mark.xdist_group("batch")
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_jax_vmap_matches_per_item_and_reference(hdj, mode):
    import jax
    import jax.numpy as jnp

    z, n, m = _batch_inputs()
    kw = BATCH_KW[mode]
    f = jax.vmap(lambda zz, nn, mm: hdj.hdao(zz, normals=nn, mask=mm, **kw))
    out = np.asarray(f(jnp.asarray(z), jnp.asarray(n), jnp.asarray(m)))
    assert out.shape == z.shape
    expected = batch_reference(mode)
    for b in range(len(BATCH_SCENES)):
        single = run_jax(hdj, z[b], normals=n[b], mask=m[b], **kw)
        _check(out[b], single, mode == "soft", f"jax vmap item {b} vs single call")
        _check(out[b], expected[b], mode == "soft", f"jax vmap item {b} vs reference")


# --------------------------------------------------------------------------------------------
# linearize_depth and resolve_msaa

NEAR, FAR = 0.1, 100.0


def _depth_buffer(kind: str) -> np.ndarray:
    rng = np.random.default_rng(11)
    d = rng.random((9, 13))
    d[0, 0], d[1, 1], d[2, 3] = 0.0, 0.5, np.nextafter(1.0, 0.0)
    if kind == "hardware":
        d[3:5, 4:7] = 1.0  # far-plane clear: sky
    elif kind == "reversed":
        d[0, 0] = 1.0  # the near plane in reversed-Z
        d[3:5, 4:7] = 0.0  # far-plane clear: sky
    else:
        d = 0.5 + 10.0 * d
        d[3:5, 4:7] = np.inf
    return d


def _check_linear(out, expected):
    assert out.shape == expected.shape
    inf = np.isinf(expected)
    assert inf.sum() == 6
    assert np.array_equal(np.isinf(out), inf)
    assert np.all(out[inf] > 0)
    np.testing.assert_allclose(out[~inf], expected[~inf], rtol=1e-12, atol=0)


@pytest.mark.parametrize("kind", ["hardware", "reversed", "linear"])
@pytest.mark.parametrize("backend", ["torch", "jax"])
def test_linearize_depth(backend, kind, request):
    d = _depth_buffer(kind)
    expected = ref.reference_linearize(d, NEAR, FAR, kind)
    mod = request.getfixturevalue("hdt" if backend == "torch" else "hdj")
    if backend == "torch":
        import torch

        out = mod.linearize_depth(torch.from_numpy(d)[None, None], NEAR, FAR, kind)
        assert out.dtype == torch.float64
        out = out.numpy()[0, 0]
    else:
        import jax.numpy as jnp

        out = mod.linearize_depth(jnp.asarray(d), NEAR, FAR, kind)
        assert out.dtype == jnp.float64
        out = np.asarray(out)
    _check_linear(out, expected)
    if kind != "linear":
        near_px = (0, 0)
        assert out[near_px] == pytest.approx(NEAR, rel=1e-12)


def _msaa_samples() -> np.ndarray:
    rng = np.random.default_rng(12)
    s = 1.0 + rng.random((4, 9, 13))
    s[:, 0, 0] = np.inf  # all sky
    s[1:, 1, 1] = np.inf  # sample 0 geometry, the rest sky
    s[0, 2, 2] = np.inf  # sample 0 sky, the rest geometry
    return s


@pytest.mark.parametrize("mode", ["min", "max", "sample0"])
@pytest.mark.parametrize("backend", ["torch", "jax"])
def test_resolve_msaa(backend, mode, request):
    s = _msaa_samples()
    expected = ref.reference_resolve_msaa(s, mode)
    mod = request.getfixturevalue("hdt" if backend == "torch" else "hdj")
    if backend == "torch":
        import torch

        st = torch.from_numpy(np.stack([s, s[::-1].copy()]))  # (2, 4, H, W)
        out = mod.resolve_msaa(st, mode)
        assert tuple(out.shape) == (2, 1, 9, 13)
        out = out.numpy()
        assert np.array_equal(out[0, 0], expected)
        assert np.array_equal(out[1, 0], ref.reference_resolve_msaa(s[::-1], mode))
    else:
        import jax.numpy as jnp

        out = np.asarray(mod.resolve_msaa(jnp.asarray(s), mode))
        assert out.shape == (9, 13)
        assert np.array_equal(out, expected)
