"""Fitting every built-in scene against real (small) Mitsuba ground truth, and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("optimistix")

from fit.app import scene_problem  # noqa: E402
from fit.scenes import BUILTIN  # noqa: E402
from fit.solve import fit  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mitsuba")]  # renders and fits


@pytest.mark.parametrize("scene", BUILTIN)
def test_fit_beats_defaults_on_every_builtin_scene(scene, tmp_path_factory):
    cache = tmp_path_factory.getbasetemp() / "gt-cache"
    targets = scene_problem(scene, resolution=(32, 32), spp=64, views=1, cache=str(cache),
                            progress=False).targets
    t = targets[0]
    assert t.effects.normals == (scene == "detail")
    assert (t.mask is not None) == (scene == "terrain")
    res = fit(targets, [(1.0, 1.0)], quality=4, progress=False)
    assert res.ok, res.solver_result
    assert all(np.isfinite(v) for v in res.params.values())
    assert 0 < res.params["accept_radius"] < res.params["reject_radius"]
    assert res.params["intensity"] > 0
    assert res.mse_fitted < res.mse_default, (scene, res.mse_fitted, res.mse_default)


def test_cli_end_to_end_and_errors(tmp_path, capsys):
    from fit.cli import fit_main

    out = tmp_path / "fit"
    rc = fit_main(["--resolution", "24", "--spp", "32", "--kernel-scale", "1", "--no-progress",
                   "--views", "1",
                   "--out", str(out), "--cache", str(tmp_path / "cache")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "fitted (lm)" in text and "grid" in text and "default" in text
    params = json.loads((out / "params.json").read_text())
    assert params["mse_fitted"] <= params["mse_default"]
    assert params["scenes"] == ["crevices"] and params["resolution"] == [24, 24]
    assert (out / "report.png").exists() and (out / "run.json").exists()

    rc = fit_main(["--scene", "no-such-scene", "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "no-such-scene" in err[0]
    assert not (tmp_path / "bad").exists()
