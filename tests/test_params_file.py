"""The params.json format that hdao-fit writes and the modules load: validation with named
errors, the round trip through a file and a module, and the kernel scale's rescaling between
resolutions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hdao_diff import (
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    ParameterError,
    default_kernel_scale,
    load_params,
    rescale_kernel_scale,
    save_params,
)
from hdao_diff._params_file import REPORT_KEYS, load_report
from tests.helpers.modules import SOFT, batch, params_dict

torch = pytest.importorskip("torch")
import hdao_diff.torch as hdt  # noqa: E402


def test_bad_params_files(tmp_path):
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



def test_from_to_params(tmp_path):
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


def test_rescale_function():
    assert rescale_kernel_scale([1.5, 1.5], [256, 192], [512, 384]) == (3.0, 3.0)
    assert rescale_kernel_scale((1.0, 2.0), (16, 16), (32, 8)) == (2.0, 1.0)
    for w, h in ((640, 480), (300, 1000)):  # [1, 1] at 1024x768 is the shader's default
        assert rescale_kernel_scale((1, 1), (1024, 768), (w, h)) == pytest.approx(
            default_kernel_scale(w, h), rel=1e-15)


def test_nested_report_is_carried_through_unread(tmp_path):
    """The report is one object the loader does not read: entries it has never heard of (a new
    loss, nested values) load, come back as written (strict JSON: NaN as null) and change
    nothing about the parameters."""
    params = params_dict()
    report = {"mse_fitted": np.float32(0.01), "mse_grid": float("nan"),
              "mse_perceptual_fitted": 0.5, "extra": {"nested": [1, np.int64(2)]}}
    path = tmp_path / "params.json"
    save_params(path, params, report=report)
    raw = json.loads(path.read_text())
    assert set(raw) == set(REQUIRED_KEYS) | set(OPTIONAL_KEYS) | {"report"}
    assert raw["report"]["mse_grid"] is None and raw["report"]["extra"] == {"nested": [1, 2]}
    assert load_params(path) == load_params(params)
    assert load_report(path) == {"mse_fitted": pytest.approx(0.01), "mse_grid": None,
                                 "mse_perceptual_fitted": 0.5, "extra": {"nested": [1, 2]}}
    assert hdt.HDAO.from_params(path).to_params() == hdt.HDAO.from_params(params).to_params()
    # a params dict holding the report (what load + edit + save gives) keeps it
    save_params(path, {**load_params(path), "report": load_report(path)})
    assert load_report(path) == json.loads(json.dumps(raw["report"]))
    for bad in ([1, 2], "text", 3.0):
        with pytest.raises(ParameterError, match="report: expected a JSON object"):
            load_params({**params, "report": bad})


def test_files_with_top_level_report_keys_still_load(tmp_path):
    """Files written before the nested report hold its entries at the top level: they load,
    and `load_report` gathers them; written with `report=`, they move under it."""
    params = params_dict()
    old = {"mse_default": 0.02, "mse_fitted": 0.01, "loss": "srgb", "mse_srgb_fitted": 0.03,
           "scenes": ["sphere"], "solver_result": "successful"}
    assert set(old) <= set(REPORT_KEYS)
    path = tmp_path / "old.json"
    path.write_text(json.dumps({**params, **old}))
    assert load_params(path) == load_params(params)
    assert load_report(path) == old
    assert load_report(params) == {}
    save_params(path, {**params, **old}, report={"mse_fitted": 0.005})
    raw = json.loads(path.read_text())
    assert not set(raw) & set(REPORT_KEYS)
    assert raw["report"] == {**old, "mse_fitted": 0.005}

