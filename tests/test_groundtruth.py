"""Ground truth against analytic geometry and AO, effects per scene, the cache and the CLI.

Real Mitsuba renders at small sizes; the analytic values are computed here in NumPy.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fit import groundtruth as gt
from fit.exr import read_exr
from fit.scenes import Scene, View, box, get_scene, quad
from hdao_diff._pattern import MSAA_POSITIONS

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mitsuba")]  # renders


# --------------------------------------------------------------------------------- helpers
def camera_basis(view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Origin and D3D camera axes (right, up, forward) in world space, as Mitsuba's look_at."""
    o = np.array(view.origin)
    f = np.array(view.target) - o
    f /= np.linalg.norm(f)
    right = np.cross(f, view.up)  # world is right-handed, screen right = forward x up
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return o, right, up, f


def pixel_dirs(view: View, width: int, height: int, offset=(0.0, 0.0)) -> np.ndarray:
    """(H, W, 3) world directions with unit forward component through pixel centres + offset."""
    _, right, up, f = camera_basis(view)
    t = np.tan(np.radians(view.fov) / 2)
    col = np.arange(width) + 0.5 + offset[0]
    row = np.arange(height) + 0.5 + offset[1]
    x_ndc = (2 * col / width - 1)[None, :, None]
    y_ndc = (2 * row / height - 1)[:, None, None]
    return f + x_ndc * t * right - y_ndc * t * (height / width) * up


def reproject(gb: gt.GBuffer, view: View) -> np.ndarray:
    """World positions (H, W, 3) from camera Z and the view's fov (NaN on sky)."""
    h, w = gb.z.shape
    o = np.array(view.origin)
    z = np.where(np.isfinite(gb.z), gb.z, np.nan).astype(np.float64)
    return o + z[..., None] * pixel_dirs(view, w, h)


def plane_z(view: View, width, height, point, normal, offset=(0.0, 0.0)) -> np.ndarray:
    """Analytic camera Z of the plane through ``point`` with ``normal``."""
    o = np.array(view.origin)
    d = pixel_dirs(view, width, height, offset)
    return np.dot(np.array(point) - o, normal) / (d @ np.array(normal))


_GRID = 1500


def _hemisphere_grid() -> tuple[np.ndarray, np.ndarray]:
    """Midpoint grid over the hemisphere: w_z of each cell, and its cosine-weighted mass."""
    n = _GRID
    theta = (np.arange(n) + 0.5) * (np.pi / 2) / n
    phi = (np.arange(4 * n) + 0.5) * (2 * np.pi) / (4 * n)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    mass = np.cos(th) * np.sin(th) / np.pi * (np.pi / 2 / n) * (2 * np.pi / (4 * n))
    wz = (np.sin(th) * np.sin(ph)).ravel()
    order = np.argsort(wz)
    return wz[order], np.cumsum(mass.ravel()[order][::-1])[::-1]


_WZ, _TAIL = _hemisphere_grid()


def cosine_blocked_fraction(a):
    """Numerical integral: P(w_z >= a) for cosine-weighted w about the floor normal +y.

    A floor ray hits a wall at distance d within radius R iff its component towards the wall,
    w_z, is >= d / R; the AO there is 1 - P(w_z >= d / R).
    """
    a = np.asarray(a, dtype=np.float64)
    k = np.searchsorted(_WZ, a, side="left")
    return np.where(k < len(_WZ), _TAIL[np.minimum(k, len(_WZ) - 1)], 0.0)


def wall_ao(d, radius):
    return 1.0 - cosine_blocked_fraction(np.clip(np.asarray(d) / radius, 0.0, None))


TILTED = View(origin=(0.3, 1.2, -2.0), target=(0.1, 0.2, 1.0), fov=55.0, near=0.01, far=50.0)
PLANE_POINT = (0.0, 0.0, 1.0)
PLANE_NORMAL = np.array([0.2, 0.9, -0.5]) / np.linalg.norm([0.2, 0.9, -0.5])


def _tilted_plane_shapes():
    n = PLANE_NORMAL
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return {"plane": quad(PLANE_POINT, 40 * u, 40 * v)}


def plane_scene(**kw) -> Scene:
    return Scene(name="plane", shapes=_tilted_plane_shapes, views=(TILTED,), radius=0.5, **kw)


WALL_Z = 1.0
WALL_VIEW = View(origin=(0.0, 1.0, -1.0), target=(0.0, 0.0, 0.6), fov=60.0, near=0.01, far=50.0)


def _wall_shapes():
    return {
        "floor": quad((0.0, 0.0, 0.0), (0.0, 0.0, 60.0), (60.0, 0.0, 0.0)),
        "wall": quad((0.0, 30.0, WALL_Z), (60.0, 0.0, 0.0), (0.0, 30.0, 0.0)),
    }


WALL = Scene(name="wall", shapes=_wall_shapes, views=(WALL_VIEW,), radius=0.5)


def floor_distances(gb: gt.GBuffer) -> tuple[np.ndarray, np.ndarray]:
    """Pixels on the floor and their distance to the wall."""
    p = reproject(gb, WALL_VIEW)
    on_floor = (gb.valid > 0) & (np.abs(p[..., 1]) < 1e-3) & (p[..., 2] < WALL_Z - 1e-3)
    return on_floor, WALL_Z - p[..., 2]


# -------------------------------------------------------------------------------- geometry
def test_plane_z_matches_analytic_and_reprojects():
    w, h = 32, 24  # non-square: the vertical extent follows the aspect ratio
    gb = gt.render(gt.RenderKey(plane_scene(), 0, (w, h), spp=1))
    expected = plane_z(TILTED, w, h, PLANE_POINT, PLANE_NORMAL)
    assert gb.z.dtype == np.float32 and gb.z.shape == (h, w)
    valid = gb.valid > 0
    assert valid.all(), "the plane covers the whole view"
    np.testing.assert_allclose(gb.z, expected, rtol=1e-4)
    p = reproject(gb, TILTED)
    np.testing.assert_allclose((p - PLANE_POINT) @ PLANE_NORMAL, 0.0, atol=2e-4)


def _spheres_shapes():
    return {
        "floor": quad((0.0, 0.0, 0.0), (0.0, 0.0, 30.0), (30.0, 0.0, 0.0)),
        "ball": {"type": "sphere", "center": [0.4, 0.5, 1.0], "radius": 0.5},
        "ball2": {"type": "sphere", "center": [-0.8, 0.3, 0.3], "radius": 0.3},
    }


def test_reprojection_gives_intersection_positions():
    view = View(origin=(1.5, 1.6, -2.5), target=(0.0, 0.3, 0.8), fov=50.0)
    scene = Scene(name="balls", shapes=_spheres_shapes, views=(view,), radius=0.5)
    w, h = 24, 32
    gb = gt.render(gt.RenderKey(scene, 0, (w, h), spp=1))
    p = reproject(gb, view)
    valid = gb.valid > 0
    on_floor = np.abs(p[..., 1])
    on_ball = np.abs(np.linalg.norm(p - [0.4, 0.5, 1.0], axis=-1) - 0.5)
    on_ball2 = np.abs(np.linalg.norm(p - [-0.8, 0.3, 0.3], axis=-1) - 0.3)
    residual = np.minimum(np.minimum(on_floor, on_ball), on_ball2)
    assert 0.5 * w * h < valid.sum() < w * h  # some sky at the top
    assert np.nanmax(residual[valid]) < 5e-4
    assert (on_ball[valid] < 5e-4).sum() > 20  # the sphere is really in view


def test_box_face_normals_are_axes_in_camera_space():
    view = View(origin=(2.0, 1.8, -2.5), target=(0.0, 0.3, 0.0), fov=40.0)
    half = np.array([0.5, 0.4, 0.6])

    def shapes():
        return {"box": box((0.0, 0.4, 0.0), 2 * half)}

    scene = Scene(name="box", shapes=shapes, views=(view,), radius=0.3, normals=True)
    gb = gt.render(gt.RenderKey(scene, 0, (32, 32), spp=1))
    assert gb.normals is not None and gb.normals.shape == (3, 32, 32)
    _, right, up, f = camera_basis(view)
    to_cam = np.stack([right, up, f])  # rows: D3D axes in world space
    p = reproject(gb, view) - [0.0, 0.4, 0.0]
    valid = gb.valid > 0
    assert valid.sum() > 100
    seen = set()
    for r, c in zip(*np.nonzero(valid), strict=True):
        dist = np.abs(np.abs(p[r, c]) - half)  # which face the point lies on
        axis = int(np.argmin(dist))
        if np.sort(dist)[1] < 5e-3:
            continue  # on an edge: either face
        world_n = np.zeros(3)
        world_n[axis] = np.sign(p[r, c, axis])
        expected = to_cam @ world_n
        np.testing.assert_allclose(gb.normals[:, r, c], expected, atol=1e-4)
        assert gb.normals[2, r, c] < 0  # faces the viewer
        seen.add((axis, world_n[axis]))
    assert len(seen) == 3  # three faces visible: +x, +y, -z


def test_screen_x_and_camera_x_agree():
    view = View(origin=(0.0, 0.0, 0.0), target=(0.0, 0.0, 1.0), fov=60.0)
    _, right, up, f = camera_basis(view)
    centre = 3.0 * f + 1.0 * right + 0.6 * up  # right of and above the view axis

    def shapes():
        return {"ball": {"type": "sphere", "center": list(centre), "radius": 0.3}}

    scene = Scene(name="right", shapes=shapes, views=(view,), radius=0.3, normals=True)
    w = h = 32
    gb = gt.render(gt.RenderKey(scene, 0, (w, h), spp=1))
    rows, cols = np.nonzero(gb.valid > 0)
    assert len(cols) > 5
    assert cols.min() >= w // 2, "a thing right of centre is in the right half of the screen"
    assert rows.max() < h // 2, "a thing above the axis is in the top half (row 0 at the top)"
    t = np.tan(np.radians(30.0))
    x_cam = gb.z[rows, cols] * (2 * (cols + 0.5) / w - 1) * t
    assert (x_cam > 0).all()
    # the normal at the sphere's leftmost visible pixels points left (x < 0) in camera space
    left = cols == cols.min()
    assert (gb.normals[0, rows[left], cols[left]] < 0).all()
    # sky
    sky = gb.valid == 0
    assert np.isinf(gb.z[sky]).all() and (gb.z[sky] > 0).all()
    assert (gb.ao[sky] == 1).all() and (gb.ao_var[sky] == 0).all()
    assert (gb.normals[:, sky] == 0).all()


# ------------------------------------------------------------------------------------- AO
def test_open_plane_ao_is_exactly_one():
    gb = gt.render(gt.RenderKey(plane_scene(), 0, (16, 16), spp=64, radius=0.5))
    assert (gb.valid > 0).all()
    assert (gb.ao == 1.0).all()
    assert (gb.ao_var == 0.0).all()


def test_floor_in_front_of_wall_goes_to_half_for_large_radius():
    gb = gt.render(gt.RenderKey(WALL, 0, (32, 32), spp=256, radius=1000.0, seed=1))
    floor, d = floor_distances(gb)
    near = floor & (d < 0.5)  # d / R < 5e-4: AO within 1e-3 of 1/2
    assert near.sum() > 50
    truth = wall_ao(d[near], 1000.0)
    assert np.all(np.abs(truth - 0.5) < 1e-3)
    mean = gb.ao[near].mean()
    sigma = np.sqrt(0.25 / 256 / near.sum())
    assert abs(mean - 0.5) < 4 * sigma + 1e-3
    assert cosine_blocked_fraction(0.0) == pytest.approx(0.5, abs=1e-5)
    assert cosine_blocked_fraction(1.0) == 0.0


def test_floor_in_front_of_wall_matches_numerical_integral():
    spp, radius = 256, 0.5
    gb = gt.render(gt.RenderKey(WALL, 0, (32, 32), spp=spp, radius=radius, seed=2))
    floor, d = floor_distances(gb)
    assert floor.sum() > 300
    truth = wall_ao(d[floor], radius)
    assert truth.min() < 0.6 and (truth == 1.0).any()  # covers the range
    sigma = np.sqrt(np.maximum(truth * (1 - truth), 1e-12) / spp)
    zscore = (gb.ao[floor] - truth) / np.maximum(sigma, 1e-6)
    informative = truth < 1.0
    assert np.abs(zscore[informative]).max() < 5.0
    assert abs(zscore[informative].mean()) < 4.0 / np.sqrt(informative.sum())
    # beyond the radius the wall is out of reach: exactly 1, zero variance
    far = floor & (d > radius + 1e-2)
    assert far.any() and (gb.ao[far] == 1.0).all() and (gb.ao_var[far] == 0.0).all()


def test_error_falls_like_inverse_sqrt_spp_and_matches_variance():
    radius = 0.5
    rms, predicted = {}, {}
    for spp in (16, 256):
        gb = gt.render(gt.RenderKey(WALL, 0, (32, 32), spp=spp, radius=radius, seed=3))
        floor, d = floor_distances(gb)
        truth = wall_ao(d[floor], radius)
        sel = truth < 0.98
        err = gb.ao[floor][sel] - truth[sel]
        rms[spp] = np.sqrt(np.mean(err**2))
        predicted[spp] = np.sqrt(np.mean(gb.ao_var[floor][sel]))
        # AO.var is the variance of the mean: it matches the measured squared error
        assert rms[spp] == pytest.approx(predicted[spp], rel=0.2)
    assert rms[16] / rms[256] == pytest.approx(4.0, rel=0.2)


def test_seeded_and_independent_of_chunking(monkeypatch):
    a = gt.render(gt.RenderKey(WALL, 0, (16, 16), spp=32, seed=5))
    b = gt.render(gt.RenderKey(WALL, 0, (16, 16), spp=32, seed=5))
    c = gt.render(gt.RenderKey(WALL, 0, (16, 16), spp=32, seed=6))
    np.testing.assert_array_equal(a.ao, b.ao)
    assert not np.array_equal(a.ao, c.ao)
    from fit import _render

    monkeypatch.setattr(_render, "RAY_CHUNK", 100)  # many small chunks, a partial last one
    d = gt.render(gt.RenderKey(WALL, 0, (16, 16), spp=32, seed=5))
    np.testing.assert_array_equal(a.ao, d.ao)
    np.testing.assert_array_equal(a.z, d.z)


def test_ao_var_is_variance_of_the_mean():
    spp = 64
    gb = gt.render(gt.RenderKey(WALL, 0, (16, 16), spp=spp, seed=4))
    k = np.rint(gb.ao * spp)
    np.testing.assert_allclose(gb.ao * spp, k, atol=1e-3)  # a fraction of spp rays
    m = k / spp
    np.testing.assert_allclose(gb.ao_var, m * (1 - m) / (spp - 1), rtol=1e-5, atol=1e-9)
    assert ((gb.ao_var == 0) == ((m == 0) | (m == 1))).all()


# -------------------------------------------------------------------------------- effects
def test_crevices_has_only_the_base_channels(tmp_path):
    scene = get_scene("crevices", views=1)
    gb = gt.render_cached(gt.RenderKey(scene, 0, (16, 16), 4, None, 0), tmp_path)
    assert gb.normals is None and gb.mask is None and gb.msaa is None
    assert set(read_exr(tmp_path / "crevices.exr")) == {"Z", "AO", "AO.var", "valid"}
    side = json.loads((tmp_path / "crevices.json").read_text())
    assert side["effects"] == {"normals": False, "msaa": None, "mask": []}
    for key in (*gt.SIDECAR_INPUTS, "render_seconds"):
        assert key in side
    assert side["resolution"] == [16, 16] and side["radius"] == 0.5


def test_terrain_mask_is_zero_exactly_on_terrain_pixels():
    terrain = get_scene("terrain", views=1)
    w, h = 32, 24
    gb = gt.render(gt.RenderKey(terrain, 0, (w, h), spp=2))
    assert gb.mask is not None and gb.normals is None and gb.msaa is None
    assert set(np.unique(gb.mask)) <= {0.0, 1.0}
    only = Scene(
        name="terrain-only",
        shapes=lambda: {"terrain": terrain.shapes()["terrain"]},
        views=terrain.views,
        radius=0.5,
    )
    ref = gt.render(gt.RenderKey(only, 0, (w, h), spp=1))
    is_terrain = (gb.valid > 0) & (ref.valid > 0) & np.isclose(gb.z, ref.z, rtol=1e-6)
    assert is_terrain.sum() > 0.2 * w * h and (~is_terrain & (gb.valid > 0)).sum() > 10
    np.testing.assert_array_equal(gb.mask == 0, is_terrain)


def test_msaa_samples_match_analytic_depth_on_a_plane():
    w, h = 24, 16
    for samples in (2, 4, 8):
        gb = gt.render(gt.RenderKey(plane_scene(msaa=samples), 0, (w, h), spp=1))
        assert gb.msaa is not None and gb.msaa.shape == (samples, h, w)
        for k, (sx, sy) in enumerate(MSAA_POSITIONS[samples]):
            expected = plane_z(TILTED, w, h, PLANE_POINT, PLANE_NORMAL, (sx / 16, sy / 16))
            np.testing.assert_allclose(gb.msaa[k], expected, rtol=1e-4)
        centre = plane_z(TILTED, w, h, PLANE_POINT, PLANE_NORMAL)
        np.testing.assert_allclose(gb.z, centre, rtol=1e-4)
        assert not np.allclose(gb.msaa[0], gb.msaa[1], rtol=1e-5)  # the plane is tilted


def test_thin_msaa_samples_differ_along_pole_edges():
    thin = get_scene("thin", views=1)
    w = h = 48
    gb = gt.render(gt.RenderKey(thin, 0, (w, h), spp=2))
    assert gb.msaa is not None and gb.msaa.shape == (4, h, w)
    assert gb.normals is None and gb.mask is None
    finite = np.isfinite(gb.msaa).all(0)
    spread = np.where(finite, gb.msaa.max(0) - gb.msaa.min(0), 0.0)
    edges = spread > 0.1  # a pole or slat in front of the wall: tens of cm of depth
    assert edges.sum() > 20
    # each such pixel sits on a depth discontinuity of the pixel-centre Z buffer
    zp = np.pad(gb.z, 1, mode="edge")
    jump = np.zeros_like(gb.z, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            jump |= np.abs(zp[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] - gb.z) > 0.05
    # (most: a pole thinner than a pixel can fall between the pixel centres)
    assert jump[edges].mean() > 0.7
    # away from edges (smooth wall/floor) the samples agree closely
    smooth = finite & ~jump
    assert smooth.sum() > 0.3 * w * h
    assert np.median(spread[smooth]) < 0.05


def test_detail_depth_from_base_normals_from_displaced_copy():
    detail = get_scene("detail", views=1)
    w = h = 32
    gb = gt.render(gt.RenderKey(detail, 0, (w, h), spp=4))
    assert gb.normals is not None and gb.mask is None and gb.msaa is None
    base = Scene(
        name="detail-base",
        shapes=detail.depth_shapes,
        views=detail.views,
        radius=detail.radius,
        normals=True,
    )
    ref = gt.render(gt.RenderKey(base, 0, (w, h), spp=1))
    np.testing.assert_array_equal(gb.z, ref.z)  # Z comes from the smooth base surfaces
    valid = gb.valid > 0
    np.testing.assert_allclose(np.linalg.norm(gb.normals[:, valid], axis=0), 1.0, atol=1e-4)
    # face the viewer, up to shading normals on steep detail seen at grazing angles
    assert (gb.normals[2, valid] < 0).mean() > 0.95
    dots = np.sum(gb.normals * ref.normals, axis=0)[valid]
    assert (dots < 0.99).sum() > 10  # the normal buffer carries the detail
    assert np.median(dots) > 0.9  # ...around the base surface's normal


def test_cornell_box_and_multiview_stems(tmp_path):
    scene = get_scene("cornell-box", views=2)
    gb = gt.render_cached(gt.RenderKey(scene, 1, (12, 12), 4, None, 0), tmp_path)
    assert (gb.valid > 0).mean() > 0.5
    assert os.path.isfile(tmp_path / "cornell-box.view1.exr")
    assert os.path.isfile(tmp_path / "cornell-box.view1.json")
    assert not os.path.exists(tmp_path / "cornell-box.exr")


# ---------------------------------------------------------------------------------- cache
def _box_scene(x: float) -> Scene:
    def shapes():
        return {
            "floor": quad((0.0, 0.0, 0.0), (0.0, 0.0, 5.0), (5.0, 0.0, 0.0)),
            "box": box((x, 0.25, 0.0), (0.5, 0.5, 0.5)),
        }

    view = View(origin=(1.0, 1.5, -2.0), target=(0.0, 0.2, 0.0), fov=50.0)
    return Scene(name="boxy", shapes=shapes, views=(view,), radius=0.3)


def test_cache_reuses_and_rerenders(tmp_path):
    key = gt.RenderKey(_box_scene(0.0), 0, (8, 8), 4, None, 0)
    first = gt.render_cached(key, tmp_path)
    assert first.meta["cached"] is False
    second = gt.render_cached(key, tmp_path)
    assert second.meta["cached"] is True
    for name in ("z", "ao", "ao_var", "valid"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    changes = [
        dict(spp=8),
        dict(radius=0.2),
        dict(resolution=(8, 6)),
        dict(seed=1),
    ]
    for change in changes:
        gb = gt.render_cached(dataclasses.replace(key, **change), tmp_path)
        assert gb.meta["cached"] is False, change
        again = gt.render_cached(dataclasses.replace(key, **change), tmp_path)
        assert again.meta["cached"] is True, change
        gt.render_cached(key, tmp_path)  # back to the original inputs: re-rendered
    moved_key = dataclasses.replace(key, scene=_box_scene(0.1))  # same name, other content
    moved = gt.render_cached(moved_key, tmp_path)
    assert moved.meta["cached"] is False
    assert not np.array_equal(moved.z, first.z)
    # the explicit radius equal to the default is the same request
    same = gt.render_cached(dataclasses.replace(moved_key, radius=0.3), tmp_path)
    assert same.meta["cached"] is True
    leftovers = [p for p in os.listdir(tmp_path) if ".tmp" in p]
    assert leftovers == []


def test_interrupted_writes_are_not_trusted(tmp_path):
    scene = _box_scene(0.0)
    key = gt.RenderKey(scene, 0, (8, 8), 4, None, 0)
    exr, side = gt.cache_paths(scene, 0, tmp_path)

    # 1. only leftover temp files of an interrupted write: rendered from scratch
    (tmp_path / ".boxy.exr.abc.tmp.exr").write_bytes(b"partial")
    (tmp_path / ".boxy.json.abc.tmp.json").write_text("{}")
    assert gt.render_cached(key, tmp_path).meta["cached"] is False

    # 2. an EXR whose sidecar is missing (crash between the two renames)
    os.remove(side)
    assert gt.render_cached(key, tmp_path).meta["cached"] is False

    # 3. a truncated EXR next to a matching sidecar
    data = Path(exr).read_bytes()
    Path(exr).write_bytes(data[: len(data) // 2])
    assert gt.render_cached(key, tmp_path).meta["cached"] is False
    assert gt.render_cached(key, tmp_path).meta["cached"] is True

    # 4. a complete EXR of another render under a sidecar that matches this request
    other = tmp_path / "other"
    gt.render_cached(dataclasses.replace(key, seed=9), other)
    shutil.copy(gt.cache_paths(scene, 0, other)[0], exr)
    gb = gt.render_cached(key, tmp_path)
    assert gb.meta["cached"] is False
    ref = gt.render(key)
    np.testing.assert_array_equal(gb.ao, ref.ao)

    # 5. a sidecar but no EXR
    os.remove(exr)
    assert gt.render_cached(key, tmp_path).meta["cached"] is False

    # 6. a corrupt sidecar
    with open(side, "w") as f:
        f.write('{"scene": "boxy", ')
    assert gt.render_cached(key, tmp_path).meta["cached"] is False


# ------------------------------------------------------------------------------------ CLI
def test_cli_writes_exr_sidecar_and_preview(tmp_path, capsys):
    from fit.cli import render_main

    out = tmp_path / "gt"
    argv = [
        "--scene",
        "thin",
        "--resolution",
        "12x8",
        "--spp",
        "4",
        "--radius",
        "0.25",
        "--seed",
        "3",
        "--views",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert render_main(argv) == 0
    for k in (0, 1):
        for ext in ("exr", "json", "png"):
            assert (out / f"thin.view{k}.{ext}").is_file()
    channels = read_exr(out / "thin.view0.exr")
    assert set(channels) == {"Z", "AO", "AO.var", "valid", "MSAA.0", "MSAA.1", "MSAA.2", "MSAA.3"}
    assert channels["Z"].shape == (8, 12)
    side = json.loads((out / "thin.view1.json").read_text())
    assert side["spp"] == 4 and side["radius"] == 0.25 and side["seed"] == 3 and side["view"] == 1
    assert render_main(argv) == 0
    assert "cached" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv", [["--scene", "no-such-scene"], ["--views", "7"], ["--scene", "missing.xml"]]
)
def test_cli_failure_is_one_line_and_exit_code_1(argv, tmp_path, capsys):
    from fit.cli import render_main

    assert render_main([*argv, "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("hdao-render: error:")


def test_cli_help_explains_every_option(capsys):
    from fit.cli import render_main

    with pytest.raises(SystemExit) as info:
        render_main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--scene", "--resolution", "--spp", "--radius", "--seed", "--views", "--out"):
        assert opt in text


# ------------------------------------------------------------------------- scalar variant
def test_scalar_variant_gives_the_same_numbers():
    """The scalar_rgb fallback (one ray at a time) shares the sampling: same AO, same Z."""
    code = (
        "import mitsuba as mi, numpy as np, sys, json\n"
        "mi.set_variant('scalar_rgb')\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "import tests.test_groundtruth as t\n"
        "from fit import groundtruth as gt\n"
        "gb = gt.render(gt.RenderKey(t.WALL, 0, (6, 5), spp=8, seed=2))\n"
        "print(json.dumps({'variant': gb.meta['variant'], 'ao': gb.ao.tolist(),"
        " 'z': gb.z.tolist()}))\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ)
    from fit import _mitsuba

    path = _mitsuba.configure_llvm()
    if path:
        env[_mitsuba.LLVM_ENV] = path
    res = subprocess.run(
        [sys.executable, "-c", code, root],
        capture_output=True,
        text=True,
        env=env,
        cwd=root,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    scalar = json.loads(res.stdout.strip().splitlines()[-1])
    assert scalar["variant"] == "scalar_rgb"
    vec = gt.render(gt.RenderKey(WALL, 0, (6, 5), spp=8, seed=2))
    np.testing.assert_allclose(np.array(scalar["z"]), vec.z, rtol=1e-5)
    np.testing.assert_array_equal(np.array(scalar["ao"], dtype=np.float32), vec.ao)
