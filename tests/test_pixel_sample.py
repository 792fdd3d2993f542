"""The pixel budget: the seeded, stratified, nested sample, its mean estimate and standard
error, and ground truth traced at sampled pixels only (exact against a full render, cached)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fit import groundtruth as gt
from fit._render import check_pixels, trace_ao
from fit._tracer import Tracer
from fit.pixel_sample import DEFAULT_SEGMENT, estimate_mean, sample_pixels
from fit.scenes import get_scene
from hdao_diff._errors import DTypeError, NonFiniteError, ParameterError, ShapeError

#: Seeds of the brute-force standard-error check, and how far the reported SE may sit from
#: the spread over them (the SE is itself estimated from one sample per seed).
SE_SEEDS = 120
SE_RATIO = (0.75, 1.35)

# --------------------------------------------------------------------------------- helpers
def holey_valid(h: int = 96, w: int = 128, seed: int = 0) -> np.ndarray:
    """Sky rows at the top, a masked block and scattered invalid pixels."""
    valid = np.ones((h, w), bool)
    valid[: h // 8] = False
    valid[h // 2 : h // 2 + h // 5, w // 4 : w // 2] = False
    valid &= np.random.default_rng(seed).random((h, w)) > 0.05
    return valid


def smooth_field(h: int, w: int, seed: int = 1) -> np.ndarray:
    """A spatially correlated, non-negative field (blurred noise, squared) plus a little
    pixel noise: neighbouring pixels strongly alike, as fit residuals are."""
    rng = np.random.default_rng(seed)
    k = 4
    a = rng.normal(size=(h + 2 * k, w + 2 * k))
    c = np.cumsum(a, 0)
    a = (c[2 * k :] - c[: -2 * k]) / (2 * k)
    c = np.cumsum(a, 1)
    a = (c[:, 2 * k :] - c[:, : -2 * k]) / (2 * k)
    return (5.0 * a) ** 2 + 0.2 * rng.random((h, w))


# ---------------------------------------------------------------------------------- sample
def test_sample_is_identical_across_runs_and_processes():
    valid = holey_valid()
    a = sample_pixels(valid, 1500, seed=7)
    b = sample_pixels(valid, 1500, seed=7)
    for name in ("pixels", "strata", "segments"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.pixels, sample_pixels(valid, 1500, seed=8).pixels)
    code = (
        "import sys, numpy as np\n"
        "from tests.test_pixel_sample import holey_valid\n"
        "from fit.pixel_sample import sample_pixels\n"
        "s = sample_pixels(holey_valid(), 1500, seed=7)\n"
        "sys.stdout.write(','.join(map(str, s.pixels.tolist())))\n"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout
    assert [int(x) for x in out.split(",")] == a.pixels.tolist()


def test_budgets_are_nested_and_exact():
    valid = holey_valid()
    previous = np.array([], np.int64)
    for budget in (1, 37, 300, 1000, 4321):
        s = sample_pixels(valid, budget, seed=3)
        assert len(s) == budget and s.record()["pixels_fitted"] == budget
        assert np.isin(previous, s.pixels).all(), budget
        previous = s.pixels
    everything = sample_pixels(valid, None, seed=3)
    np.testing.assert_array_equal(everything.pixels, np.flatnonzero(valid))
    np.testing.assert_array_equal(sample_pixels(valid, 10**9, seed=3).pixels,
                                  everything.pixels)


def test_never_draws_invalid_pixels_and_is_sorted():
    valid = holey_valid(seed=4)
    for seed in range(5):
        s = sample_pixels(valid, 2500, seed=seed)
        assert valid.reshape(-1)[s.pixels].all()
        assert np.all(np.diff(s.pixels) > 0)
    assert len(sample_pixels(np.zeros((8, 8), bool), 10)) == 0
    float_valid = valid.astype(np.float32)  # a G-buffer's valid channel
    np.testing.assert_array_equal(sample_pixels(float_valid, 900, 1).pixels,
                                  sample_pixels(valid, 900, 1).pixels)


def test_pixels_come_in_short_row_segments():
    h, w = 64, 160
    s = sample_pixels(np.ones((h, w), bool), 2000, seed=2)
    _, start, size = np.unique(s.segments, return_index=True, return_counts=True)
    assert size.max() <= DEFAULT_SEGMENT
    assert np.mean(size == DEFAULT_SEGMENT) > 0.8  # whole segments, bar row ends and the cut
    for a, n in zip(start, size, strict=True):
        run = s.pixels[a : a + n]
        assert len(set(run // w)) == 1  # one row
        assert np.all(np.diff(run) == 1)  # consecutive columns
    rows_hit = np.unique(s.pixels // w)
    assert len(rows_hit) > 0.8 * h  # spread over the rows, not a few whole rows
    assert len(sample_pixels(np.ones((h, w), bool), 2000, seed=2, segment=8).segments) == 2000


def test_every_stratum_gets_its_share():
    valid = np.ones((120, 200), bool)
    budget = 2000
    for seed in range(4):
        s = sample_pixels(valid, budget, seed=seed)
        counts = np.bincount(s.strata, minlength=len(s.stratum_pixels))
        share = budget * s.stratum_pixels / s.stratum_pixels.sum()
        # within about one segment of proportional: random segments miss by several
        assert np.abs(counts - share).max() <= 2 * DEFAULT_SEGMENT, seed
        assert len(s.stratum_pixels) > 100


def test_record_is_json_ready():
    s = sample_pixels(holey_valid(), 1234, seed=5, segment=8)
    rec = json.loads(json.dumps(s.record()))
    assert rec == {"pixels_fitted": 1234, "pixels_total": int(holey_valid().sum()), "seed": 5,
                   "segment": 8}
    again = sample_pixels(holey_valid(), rec["pixels_fitted"], rec["seed"],
                          segment=rec["segment"])
    np.testing.assert_array_equal(again.pixels, s.pixels)


# ---------------------------------------------------------------------------- estimation
def test_mean_of_every_pixel_is_exact_with_zero_se():
    valid = holey_valid()
    f = smooth_field(*valid.shape)
    est = estimate_mean(sample_pixels(valid, None, seed=1), f)
    assert est.value == pytest.approx(f[valid].mean(), rel=1e-12)
    assert est.se == 0.0


@pytest.mark.parametrize("budget", [1500, 4000])
def test_standard_error_matches_the_spread_over_seeds(budget):
    valid = holey_valid()
    f = smooth_field(*valid.shape)
    truth = f[valid].mean()
    values, ses, naive = [], [], []
    for seed in range(SE_SEEDS):
        s = sample_pixels(valid, budget, seed=seed)
        est = estimate_mean(s, s.take(f))
        values.append(est.value)
        ses.append(est.se)
        x = s.take(f)
        naive.append(x.std(ddof=1) / np.sqrt(len(x)))  # as if pixels were independent
    spread = np.std(values, ddof=1)
    reported = np.sqrt(np.mean(np.square(ses)))
    assert SE_RATIO[0] < reported / spread < SE_RATIO[1]
    assert np.mean(naive) < 0.8 * spread  # correlated pixels: a per-pixel SE is too small
    assert abs(np.mean(values) - truth) < 4 * spread / np.sqrt(SE_SEEDS)  # unbiased


def test_estimate_takes_an_image_or_values_at_the_sample():
    valid = holey_valid()
    f = smooth_field(*valid.shape)
    s = sample_pixels(valid, 800, seed=2)
    assert estimate_mean(s, f) == estimate_mean(s, f.reshape(-1)[s.pixels])
    assert np.isinf(estimate_mean(sample_pixels(valid, 3, seed=0), f).se)  # one segment


def test_bad_arguments_raise_typed_errors():
    valid = holey_valid()
    with pytest.raises(ShapeError, match="valid"):
        sample_pixels(valid[0], 10)
    with pytest.raises(DTypeError, match="valid"):
        sample_pixels(valid.astype(complex), 10)
    with pytest.raises(ParameterError, match="valid"):
        sample_pixels(valid * 2.0, 10)
    with pytest.raises(NonFiniteError, match="valid"):
        sample_pixels(np.full((4, 4), np.nan), 10)
    for name, kw in (("budget", {"budget": 0}), ("seed", {"budget": 5, "seed": -1}),
                     ("segment", {"budget": 5, "segment": 0}), ("budget", {"budget": 2.5})):
        with pytest.raises(ParameterError, match=name):
            sample_pixels(valid, **kw)
    s = sample_pixels(valid, 100)
    with pytest.raises(ShapeError, match="values"):
        estimate_mean(s, np.ones(99))
    with pytest.raises(NonFiniteError, match="values"):
        estimate_mean(s, np.full(100, np.nan))
    with pytest.raises(ShapeError, match="image"):
        s.take(np.ones((3, 3)))
    with pytest.raises(ParameterError, match="pixels"):
        check_pixels([0, 12], (4, 3))
    with pytest.raises(ParameterError, match="pixels"):
        check_pixels([-1], (4, 3))
    with pytest.raises(DTypeError, match="pixels"):
        check_pixels([0.5], (4, 3))
    with pytest.raises(ShapeError, match="pixels"):
        check_pixels(np.zeros((2, 2), int), (4, 3))
    with pytest.raises(ShapeError, match="pixels"):
        check_pixels(sample_pixels(np.ones((4, 4), bool), 3), (4, 3))
    np.testing.assert_array_equal(check_pixels([5, 1, 5], (4, 3)), [1, 5])


# ---------------------------------------------------------------- ground truth at a sample
RES, SPP, SEED = (40, 30), 16, 3


@pytest.mark.slow
@pytest.mark.xdist_group("mitsuba")
@pytest.mark.parametrize("name", ["crevices", "thin", "detail", "terrain"])
def test_sampled_ground_truth_equals_the_full_render_there(name):
    scene = get_scene(name, views=1)
    key = gt.RenderKey(scene, 0, RES, SPP, None, SEED)
    full = gt.render(key, progress=False)
    s = sample_pixels(full.valid > 0, 250, seed=1, segment=8)
    part = gt.render(key, progress=False, pixels=s)
    for name in ("z", "valid", "normals", "mask", "msaa"):  # the G-buffer stays whole
        a, b = getattr(full, name), getattr(part, name)
        assert (a is None and b is None) or np.array_equal(a, b), name
    for name in ("ao", "ao_var"):
        np.testing.assert_array_equal(getattr(part, name).reshape(-1)[s.pixels],
                                      getattr(full, name).reshape(-1)[s.pixels])
    elsewhere = (full.valid.reshape(-1) > 0) & ~np.isin(np.arange(full.ao.size), s.pixels)
    assert np.isnan(part.ao.reshape(-1)[elsewhere]).all()
    sky = full.valid == 0
    assert (part.ao[sky] == 1).all() and (part.ao_var[sky] == 0).all()
    assert part.meta["ao_traced"] == 250
    some = np.arange(0, RES[0] * RES[1], 7)  # sky included: 1 and 0 there
    idx, ao, var = trace_ao(key, some)
    np.testing.assert_array_equal(ao, full.ao.reshape(-1)[idx])
    np.testing.assert_array_equal(var, full.ao_var.reshape(-1)[idx])


@pytest.mark.slow
@pytest.mark.xdist_group("mitsuba")
def test_full_render_is_unchanged_without_pixels():
    scene = get_scene("crevices", views=1)
    a = gt.render(gt.RenderKey(scene, 0, (24, 16), 8, None, 0), progress=False)
    assert "ao_traced" not in a.meta and not np.isnan(a.ao).any()


class RayCounter:
    """Counts the AO rays the real tracer traces (wraps Tracer.occluded, changes nothing)."""

    def __init__(self, monkeypatch) -> None:
        self.rays = 0
        real = Tracer.occluded

        def counted(tracer, scene, o, d, maxt):
            self.rays += o.shape[1]
            return real(tracer, scene, o, d, maxt)

        monkeypatch.setattr(Tracer, "occluded", counted)

    def take(self) -> int:
        n, self.rays = self.rays, 0
        return n


@pytest.mark.slow
@pytest.mark.xdist_group("mitsuba")
def test_cache_traces_only_missing_pixels(tmp_path, monkeypatch):
    scene = get_scene("crevices", views=1)
    key = gt.RenderKey(scene, 0, RES, SPP, None, SEED)
    full = gt.render(key, progress=False)
    valid = full.valid > 0
    small, large = sample_pixels(valid, 200, seed=4), sample_pixels(valid, 700, seed=4)
    rays = RayCounter(monkeypatch)

    a = gt.render_cached(key, tmp_path, pixels=small)
    assert (a.meta["ao_traced"], a.meta["cached"], rays.take()) == (200, False, 200 * SPP)
    assert not os.path.exists(gt.cache_paths(scene, 0, tmp_path)[0])  # no full EXR yet
    b = gt.render_cached(key, tmp_path, pixels=small)
    assert (b.meta["ao_traced"], b.meta["cached"], rays.take()) == (0, True, 0)
    c = gt.render_cached(key, tmp_path, pixels=large)
    assert (c.meta["ao_traced"], c.meta["ao_pixels"], rays.take()) == (500, 700, 500 * SPP)
    np.testing.assert_array_equal(large.take(c.ao), large.take(full.ao))
    np.testing.assert_array_equal(large.take(c.ao_var), large.take(full.ao_var))
    np.testing.assert_array_equal(c.z, full.z)

    # a full render completes the store: only the pixels still missing
    d = gt.render_cached(key, tmp_path)
    assert rays.take() == (int(valid.sum()) - 700) * SPP
    for name in ("ao", "ao_var", "z", "valid"):
        np.testing.assert_array_equal(getattr(d, name), getattr(full, name))
    assert not any(os.path.exists(p) for p in gt.sparse_paths(scene, 0, tmp_path))
    side = json.loads(Path(gt.cache_paths(scene, 0, tmp_path)[1]).read_text())
    assert "ao_pixels" not in side and side["seed"] == SEED

    # ...which then serves any sample, tracing nothing
    e = gt.render_cached(key, tmp_path, pixels=large)
    assert (e.meta["cached"], e.meta["ao_traced"], rays.take()) == (True, 0, 0)

    # other inputs: nothing stored is trusted, everything requested is traced
    other = gt.render_cached(dataclasses.replace(key, seed=SEED + 1), tmp_path, pixels=small)
    assert (other.meta["ao_traced"], rays.take()) == (200, 200 * SPP)
    assert other.meta["seed"] == SEED + 1


@pytest.mark.slow
@pytest.mark.xdist_group("mitsuba")
def test_a_damaged_sparse_store_is_never_trusted(tmp_path, monkeypatch):
    scene = get_scene("crevices", views=1)
    key = gt.RenderKey(scene, 0, RES, SPP, None, SEED)
    first = gt.render_cached(key, tmp_path, pixels=np.arange(0, 1200, 3))
    _, npz_path, json_path = gt.sparse_paths(scene, 0, tmp_path)
    with open(npz_path, "r+b") as f:
        f.seek(-8, os.SEEK_END)
        f.write(b"\0" * 8)
    rays = RayCounter(monkeypatch)
    again = gt.render_cached(key, tmp_path, pixels=np.arange(0, 1200, 3))
    assert again.meta["ao_traced"] == first.meta["ao_traced"] > 0
    assert rays.take() == first.meta["ao_traced"] * SPP
    np.testing.assert_array_equal(again.ao, first.ao)
    side = json.loads(Path(json_path).read_text())
    side["spp"] = SPP + 1  # a sidecar naming other inputs
    with open(json_path, "w") as f:
        json.dump(side, f)
    one = np.flatnonzero(first.valid.reshape(-1) > 0)[:1]
    assert gt.render_cached(key, tmp_path, pixels=one).meta["ao_traced"] == 1


@pytest.mark.slow
@pytest.mark.xdist_group("mitsuba")
def test_render_sample_draws_unmasked_pixels_and_grows(tmp_path, monkeypatch):
    scene = get_scene("terrain", views=1)  # declares a mask
    key = gt.RenderKey(scene, 0, (64, 48), 8, None, 0)
    full = gt.render(key, progress=False)
    drawable = (full.valid > 0) & (full.mask > 0)
    assert 100 < drawable.sum() < (full.valid > 0).sum()
    rays = RayCounter(monkeypatch)
    gb, s = gt.render_sample(key, tmp_path, gt.PixelBudget(150, 2))
    assert drawable.reshape(-1)[s.pixels].all() and len(s) == 150
    assert rays.take() == 150 * 8 and gb.meta["ao_traced"] == 150
    np.testing.assert_array_equal(s.pixels, sample_pixels(drawable, 150, 2).pixels)
    np.testing.assert_array_equal(s.take(gb.ao), s.take(full.ao))
    np.testing.assert_array_equal(gb.z, full.z)
    gb2, s2 = gt.render_sample(key, tmp_path, gt.PixelBudget(300, 2))
    assert rays.take() == 150 * 8 and gb2.meta["ao_traced"] == 150  # the added pixels only
    np.testing.assert_array_equal(s2.take(gb2.ao_var), s2.take(full.ao_var))
    gb3, _ = gt.render_sample(key, tmp_path, gt.PixelBudget(300, 2))
    assert gb3.meta["cached"] and rays.take() == 0


@pytest.mark.slow
@pytest.mark.xdist_group("mitsuba")
def test_render_cli_traces_the_sample_and_records_it(tmp_path):
    from fit.cli import render_main

    args = ["--resolution", "48", "--spp", "8", "--out", str(tmp_path), "--no-progress"]
    assert render_main([*args, "--pixels", "300"]) == 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["samples"][0]["pixels_fitted"] == 300
    assert run["renders"][0]["ao_traced"] == 300
    # a larger budget traces only the pixels it adds, and the smaller sample's AO is unchanged
    assert render_main([*args, "--pixels", "500"]) == 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["renders"][0]["ao_traced"] == 200
    key = gt.RenderKey(get_scene("crevices"), 0, (48, 48), 8)
    full = gt.render(key)
    gb, sample = gt.render_sample(key, tmp_path, gt.PixelBudget(500), progress=False)
    np.testing.assert_array_equal(gb.ao.ravel()[sample.pixels], full.ao.ravel()[sample.pixels])
