"""The exactness cases: scenes from a fixed pool of shapes ((9, 13), (17, 11), (16, 21)), and
(scene, quality, kernel scale, optional inputs, temperature, parameters) cases over them, with
the independent NumPy reference's result for each (cached).

Every backend and kernel is checked against these: tests/test_exact.py (torch and JAX) and
tests/test_native.py (the native kernel).
"""

from __future__ import annotations

import functools

import numpy as np

from hdao_diff._pattern import QUALITIES
from tests.helpers import reference as ref
from tests.helpers import scenes

__all__ = ["CASES", "TRIVIAL", "case_inputs", "case_kwargs", "case_reference", "scene"]

R, A, INT = 0.07, 0.00312, 2.14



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
for _q in QUALITIES:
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


def case_kwargs(case: str) -> dict:
    """The operator's keyword arguments of a case (no arrays)."""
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
def case_reference(case: str) -> np.ndarray:
    """The NumPy reference's AO for a case."""
    sc, _, _, normals, mask, _, _ = CASES[case]
    z, n, m = scene(sc)
    return ref.reference_hdao(
        z, normals=n if normals else None, mask=m if mask else None, **case_kwargs(case)
    )


def case_inputs(case: str):
    """(z, normals or None, mask or None) of a case."""
    sc, _, _, normals, mask, _, _ = CASES[case]
    z, n, m = scene(sc)
    return z, (n if normals else None), (m if mask else None)
