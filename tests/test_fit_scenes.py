"""Fitting every built-in scene and some scene files against real (small) Mitsuba ground truth,
checked against the grid baseline; and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("optimistix")

from fit.app import scene_problem  # noqa: E402
from fit.scenes import BUILTIN  # noqa: E402
from fit.solve import fit  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mitsuba")]  # renders and fits


#: Scene files the fit was not tuned on: a room corner with boxes, and pillars on stairs.
XML_SCENES = {
    "corner": """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="55"/>
    <transform name="to_world"><lookat origin="2.2, 1.6, -2.6" target="0, 0.4, 0" up="0, 1, 0"/>
    </transform></sensor>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>
    <scale value="3"/></transform></shape>
  <shape type="rectangle"><transform name="to_world"><scale value="3"/>
    <translate z="1.5"/></transform></shape>
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/>
    <scale value="3"/><translate x="-1.5"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale value="0.35"/>
    <translate x="-0.8" y="0.35" z="0.9"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale x="0.2" y="0.6" z="0.2"/>
    <rotate y="1" angle="30"/><translate x="0.4" y="0.6" z="0.3"/></transform></shape>
  <shape type="sphere"><point name="center" x="-0.2" y="0.25" z="-0.3"/>
    <float name="radius" value="0.25"/></shape>
</scene>
""",
    "stairs": """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0, 2.4, -3.4" target="0, 0.5, 0.4" up="0, 1, 0"/>
    </transform></sensor>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>
    <scale value="4"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale x="1.5" y="0.15" z="0.3"/>
    <translate y="0.15" z="0.2"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale x="1.5" y="0.3" z="0.3"/>
    <translate y="0.3" z="0.8"/></transform></shape>
  <shape type="cylinder"><point name="p0" x="-0.7" y="0" z="-0.5"/>
    <point name="p1" x="-0.7" y="1.2" z="-0.5"/><float name="radius" value="0.12"/></shape>
  <shape type="cylinder"><point name="p0" x="0.6" y="0" z="-0.4"/>
    <point name="p1" x="0.6" y="1.0" z="-0.4"/><float name="radius" value="0.18"/></shape>
</scene>
""",
}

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
    path = tmp_path / f"{name}.xml"
    path.write_text(XML_SCENES[name])
    p = scene_problem(str(path), resolution=(64, 64), spp=64, views=1,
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
