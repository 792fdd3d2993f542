"""The accuracy-vs-time study end to end on its tiny configuration (one scene, two quality
levels, 32x32): the files it writes, and that the JSON holds what the table and plot show."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

# not importorskip("mitsuba"): importing it directly would load Dr.Jit before fit._mitsuba picks
# a usable libLLVM (every render goes through fit._mitsuba.mitsuba())
if importlib.util.find_spec("mitsuba") is None:
    pytest.skip("mitsuba is not installed", allow_module_level=True)
pytest.importorskip("optimistix")
pytest.importorskip("matplotlib")

from benchmarks import study  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mitsuba")]

JSON, MD, PNG = study.OUT_NAMES


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    out, cache = root / "docs", root / "cache"
    rc = study.main(["--tiny", "--out", str(out), "--cache", str(cache), "--no-progress"])
    assert rc == 0
    data = json.loads((out / JSON).read_text())
    return out, cache, data


def _tables(md: str) -> dict[str, list[dict[str, str]]]:
    """Markdown pipe tables by the heading above them: a list of {column: cell} per row."""
    tables: dict[str, list[dict[str, str]]] = {}
    heading = None
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## "):
            heading = line[3:].strip()
        if line.startswith("|") and heading is not None and heading not in tables:
            cells = lambda s: [c.strip() for c in s.strip().strip("|").split("|")]
            head = cells(line)
            assert set(lines[i + 1].replace("|", "")) == {"-"}, lines[i + 1]
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                row = cells(lines[i])
                assert len(row) == len(head), lines[i]
                rows.append(dict(zip(head, row, strict=True)))
                i += 1
            tables[heading] = rows
            continue
        i += 1
    return tables


def _same(cell: str, value) -> bool:
    """A 4-significant-digit table cell against the JSON's number (None shows as '-')."""
    if value is None:
        return cell == "-"
    return float(cell) == pytest.approx(float(value), rel=1e-3, abs=1e-12)


def _table(tables, start):
    (key,) = [k for k in tables if k.startswith(start)]
    return tables[key]


def test_writes_the_three_files_and_nothing_else(run):
    out, _, data = run
    assert sorted(p.name for p in out.iterdir()) == sorted(study.OUT_NAMES)
    from PIL import Image

    with Image.open(out / PNG) as im:
        im.verify()
    with Image.open(out / PNG) as im:
        assert im.format == "PNG" and im.size[0] > 600 and im.size[1] > 300
    assert data["config"]["tiny"] is True
    assert data["runtime_seconds"]["total"] >= data["runtime_seconds"]["fits"] > 0


def test_json_holds_one_fit_per_scene_and_quality(run):
    _, _, data = run
    rows = data["fits"]
    assert [(r["scene"], r["quality"]) for r in rows] == [("crevices", 1), ("crevices", 2)]
    times = {(t["effect"], t["quality"]): t for t in data["timing"]["entries"]}
    assert set(times) == {("depth", 1), ("depth", 2)}
    assert data["timing"]["resolution"] == [64, 36]
    for r in rows:
        assert r["ok"] and r["effect"] == "depth" and r["normals"] is False
        # the grid baseline at the fit's kernel scale, beside the fit
        assert r["mse_fitted"] <= 1.005 * r["mse_grid"], (r["mse_fitted"], r["mse_grid"])
        assert r["fit_over_grid"] == pytest.approx(r["mse_fitted"] / r["mse_grid"])
        assert r["evaluations"] <= 0.05 * r["evaluations_grid"]
        assert 0 < r["mse_fitted"] and -1 <= r["ssim_fitted"] <= 1
        t = times[("depth", r["quality"])]
        assert r["hard_ms"] == t["hard_ms"] and r["soft_ms"] == t["soft_ms"]
        assert t["hard_ms"] == pytest.approx(float(np.median(t["hard_runs_ms"])))
        assert len(t["soft_runs_ms"]) == data["timing"]["repeats"] == 2
        assert all(v > 0 for v in t["hard_runs_ms"] + t["soft_runs_ms"])
    per = data["summary"]["per_quality"]
    assert [p["quality"] for p in per] == [1, 2]
    assert per[-1]["hard_time_share"] == 1.0
    assert per[0]["mse_fitted_mean"] == rows[0]["mse_fitted"]
    assert per[0]["mse_grid_mean"] == rows[0]["mse_grid"]


def test_fitted_error_is_reproduced_from_the_cached_ground_truth(run):
    """The JSON's MSE is what the op gives with the JSON's parameters on the cached render."""
    from fit import groundtruth
    from fit.app import scene_effects
    from fit.objective import hard_mse, target_from_gbuffer
    from fit.scenes import get_scene

    _, cache, data = run
    cfg = data["config"]
    scene = get_scene("crevices", views=1)
    folder = study.cache_dir(str(cache), cfg["resolution"], cfg["spp"], cfg["seed"])
    key = groundtruth.RenderKey(scene, 0, cfg["resolution"], cfg["spp"], None, cfg["seed"])
    gb = groundtruth.load_cached(key, folder)
    assert gb is not None
    t = target_from_gbuffer(gb, scene_effects(scene), "crevices")
    for r in data["fits"]:
        (mse,) = hard_mse([t], r["params"], tuple(r["kernel_scale"]), r["quality"])
        assert mse == pytest.approx(r["mse_fitted"], rel=1e-5)
        (mse,) = hard_mse([t], r["params_grid"], tuple(r["kernel_scale"]), r["quality"])
        assert mse == pytest.approx(r["mse_grid"], rel=1e-5)
        var = float(np.mean(gb.ao_var[np.asarray(t.counted)], dtype=np.float64))
        assert r["gt_mean_var"] == pytest.approx(var)


def test_groundtruth_noise_curve(run):
    _, _, data = run
    gt = data["groundtruth"]
    assert [e["spp"] for e in gt["entries"]] == [16, 64]
    assert gt["reference"]["spp"] == 256 and gt["reference"]["seed"] != gt["seed"]
    lo, hi = gt["entries"]
    # the estimator's standard error falls as 1/sqrt(spp): 4x the samples, about half the error
    assert hi["sqrt_mean_var"] < lo["sqrt_mean_var"]
    assert 0.35 < hi["sqrt_mean_var"] / lo["sqrt_mean_var"] < 0.65
    for e in gt["entries"]:
        assert e["rms_vs_reference"] > 0 and e["render_seconds"] >= 0
        # independent estimates: the RMS difference matches both standard errors combined
        assert 0.5 < e["rms_vs_reference"] / e["rms_expected"] < 1.5


def test_markdown_rows_equal_the_json(run):
    out, _, data = run
    tables = _tables((out / MD).read_text())
    fits = _table(tables, "Fitted error")
    assert len(fits) == len(data["fits"])
    columns = {
        "quality": "quality", "MSE default": "mse_default", "MSE fitted": "mse_fitted",
        "MSE grid": "mse_grid", "fit/grid": "fit_over_grid", "grid s": "grid_seconds",
        "SSIM default": "ssim_default", "SSIM fitted": "ssim_fitted", "GT var": "gt_mean_var",
        "hard ms": "hard_ms", "soft ms": "soft_ms", "fit s": "fit_seconds",
    }
    for row, r in zip(fits, data["fits"], strict=True):
        assert row["scene"] == r["label"] and row["effects"] == r["effect"]
        assert row["normals"] == ("yes" if r["normals"] else "no")
        assert _same(row["kernel scale"], r["kernel_scale"][0])
        for col, key in columns.items():
            assert _same(row[col], r[key]), (col, row[col], r[key])

    summary = _table(tables, "Mean over scenes")
    columns = {
        "quality": "quality", "lines": "lines", "MSE default": "mse_default_mean",
        "MSE fitted": "mse_fitted_mean", "MSE grid": "mse_grid_mean",
        "SSIM fitted": "ssim_fitted_mean",
        "gain share": "gain_share", "hard ms": "hard_ms_mean", "soft ms": "soft_ms_mean",
        "time share": "hard_time_share",
    }
    for row, p in zip(summary, data["summary"]["per_quality"], strict=True):
        for col, key in columns.items():
            assert _same(row[col], p[key]), (col, row[col], p[key])

    timing = _table(tables, "Frame time")
    assert len(timing) == len(data["timing"]["entries"])
    for row, t in zip(timing, data["timing"]["entries"], strict=True):
        assert row["effects"] == t["effect"]
        for col, key in {"quality": "quality", "hard ms": "hard_ms", "soft ms": "soft_ms",
                         "first call hard s": "hard_first_call_s",
                         "first call soft s": "soft_first_call_s"}.items():
            assert _same(row[col], t[key]), (col, row[col], t[key])

    noise = _table(tables, "Ground truth")
    assert len(noise) == len(data["groundtruth"]["entries"])
    for row, e in zip(noise, data["groundtruth"]["entries"], strict=True):
        for col, key in {"spp": "spp", "RMS vs reference": "rms_vs_reference",
                         "expected RMS": "rms_expected", "sqrt(mean var)": "sqrt_mean_var",
                         "render s": "render_seconds"}.items():
            assert _same(row[col], e[key]), (col, row[col], e[key])
    assert data["summary"]["sentence"] in (out / MD).read_text()


def test_plot_draws_the_json(run, tmp_path):
    """Re-plot from the JSON on disk and read back what the axes draw."""
    _, _, data = run
    shown = study.plot(data, str(tmp_path / "again.png"))
    rows = sorted(data["fits"], key=lambda r: r["quality"])
    x = [r["hard_ms"] for r in rows]
    assert shown["error_vs_ms"] == {
        "crevices": {"x": x, "y": [r["mse_fitted"] for r in rows]},
        "crevices (grid)": {"x": x, "y": [r["mse_grid"] for r in rows]},
    }
    gt = data["groundtruth"]["entries"]
    spp = [float(e["spp"]) for e in gt]
    panel = shown["groundtruth_vs_spp"]
    assert panel == {
        "RMS vs 256-spp reference": {"x": spp, "y": [e["rms_vs_reference"] for e in gt]},
        "sqrt(mean AO.var)": {"x": spp, "y": [e["sqrt_mean_var"] for e in gt]},
        "render seconds": {"x": spp, "y": [e["render_seconds"] for e in gt]},
    }
    assert (tmp_path / "again.png").stat().st_size > 10_000


def _rows(mses, ms):
    return [{"quality": q, "mse_fitted": m, "mse_grid": m, "mse_default": 0.05,
             "ssim_fitted": 0.5,
             "hard_ms": t, "soft_ms": 2 * t} for q, m, t in zip((1, 2, 3, 4), mses, ms,
                                                                strict=True)]


def test_summary_picks_the_level_that_takes_most_of_the_gain():
    s = study.summarise(_rows([0.030, 0.012, 0.011, 0.010], [50, 60, 100, 200]), [1, 2, 3, 4])
    per = s["per_quality"]
    assert [p["gain_share"] for p in per] == pytest.approx([0.0, 0.9, 0.95, 1.0])
    assert [p["hard_time_share"] for p in per] == pytest.approx([0.25, 0.3, 0.5, 1.0])
    assert s["sentence"].startswith("Quality 2 reaches 90%") and "30%" in s["sentence"]
    # no level below the top reaches 75%: the one below the top is named as falling short
    s = study.summarise(_rows([0.030, 0.028, 0.025, 0.010], [50, 60, 100, 200]), [1, 2, 3, 4])
    assert s["sentence"].startswith("Quality 3 reaches only 25%")
    s = study.summarise(_rows([0.010, 0.012, 0.011, 0.010], [50, 60, 100, 200]), [1, 2, 3, 4])
    assert "does not lower" in s["sentence"] and "4.00x" in s["sentence"]


def test_upsample_nearest_keeps_values_and_sky():
    a = np.array([[1.0, np.inf], [3.0, 4.0]], np.float32)
    up = study.upsample_nearest(a, 4, 6)
    assert up.shape == (4, 6)
    assert np.array_equal(up[:2, :3], np.ones((2, 3))) and np.isinf(up[:2, 3:]).all()
    assert set(np.unique(up[np.isfinite(up)])) == {1.0, 3.0, 4.0}
    n = np.stack([a, a, a])
    assert study.upsample_nearest(n, 4, 6).shape == (3, 4, 6)


@pytest.mark.parametrize(
    "argv, word",
    [(["--scenes", "no-such-scene"], "no-such-scene"), (["--qualities", "5"], "qualities"),
     (["--noise-spp", "1"], "noise_spp")],
)
def test_bad_options_are_one_line_errors(argv, word, capsys, tmp_path):
    rc = study.main([*argv, "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and word in err[0]
    assert not (tmp_path / "o").exists()


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit) as e:
        study.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--scenes", "--resolution", "--qualities", "--spp", "--noise-spp", "--cache",
                "--out", "--tiny"):
        assert opt in text
