"""Fitting every built-in scene and some scene files against real (small) Mitsuba ground truth,
checked against the grid baseline; and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("optimistix")

from fit.app import scene_problem  # noqa: E402
from fit.scenes import BUILTIN  # noqa: E402
from fit.solve import fit  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mitsuba")]  # renders and fits


#: Scene files the fit was not tuned on: a room corner with boxes, and pillars on stairs.
XML_SCENES = {name: Path(__file__).parent / "data" / "scenes" / f"{name}.xml"
              for name in ("corner", "stairs")}


#: The fit's hard MSE against the grid's, at most (the grid scored with the same loss at the
#: fit's kernel scale), and its evaluations against the grid's on three-parameter problems.
RATIO = 1.005
EVALUATIONS = 0.05


def _fit_and_grid(targets, radii, label):
    from fit.baseline import grid_search
    from fit.solve import kernel_scale_candidates

    width = targets[0].shape[1]
    candidates = kernel_scale_candidates(float(np.median(radii)), 4, width)
    res = fit(targets, candidates, quality=4, progress=False)
    assert res.ok, (label, res.solver_result)
    assert all(np.isfinite(v) for v in res.params.values())
    assert 0 < res.params["accept_radius"] < res.params["reject_radius"]
    g = grid_search(targets, res.kernel_scale, quality=4)
    assert res.mse_fitted <= RATIO * g.mse, (label, res.mse_fitted, g.mse, res.params, g.params)
    if len(res.params) == 3:
        assert res.evaluations <= EVALUATIONS * g.evaluations, (label, res.evaluations)
    return res


#: Where the fit is known to fall short of the grid at this size: thin's best reject radius at
#: 64x64 is a narrow dip (about 2% wide) that neither the scan's nor the polish's points land in.
SHORT = {"thin": "the grid's optimum is a narrow dip in the reject radius the fit misses"}


@pytest.mark.parametrize("scene", [
    pytest.param(s, marks=pytest.mark.xfail(strict=True, reason=SHORT[s])) if s in SHORT else s
    for s in [*BUILTIN, "detail (no normals)"]
])
def test_fit_matches_the_grid_on_every_builtin_scene(scene, tmp_path_factory):
    import dataclasses

    from fit.objective import Target

    cache = tmp_path_factory.getbasetemp() / "gt-cache"
    name = scene.split(" ")[0]
    p = scene_problem(name, resolution=(64, 64), spp=64, views=1, cache=str(cache),
                      progress=False)
    targets = p.targets
    assert targets[0].effects.normals == (name == "detail")
    assert (targets[0].mask is not None) == (name == "terrain")
    if scene != name:
        targets = [Target(z=t.z, ao=t.ao, weight=t.weight, normals=None, mask=t.mask,
                          effects=dataclasses.replace(t.effects, normals=False))
                   for t in targets]
    _fit_and_grid(targets, p.radii_px, scene)


@pytest.mark.parametrize("name", sorted(XML_SCENES))
def test_fit_matches_the_grid_on_scene_files(name, tmp_path):
    p = scene_problem(str(XML_SCENES[name]), resolution=(64, 64), spp=64, views=1,
                      cache=str(tmp_path / "cache"), progress=False)
    _fit_and_grid(p.targets, p.radii_px, name)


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
    assert params["mse_fitted"] <= RATIO * params["mse_grid"]
    assert params["loss"] == "linear" and params["mse_srgb_fitted"] > 0
    assert params["scenes"] == ["crevices"] and params["resolution"] == [24, 24]
    assert (out / "report.png").exists() and (out / "run.json").exists()

    rc = fit_main(["--scene", "no-such-scene", "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "no-such-scene" in err[0]
    assert not (tmp_path / "bad").exists()
