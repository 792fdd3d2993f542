"""The fit on self-made targets (whose optimum is known: zero error at the parameters that made
them): recovery, several starts against a second basin, the grid baseline, the sRGB loss,
standard errors and undetermined radii, params.json and the HLSL hand-off."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

jax = pytest.importorskip("jax")
pytest.importorskip("optimistix")

import hdao_diff.jax as hdj  # noqa: E402
from fit._options import LOSSES  # noqa: E402
from fit.baseline import grid_search, hard_scorer, intensity_scorer  # noqa: E402
from fit.hlsl import float_literal, hlsl_constants  # noqa: E402
from fit.objective import Target, encode, hard_mse, srgb  # noqa: E402
from fit.solve import fit, kernel_scale_candidates  # noqa: E402
from hdao_diff import Effects, ParameterError  # noqa: E402
from tests.helpers import scenes  # noqa: E402

pytestmark = pytest.mark.slow  # fits

KS = (1.5, 1.5)
TRUE = {"reject_radius": 0.35, "accept_radius": 0.004, "intensity": 3.0}
#: A target whose reject radius lies far above the sample's: from the defaults the soft
#: objective is flat in the reject radius, and the solver settles in the small-reject basin
#: (a larger intensity makes up for the missing occluders).
FAR_REJECT = {"reject_radius": 3.0, "accept_radius": 0.002, "intensity": 1.5}


def _target(z, params, noise=0.0, seed=0, quality=4, **kw):
    ao = np.asarray(hdj.hdao(z, **params, quality=quality, kernel_scale=KS, **kw), np.float32)
    if noise:
        ao = ao + np.random.default_rng(seed).normal(0.0, noise, ao.shape).astype(np.float32)
    w = np.isfinite(z).astype(np.float32)
    return Target(z.astype(np.float32), ao, w, effects=Effects(normals="normals" in kw), **kw)


@pytest.fixture(scope="module")
def two_views():
    a = scenes.sphere_on_floor(32, 32)
    b = scenes.random_field(32, 32, seed=3)
    return [_target(a, TRUE), _target(b, TRUE)]


class TestKnownOptimum:
    # Hard HDAO is piecewise constant in the radii: any reject above the largest depth step and
    # any accept inside the gap between two depth differences give the same image, so the
    # parameters are identifiable only up to that equivalence. The tests therefore ask for the
    # target image itself (the known optimum, zero error) and for the intensity, which scales
    # every occluded pixel.
    @pytest.mark.parametrize("n_views", [1, 2])
    def test_recovers_self_made_target(self, two_views, n_views):
        res = fit(two_views[:n_views], [KS], quality=4, progress=False)
        assert res.ok, res.solver_result
        assert res.mse_default > 1e-3
        assert res.mse_fitted < 1e-5, (res.params, res.mse_fitted)
        assert abs(res.params["intensity"] / TRUE["intensity"] - 1) < 0.02
        assert 0 < res.params["accept_radius"] < res.params["reject_radius"]

    def test_normals_params_reach_the_target(self):
        z = scenes.sphere_on_floor(24, 24)
        n = scenes.normals_from_depth(z)
        truth = {**TRUE, "normal_scale": 0.05, "accept_angle": 0.9}
        t = _target(z, truth, quality=2, normals=n)
        res = fit([t], [KS], quality=2, progress=False)
        assert set(res.params) == {*TRUE, "normal_scale", "accept_angle"}
        assert res.mse_default > 1e-3
        assert res.mse_fitted < 1e-6, (res.params, res.mse_fitted)
        assert -1 < res.params["accept_angle"] < 1 and res.params["normal_scale"] > 0


def test_several_starts_reach_the_global_basin_one_start_does_not():
    t = [_target(scenes.sphere_on_floor(32, 32), FAR_REJECT)]
    # no polish: the solver alone, from the defaults versus from the scan's best points
    one = fit(t, [KS], coarse=False, polish=0, progress=False)
    many = fit(t, [KS], polish=0, progress=False)
    assert one.params["reject_radius"] < 0.2 and one.mse_fitted > 1e-3, one.params
    assert many.mse_fitted < 1e-4 and many.mse_fitted < one.mse_fitted / 100, many.params
    assert len([s for s in many.searched if "start" in s]) > 1
    full = fit(t, [KS], progress=False)
    assert full.mse_fitted < 1e-6


def test_fit_matches_the_grid_with_a_twentieth_of_its_evaluations():
    # a noisy target, so the optimum is not an exact zero that both trivially reach
    z = scenes.random_field(48, 48, seed=5)
    t = [_target(z, TRUE, noise=0.03)]
    g = grid_search(t, KS, quality=4)
    res = fit(t, [KS], quality=4, progress=False)
    assert g.evaluations == 6 * 10**3
    assert res.mse_fitted <= 1.005 * g.mse, (res.mse_fitted, g.mse)
    assert res.evaluations <= 0.05 * g.evaluations


def test_a_diverged_start_does_not_fail_a_fit_won_elsewhere():
    # what the continuation records of a start that went non-finite in its first stage: a
    # stage without a point, the start's last result non_finite. The scan's points and the
    # other start still give a finite best point, so the fit is ok and reports that start.
    import math

    from fit.baseline import coarse_scan
    from fit.objective import depth_noise
    from fit.solve import Stage, _finish, _SolveState, _Start, start_params

    t = [_target(scenes.random_field(32, 32, seed=4), TRUE, noise=0.02)]
    names = list(TRUE)
    st = _SolveState(t, depth_noise(t))
    rows, errs = coarse_scan(t, names, KS, 4, start_params(names), "linear", st.noise)
    st.scales, st.scans, st.default_error = [KS], [(rows, errs)], float(errs[0])
    diverged = _Start(np.zeros(3, np.float32), stages=[Stage(0.3, 5, math.nan, math.nan,
                                                             "non_finite")], last="non_finite")
    kept = _Start(np.zeros(3, np.float32), last="nonlinear_max_steps_reached")
    st.starts = [diverged, kept]
    res = _finish(st, names, KS, 4, "lm", "linear", 0.05, polish=1)
    assert res.ok and all(math.isfinite(v) for v in res.params.values())
    assert res.mse_fitted <= float(np.nanmin(errs)) * (1 + 1e-6)
    assert res.solver_result == "nonlinear_max_steps_reached"
    st.starts = [diverged]
    assert _finish(st, names, KS, 4, "lm", "linear", 0.05, polish=0).ok  # the scan's point


def test_scorer_calls_pad_only_the_last_few_rows():
    from fit.baseline import CHUNK, _chunks

    assert _chunks(0) == [] and _chunks(1) == [1] and _chunks(3) == [4] and _chunks(5) == [8]
    assert _chunks(9) == [CHUNK] and _chunks(CHUNK) == [CHUNK]
    assert _chunks(2 * CHUNK + 3) == [CHUNK, CHUNK, 4]
    # rows score the same whatever call they fall in (to float32 rounding: XLA sums each
    # batch size's errors in its own order)
    t = [_target(scenes.random_field(24, 24, seed=2), TRUE, noise=0.02)]
    names = list(TRUE)
    rows = np.array([[TRUE[n] * (1.0 + 0.1 * k) for n in names] for k in range(CHUNK + 3)])
    score = hard_scorer(t, names, KS, 4)
    whole = score(rows)
    np.testing.assert_allclose(whole[CHUNK:], score(rows[CHUNK:]), rtol=1e-6)
    np.testing.assert_allclose(whole[:1], score(rows[:1]), rtol=1e-6)


@pytest.mark.parametrize("normals", [False, True])
@pytest.mark.parametrize("loss", ["linear", "srgb"])
def test_intensity_scorer_equals_a_call_per_intensity(normals, loss):
    # the grid scores every intensity of a row from one op call at intensity 1; the errors are
    # those of a call per intensity up to float32 rounding of AO = 1 - clip(i * S)
    z = scenes.random_field(24, 24, seed=7)
    kw = {"normals": scenes.normals_from_depth(z)} if normals else {}
    truth = {**TRUE, **({"normal_scale": 0.2, "accept_angle": 0.9} if normals else {})}
    t = [_target(z, truth, noise=0.02, **kw)]
    names = list(truth)
    radii = ("reject_radius", "accept_radius")
    rows = np.array([[truth[n] * (f if n in radii else 1.0) for n in names]
                     for f in (0.5, 1.0, 1.7)])
    intensities = np.array([0.3, 1.0, 2.5, 6.0])
    got = intensity_scorer(t, names, KS, 4, loss)(rows, intensities)
    plain = hard_scorer(t, names, KS, 4, loss)
    ii = names.index("intensity")
    for m, inten in enumerate(intensities):
        r = rows.copy()
        r[:, ii] = inten
        np.testing.assert_allclose(got[:, m], plain(r), rtol=1e-5, atol=1e-9)
    assert np.ptp(got, axis=1).min() > 1e-4  # the intensities matter: not one value repeated


@pytest.mark.parametrize("loss", LOSSES)
def test_every_loss_has_an_increasing_transfer(loss):
    x = np.linspace(0.0, 1.0, 11)
    assert np.all(np.diff(np.asarray(encode(x, loss, np))) > 0)


def test_a_loss_without_a_transfer_is_refused():
    with pytest.raises(ParameterError, match="loss: no transfer defined for 'l1'"):
        encode(np.zeros(3), "l1", np)


def test_srgb_loss():
    assert float(srgb(np.float64(0.0), np)) == 0.0
    assert float(srgb(np.float64(1.0), np)) == pytest.approx(1.0, abs=1e-12)
    assert float(srgb(np.float64(0.5), np)) == pytest.approx(0.7353569830524495, rel=1e-12)
    assert float(srgb(np.float64(0.002), np)) == pytest.approx(12.92 * 0.002, rel=1e-12)
    z = scenes.random_field(48, 48, seed=5)
    t = [_target(z, TRUE, noise=0.03)]
    (lin,) = hard_mse(t, TRUE, KS, 4)
    (enc,) = hard_mse(t, TRUE, KS, 4, loss="srgb")
    ao = np.asarray(hdj.hdao(t[0].z, **TRUE, quality=4, kernel_scale=KS), np.float64)
    want = np.mean((srgb(ao, np) - srgb(np.asarray(t[0].ao, np.float64), np)) ** 2)
    assert enc == pytest.approx(want, rel=1e-9) and enc != pytest.approx(lin, rel=0.05)
    g = grid_search(t, KS, quality=4, loss="srgb")
    res = fit(t, [KS], quality=4, loss="srgb", progress=False)
    assert res.loss == "srgb" and res.mse_fitted == pytest.approx(
        np.mean(hard_mse(t, res.params, KS, 4, loss="srgb")))
    assert res.mse_fitted <= 1.005 * g.mse, (res.mse_fitted, g.mse)


def test_standard_error_follows_the_noise():
    # Gauss-Newton's standard error scales with the residuals' deviation: twice the noise on
    # the same target, about twice the error; and the truth lies within a few of them
    z = scenes.random_field(48, 48, seed=7)
    res = [fit([_target(z, TRUE, noise=s, seed=1)], [KS], progress=False) for s in (0.02, 0.04)]
    e1, e2 = (r.stderr["intensity"] for r in res)
    assert e1 is not None and e2 is not None and 0 < e1 < e2
    assert 1.6 < e2 / e1 < 2.5, (e1, e2)
    assert abs(res[0].params["intensity"] - TRUE["intensity"]) < 5 * e1 + 0.02


def test_an_unpinned_reject_radius_is_undetermined_above_a_bound(tmp_path):
    # every depth step of the field is far below this reject radius: any larger one gives the
    # same image, so the data fixes only a lower bound
    z = scenes.random_field(32, 32, seed=3)
    t = [_target(z, {**TRUE, "reject_radius": 50.0})]
    res = fit(t, [KS], progress=False)
    und = res.undetermined["reject_radius"]
    assert und.side == "above" and und.bound <= 50.0 * 1.001
    assert res.stderr["reject_radius"] is None
    at_bound = {**res.params, "reject_radius": und.bound}
    (e,) = hard_mse(t, at_bound, KS, 4)
    assert e <= res.mse_fitted * 1.001 + 1e-9
    params = {**res.params, "quality": 4, "kernel_scale": list(KS), "resolution": [32, 32],
              "undetermined": {n: vars(u) for n, u in res.undetermined.items()}}
    text = hlsl_constants(params, ["synthetic"])
    line = next(ln for ln in text.splitlines() if "g_fHDAORejectRadius" in ln)
    assert "undetermined" in line and float_literal(und.bound) in line


def test_hlsl_float_literals_always_have_a_decimal_point():
    assert float_literal(2) == "2.0f" and float_literal(-3.0) == "-3.0f"
    assert float_literal(0.5) == "0.5f" and float_literal(1e-7) == "1.0e-07f"
    assert float_literal(2.5e-8) == "2.5e-08f" and float_literal(1e20) == "1.0e+20f"
    params = {"reject_radius": 2.0, "accept_radius": 1e-7, "intensity": 1.0, "quality": 4,
              "kernel_scale": [1.0, 2.0], "resolution": [64, 64]}
    text = hlsl_constants(params, ["synthetic"])
    literal = re.compile(r"^-?\d+\.\d*(e[-+]\d+)?f$")
    floats = re.findall(r"=\s*([^;]+);", text) + re.findall(r"float2\(([^,]+), ([^)]+)\)", text)
    flat = [v.strip() for f in floats for v in (f if isinstance(f, tuple) else (f,))]
    flat = [v for v in flat if not v.isdigit()]  # the quality is an int
    assert len(flat) == 7 and all(literal.match(v) for v in flat), flat


def test_kernel_scale_candidates_follow_projected_radius():
    c = kernel_scale_candidates(30.0, 4, 256)
    assert len(c) == 3 and c[1][0] == pytest.approx(30.0 / 7.5, rel=1e-3)
    assert [s for s, _ in c] == sorted(s for s, _ in c)
    assert len(kernel_scale_candidates(None, 4, 256)) == 3


def test_params_json_round_trips_into_operator(two_views, tmp_path):
    from fit.app import fit_targets
    from hdao_diff import load_params

    out = tmp_path / "fit"
    params = fit_targets(two_views[:1], [None], [{}], scenes=["synthetic"], kernel_scale=KS,
                         grid=False, out=str(out), progress=False, echo=lambda *_: None)
    loaded = load_params(out / "params.json")
    assert loaded["kernel_scale"] == list(KS) and loaded["quality"] == 4
    on_disk = json.loads((out / "params.json").read_text())
    assert on_disk["mse_fitted"] == pytest.approx(params["mse_fitted"])
    assert on_disk["loss"] == "linear" and set(on_disk["stderr"]) == set(TRUE)
    t = two_views[0]
    p = {k: loaded[k] for k in ("reject_radius", "accept_radius", "intensity")}
    mse = hard_mse([t], p, tuple(loaded["kernel_scale"]), loaded["quality"])[0]
    assert mse == pytest.approx(params["mse_fitted"], rel=1e-4, abs=1e-9)
    (srgb_mse,) = hard_mse([t], p, tuple(loaded["kernel_scale"]), 4, loss="srgb")
    assert on_disk["mse_srgb_fitted"] == pytest.approx(srgb_mse, rel=1e-4, abs=1e-9)
    assert (out / "report.png").stat().st_size > 1000
