"""The fit: identifiability on self-made targets, the grid baseline, params.json, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

jax = pytest.importorskip("jax")
pytest.importorskip("optimistix")

import hdao_diff.jax as hdj  # noqa: E402
from fit.objective import Target, hard_mse  # noqa: E402
from fit.solve import fit, grid_search, kernel_scale_candidates  # noqa: E402
from hdao_diff import DEFAULTS, Effects  # noqa: E402
from tests.helpers import scenes  # noqa: E402

pytestmark = pytest.mark.slow  # fits

KS = (1.5, 1.5)
TRUE = {"reject_radius": 0.35, "accept_radius": 0.004, "intensity": 3.0}


def _target(name, z, params, **kw):
    ao = np.asarray(hdj.hdao(z, **params, quality=4, kernel_scale=KS, **kw), np.float32)
    w = np.isfinite(z).astype(np.float32)
    return Target(z.astype(np.float32), ao, w, effects=Effects(normals="normals" in kw), **kw)


@pytest.fixture(scope="module")
def two_views():
    a = scenes.sphere_on_floor(32, 32)
    b = scenes.random_field(32, 32, seed=3)
    return [_target("sphere", a, TRUE), _target("field", b, TRUE)]


class TestIdentifiability:
    # Hard HDAO is piecewise constant in the radii: any reject above the largest depth step and
    # any accept inside the gap between two depth differences give the same image, so the
    # parameters are identifiable only up to that equivalence. The test therefore asks for the
    # target image itself (hard MSE below 1e-4, from a default-parameter MSE ~100x larger) and
    # for the intensity, which scales every occluded pixel and is pinned to 15%.
    @pytest.mark.parametrize("n_views", [1, 2])
    def test_recovers_self_made_target(self, two_views, n_views):
        targets = two_views[:n_views]
        res = fit(targets, [KS], quality=4, coarse=False)  # from the defaults
        assert res.ok, res.solver_result
        assert res.mse_default > 1e-3
        assert res.mse_fitted < 1e-4, (res.params, res.mse_fitted)
        assert res.mse_fitted < res.mse_default / 20
        assert abs(res.params["intensity"] / TRUE["intensity"] - 1) < 0.15
        assert 0 < res.params["accept_radius"] < res.params["reject_radius"]
        assert all(np.isfinite(v) for v in res.params.values())

    def test_normals_params_are_fitted_and_valid(self):
        z = scenes.sphere_on_floor(24, 24)
        n = scenes.normals_from_depth(z)
        truth = {**TRUE, "normal_scale": 0.05, "accept_angle": 0.9}
        t = _target("n", z, truth, normals=n)
        res = fit([t], [KS], quality=2)
        assert set(res.params) == {*TRUE, "normal_scale", "accept_angle"}
        assert res.mse_fitted <= res.mse_default
        assert -1 < res.params["accept_angle"] < 1 and res.params["normal_scale"] > 0


def test_grid_and_gradient_fit_agree(two_views):
    t = two_views[:1]
    g = grid_search(t, KS, quality=4)
    res = fit(t, [KS], quality=4)
    # both reach (nearly) the target; gradient fit within a few percent of the grid's MSE, or
    # both essentially exact
    assert res.mse_fitted <= g.mse * 1.05 + 2e-5
    assert g.evaluations == 6 * 10**3
    assert res.evaluations < 0.2 * g.evaluations


def test_kernel_scale_candidates_follow_projected_radius():
    c = kernel_scale_candidates(30.0, 4, 256)
    assert len(c) == 3 and c[1][0] == pytest.approx(30.0 / 7.5, rel=1e-3)
    assert [s for s, _ in c] == sorted(s for s, _ in c)
    assert len(kernel_scale_candidates(None, 4, 256)) == 3


def test_params_json_round_trips_into_operator(two_views, tmp_path):
    from fit.app import fit_targets
    from hdao_diff._params_file import load_params

    out = tmp_path / "fit"
    params = fit_targets(two_views[:1], [None], [{}], scenes=["synthetic"], kernel_scale=KS,
                         grid=False, out=str(out), progress=False, echo=lambda *_: None)
    loaded = load_params(out / "params.json")
    assert loaded["kernel_scale"] == list(KS) and loaded["quality"] == 4
    on_disk = json.loads((out / "params.json").read_text())
    assert on_disk["mse_fitted"] == pytest.approx(params["mse_fitted"])
    t = two_views[0]
    p = {k: loaded[k] for k in ("reject_radius", "accept_radius", "intensity")}
    mse = hard_mse([t], p, tuple(loaded["kernel_scale"]), loaded["quality"])[0]
    assert mse == pytest.approx(params["mse_fitted"], rel=1e-4, abs=1e-9)
    assert (out / "report.png").stat().st_size > 1000


def test_defaults_are_the_samples():
    assert DEFAULTS["reject_radius"] == 0.070 and DEFAULTS["intensity"] == 2.14
