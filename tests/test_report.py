"""The fit report: large views' panels and SSIM area-averaged to at most `PANEL_SIDE` a side
(small views kept as they are), the MSE and PSNR over the full image, SSIM equal to kornia's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fit.objective import Target
from fit.report import (
    PANEL_SIDE,
    Panel,
    downsample,
    evaluate,
    metrics,
    panel_factor,
    panel_shape,
    panel_sizes,
    save_report_png,
    ssim_map,
)

KS = (2.0, 2.0)
PARAMS = {"reject_radius": 0.5, "accept_radius": 0.01, "intensity": 2.0}


def _target(h, w, seed=0, sky=False):
    """A bumpy depth with a reference AO near HDAO's, a strip of sky where asked."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    z = (3.0 + 0.4 * np.sin(x / 7.0) * np.cos(y / 5.0)).astype(np.float32)
    ao = np.clip(0.6 + 0.3 * np.sin(x / 11.0 + y / 13.0) + 0.05 * rng.standard_normal((h, w)),
                 0, 1).astype(np.float32)
    if sky:
        z[:, : w // 5] = np.inf
    weight = np.isfinite(z).astype(np.float32)
    return Target(z=z, ao=ao, weight=weight)


def test_panel_size_is_at_most_panel_side_by_a_whole_factor():
    assert panel_shape((1080, 1920)) == (270, 480) and panel_factor((1080, 1920)) == 4
    assert panel_shape((2160, 3840)) == (270, 480) and panel_factor((2160, 3840)) == 8
    assert panel_shape((701, 1000)) == (351, 500)  # the edge block holds what is left
    for shape in ((128, 128), (PANEL_SIDE, 300), (64, PANEL_SIDE)):
        assert panel_factor(shape) == 1 and panel_shape(shape) == shape
    assert panel_factor((PANEL_SIDE + 1, 10)) == 2


def test_downsample_is_the_area_average_of_each_block():
    rng = np.random.default_rng(1)
    img = rng.random((11, 14)).astype(np.float32)
    img[0, 0] = np.nan  # not finite: left out of its block's average
    where = rng.random((11, 14)) > 0.3
    where[8:, 12:] = False  # a block with no pixel in `where`: NaN
    for mask in (None, where):
        got = downsample(img, 4, mask)
        assert got.shape == (3, 4) and got.dtype == np.float32
        ok = np.isfinite(img) & (True if mask is None else mask)
        for i in range(3):
            for j in range(4):
                block = img[4 * i : 4 * i + 4, 4 * j : 4 * j + 4]
                sel = ok[4 * i : 4 * i + 4, 4 * j : 4 * j + 4]
                want = block[sel].mean() if sel.any() else np.nan
                np.testing.assert_allclose(got[i, j], want, rtol=1e-6, equal_nan=True)
    assert np.isnan(downsample(img, 4, where)[2, 3])


def test_a_small_view_is_not_downsampled():
    img = np.random.default_rng(2).random((40, 60)).astype(np.float32)
    np.testing.assert_array_equal(downsample(img, 1), img)
    t = _target(48, 64)
    (p,), m = evaluate([t], PARAMS, KS, 4, panels=True)
    (full,), m_full = evaluate([t], PARAMS, KS, 4)
    assert isinstance(p, Panel) and p.factor == 1 and p.ao.shape == (48, 64)
    np.testing.assert_array_equal(p.ao, full)
    np.testing.assert_array_equal(p.err, np.abs(full - t.ao))
    assert m == m_full and panel_sizes([t]) == ""


def test_a_large_view_panel_is_downsampled_and_its_mse_exact():
    t = _target(600, 1100, sky=True)  # factor 3: a 200x367 panel, the last column partial
    (p,), m = evaluate([t], PARAMS, KS, 4, panels=True)
    (full,), _ = evaluate([t], PARAMS, KS, 4)
    counted = np.asarray(t.counted)
    assert p.factor == 3 and p.ao.shape == p.err.shape == panel_shape(t.shape) == (200, 367)
    np.testing.assert_array_equal(p.ao, downsample(full, 3))
    np.testing.assert_array_equal(p.err, downsample(np.abs(full - t.ao), 3, counted))
    assert np.isnan(p.err[:, 0]).all()  # sky: no error to show
    exact = float(np.mean((full - t.ao)[counted].astype(np.float64) ** 2))
    assert p.mse == m["mse"] == exact
    assert m["psnr"] == 10.0 * math.log10(1.0 / exact)
    small_counted = downsample(counted, 3) >= 0.5
    ssim = ssim_map(downsample(full, 3), downsample(t.ao, 3))[small_counted].mean()
    assert m["ssim"] == pytest.approx(float(ssim), rel=1e-12)
    assert panel_sizes([t]) == "367x200 of 1100x600 in 3x3 blocks"


def test_ssim_equals_kornias():
    torch = pytest.importorskip("torch")
    kornia = pytest.importorskip("kornia")
    rng = np.random.default_rng(3)
    for shape in ((37, 53), (6, 9)):
        a = rng.random(shape).astype(np.float32)
        b = np.clip(0.6 * a + 0.4 * rng.random(shape), 0, 1).astype(np.float32)
        want = kornia.metrics.ssim(torch.from_numpy(a)[None, None],
                                   torch.from_numpy(b)[None, None], 11, max_val=1.0)
        # kornia filters in float32, this in float64
        np.testing.assert_allclose(ssim_map(a, b), want[0, 0].numpy(), atol=1e-5)
    assert np.allclose(ssim_map(a, a), 1.0)


def test_metrics_of_a_small_view_take_ssim_over_the_full_image():
    t = _target(40, 50, sky=True)
    ao = (0.5 * np.asarray(t.ao)).astype(np.float32)
    m = metrics(t, ao)
    counted = np.asarray(t.counted)
    assert m["ssim"] == pytest.approx(float(ssim_map(ao, t.ao)[counted].mean()), rel=1e-12)
    assert m["mse"] == float(np.mean((ao - t.ao)[counted].astype(np.float64) ** 2))


def test_report_png_of_a_large_view(tmp_path):
    pytest.importorskip("matplotlib")
    t = _target(600, 1100)
    (d,), _ = evaluate([t], PARAMS, KS, 4, panels=True)
    (f,), _ = evaluate([t], {**PARAMS, "intensity": 1.0}, KS, 4, panels=True)
    save_report_png(tmp_path / "report.png", [t], [d], [f], ["v"], title="t")
    assert (tmp_path / "report.png").stat().st_size > 1000
