"""Both backends, float64, against the independent NumPy reference (tests/helpers/reference.py).

Hard mode must agree to 1e-12 (the same values up to summation-order ulps), soft mode to 1e-10.
Reference results are cached per case; cases share a small pool of image shapes.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from tests.helpers import reference as ref
from tests.helpers import scenes

HARD_ATOL = 1e-12
SOFT_ATOL = 1e-10
R, A, INT = 0.07, 0.00312, 2.14

# --------------------------------------------------------------------------------------------
# Scenes (fixed pool of shapes: (9, 13), (17, 11), (16, 21)).


@functools.cache
def scene(name: str):
    """name -> (z, normals, mask), numpy float64 / bool; normals and mask always provided."""
    if name == "rand_a":  # 17 x 11, sky blobs (corner, last column, inner pixels)
        z = scenes.add_sky(scenes.random_field(17, 11, seed=1), "blobs")
    elif name == "rand_b":  # 9 x 13, sky on the right border column
        z = scenes.add_sky(scenes.random_field(9, 13, seed=2), "column")
    elif name == "rand_c":  # 16 x 21, sky in the top rows
        z = scenes.add_sky(scenes.random_field(16, 21, seed=3), "top")
    elif name == "rand_d":  # 17 x 11, no sky, rougher
        z = scenes.random_field(17, 11, seed=6, noise_amp=0.05)
    elif name == "rand_e":  # 17 x 11, sky corner
        z = scenes.add_sky(scenes.random_field(17, 11, seed=7), "corner")
    elif name == "sphere":  # 16 x 21
        z = scenes.sphere_on_floor(16, 21)
    elif name == "crease":  # 9 x 13
        z = scenes.v_crease(9, 13, 3.0, 0.0137, 5)
    elif name == "step":  # 16 x 21, a step of 0.04 (inside the radii) and a slot
        z = scenes.step_edge(16, 21, 3.0, 2.96, 10)
        z[:, 4] = 3.03
    elif name == "slanted_sky":  # 17 x 11, slanted plane with a sky corner: border effects
        z = scenes.add_sky(scenes.slanted_plane(17, 11, 2.0, -0.021, 0.013), "corner")
    elif name == "quant":  # 16 x 21, quantised depths / discrete normals
        z, n = scenes.quantised_scene(16, 21, seed=8)
        return z, n, scenes.random_mask(16, 21, seed=8)
    else:
        raise KeyError(name)
    h, w = z.shape
    seed = sum(map(ord, name))
    if name in ("sphere", "crease", "slanted_sky"):
        n = scenes.normals_from_depth(z)
        n[:, : h // 2] += 0.3 * np.random.default_rng(seed).standard_normal((3, h // 2, w))
    else:
        n = scenes.flat_and_rough_normals(h, w, seed=seed)
    return z, n, scenes.random_mask(h, w, seed=seed)


# case: (scene, quality, kernel_scale, normals?, mask?, temperature, extra params)
CASES: dict[str, tuple] = {}


def _case(name, sc, quality, ks, normals=False, mask=False, temperature=None, **params):
    CASES[name] = (sc, quality, ks, normals, mask, temperature, tuple(sorted(params.items())))


# every quality
for _q in (1, 2, 3, 4):
    _case(f"q{_q}", "rand_a", _q, (1.0, 1.0))
# kernel scales: rounding to 0, duplicate texels, exact halves, anisotropic, beyond the image
_case("ks0.1", "rand_b", 4, (0.1, 0.1))
_case("ks0.4x0.3", "rand_b", 4, (0.4, 0.3))
_case("ks0.5", "rand_b", 3, (0.5, 0.5))
_case("ks1.5x0.7", "rand_b", 4, (1.5, 0.7))
_case("ks3x2.5_clamp", "rand_b", 4, (3.0, 2.5))
_case("ks_default", "rand_b", 4, None)
_case("ks0.7x1.3_q2", "rand_e", 2, (0.7, 1.3))
# normals and mask
_case("normals_q3", "rand_c", 3, (1.0, 1.0), normals=True)
_case("mask_q3", "rand_c", 3, (1.0, 1.0), mask=True)
_case("normals_mask_q3", "rand_c", 3, (1.0, 1.0), normals=True, mask=True)
_case("normals_q1", "rand_a", 1, (1.0, 1.0), normals=True, normal_scale=0.05)
_case("normals_mask_ks1.5x0.7", "rand_b", 4, (1.5, 0.7), normals=True, mask=True)
_case("normals_ks0.4x0.3", "rand_d", 4, (0.4, 0.3), normals=True, accept_angle=0.9)
# shaped scenes and parameters
_case("sphere_q4", "sphere", 4, (1.0, 1.0))
_case("sphere_normals_q4", "sphere", 4, (1.0, 1.0), normals=True)
_case("crease_q2", "crease", 2, (1.0, 1.0), intensity=1.0)
_case("crease_normals_q1", "crease", 1, (2.0, 1.0), normals=True)
_case("step_q4", "step", 4, (1.0, 1.0), intensity=1.0)
_case("slanted_sky_q4", "slanted_sky", 4, (1.0, 1.0), normals=True, mask=True)
_case("clip_q3", "rand_c", 3, (1.0, 1.0), intensity=8.0)
_case("wide_radii_q2", "rand_d", 2, (1.0, 1.0), reject_radius=0.3, accept_radius=0.0)
_case(
    "accept_ge_reject",
    "rand_d",
    2,
    (1.0, 1.0),
    normals=True,
    reject_radius=0.01,
    accept_radius=0.02,
)
_case(
    "quant_normals_mask",
    "quant",
    3,
    (1.0, 1.0),
    normals=True,
    mask=True,
    reject_radius=0.045,
    accept_radius=0.005,
)
# soft mode
_case("soft_q2_T0.5", "rand_a", 2, (1.0, 1.0), temperature=0.5)
_case("soft_q4_T0.1_nm", "rand_c", 4, (1.0, 1.0), normals=True, mask=True, temperature=0.1)
_case("soft_q4_T0.05_n_ks", "rand_b", 4, (1.5, 0.7), normals=True, temperature=0.05)
_case("soft_q1_T2_acc0", "rand_e", 1, (1.0, 1.0), temperature=2.0, accept_radius=0.0)
_case("soft_q3_T0.3_sphere", "sphere", 3, (0.4, 0.3), normals=True, temperature=0.3)
_case(
    "soft_quant_T0.01",
    "quant",
    3,
    (1.0, 1.0),
    normals=True,
    temperature=0.01,
    reject_radius=0.045,
    accept_radius=0.005,
)

# Cases whose reference must be non-trivial (some occlusion, not all clipped), so that agreement
# means something.
TRIVIAL = {"accept_ge_reject"}


def _kwargs(case: str) -> dict:
    sc, quality, ks, normals, mask, temperature, params = CASES[case]
    kw = dict(
        reject_radius=R,
        accept_radius=A,
        intensity=INT,
        quality=quality,
        kernel_scale=ks,
        temperature=temperature,
    )
    kw.update(dict(params))
    return kw


@functools.cache
def reference(case: str) -> np.ndarray:
    sc, _, _, normals, mask, _, _ = CASES[case]
    z, n, m = scene(sc)
    return ref.reference_hdao(
        z, normals=n if normals else None, mask=m if mask else None, **_kwargs(case)
    )


def _inputs(case: str):
    sc, _, _, normals, mask, _, _ = CASES[case]
    z, n, m = scene(sc)
    return z, (n if normals else None), (m if mask else None)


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


def _check(out: np.ndarray, expected: np.ndarray, soft: bool, what: str = ""):
    atol = SOFT_ATOL if soft else HARD_ATOL
    assert out.shape == expected.shape
    assert np.all(np.isfinite(out)), what
    err = np.abs(out - expected)
    if err.max() > atol:
        idx = np.unravel_index(int(np.argmax(err)), err.shape)
        bad = np.argwhere(err > atol)
        pytest.fail(
            f"{what}: {len(bad)} pixels differ by > {atol}; worst at {tuple(map(int, idx))}: "
            f"backend {out[idx]!r} vs reference {expected[idx]!r}; first few: "
            + ", ".join(
                f"{tuple(map(int, p))}: {out[tuple(p)]!r} vs {expected[tuple(p)]!r}"
                for p in bad[:5]
            )
        )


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
    "hard": dict(
        reject_radius=R,
        accept_radius=A,
        intensity=INT,
        quality=3,
        kernel_scale=(1.0, 1.0),
        temperature=None,
    ),
    "soft": dict(
        reject_radius=R,
        accept_radius=A,
        intensity=INT,
        quality=3,
        kernel_scale=(1.0, 1.0),
        temperature=0.2,
    ),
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
