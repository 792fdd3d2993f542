"""Own buffers (EXR in, constants out), the HLSL hand-off, and vmapped per-scene fits."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("optimistix")

import hdao_diff.jax as hdj  # noqa: E402
from fit.app import run_fit_buffers  # noqa: E402
from fit.baseline import hard_scorer, intensity_scorer  # noqa: E402
from fit.buffers import BufferError, load_view  # noqa: E402
from fit.exr import write_exr  # noqa: E402
from fit.hlsl import HLSL_NAMES, hlsl_constants  # noqa: E402
from fit.objective import Target  # noqa: E402
from fit.solve import fit, fit_many  # noqa: E402
from tests.helpers import scenes  # noqa: E402

NEAR, FAR = 0.5, 20.0
KS = (1.0, 1.0)
TRUE = {"reject_radius": 0.3, "accept_radius": 0.003, "intensity": 2.5}


def _scene(h=24, w=24):
    z = scenes.sphere_on_floor(h, w)
    z[:2, :5] = np.inf  # some sky
    n = scenes.normals_from_depth(np.where(np.isfinite(z), z, 3.0))
    return z, n


def _write(tmp_path, name, **channels):
    path = str(tmp_path / f"{name}.exr")
    write_exr(path, {k: np.ascontiguousarray(v, np.float32) for k, v in channels.items()})
    return path


def _reference(z, normals=None, mask=None):
    kw = {}
    if normals is not None:
        kw.update(normals=normals, normal_scale=0.05, accept_angle=0.95)
    if mask is not None:
        kw["mask"] = mask
    return np.asarray(hdj.hdao(z, **TRUE, quality=2, kernel_scale=KS, **kw))


@pytest.mark.slow  # fits
@pytest.mark.parametrize("kind", ["linear", "hardware", "reversed"])
def test_own_buffer_fit_all_encodings(tmp_path, kind):
    z, n = _scene()
    with_extras = kind == "hardware"
    mask = np.ones(z.shape, bool)
    mask[:, -4:] = False
    ao = _reference(z, n if with_extras else None, mask if with_extras else None)
    # the buffer holds what an engine stores: float32 depth in the chosen encoding
    d = _write(tmp_path, "depth", Z=scenes.encode_depth(z, kind, NEAR, FAR))
    r = _write(tmp_path, "ref", AO=ao)
    kw = {}
    if with_extras:
        kw["normals"] = [_write(tmp_path, "n", **{"N.X": n[0], "N.Y": n[1], "N.Z": n[2]})]
        kw["mask"] = [_write(tmp_path, "m", mask=mask.astype(np.float32))]
    out = tmp_path / "out"
    [params] = run_fit_buffers([d], [r], depth_kind=kind, near=NEAR, far=FAR, quality=2,
                               kernel_scale=KS, grid=False, out=str(out), progress=False,
                               echo=lambda *_: None, **kw)
    assert params["mse_fitted"] < params["mse_default"]
    assert ("normal_scale" in params) == with_extras
    text = (out / "hdao_constants.hlsl").read_text()
    assert "g_fHDAORejectRadius" in text and (out / "params.json").exists()


def test_channel_fallbacks_and_sky(tmp_path):
    z, n = _scene()
    d = _write(tmp_path, "d", Y=scenes.encode_depth(z, "reversed", NEAR, FAR))
    r = _write(tmp_path, "r", R=_reference(z))
    nn = _write(tmp_path, "n", R=n[0], G=n[1], B=n[2])
    t = load_view(d, r, normals=nn, depth_kind="reversed", near=NEAR, far=FAR)
    assert np.isinf(np.asarray(t.z)[:2, :5]).all()  # clear value 0 (reversed) is sky
    assert np.allclose(np.asarray(t.z)[5:], z[5:], rtol=2e-5)
    assert np.asarray(t.weight)[:2, :5].max() == 0
    assert t.effects.normals and np.allclose(np.asarray(t.normals), n, atol=1e-6)
    t2 = load_view(_write(tmp_path, "d2", depth=z), _write(tmp_path, "r2", occ=_reference(z)),
                   depth_channel="depth", reference_channel="occ")
    assert np.asarray(t2.z).shape == z.shape


def test_bad_buffers_are_one_clear_error(tmp_path):
    z, _ = _scene()
    d = _write(tmp_path, "d", Z=z)
    small = _write(tmp_path, "small", AO=np.ones((10, 12)))
    with pytest.raises(BufferError, match="does not match"):
        load_view(d, small)
    with pytest.raises(BufferError, match="no reference AO channel"):
        load_view(d, _write(tmp_path, "x", foo=np.ones(z.shape)))
    with pytest.raises(BufferError, match="needs --near and --far"):
        load_view(d, _write(tmp_path, "ok", AO=np.ones(z.shape)), depth_kind="hardware")
    with pytest.raises(BufferError, match=r"must lie in \[0, 1\]"):
        load_view(d, _write(tmp_path, "ok2", AO=np.ones(z.shape)), depth_kind="hardware",
                  near=NEAR, far=FAR)  # linear Z values in a hardware buffer
    with pytest.raises(BufferError, match="in pairs"):
        run_fit_buffers([d, d], [small], out=str(tmp_path / "o"))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("broken", ["z", "normals", "pixels"])
def test_scorers_check_their_targets_before_compiling(broken):
    """The fit's compiled calls skip the op's run-time checks: a target's arrays are checked
    when a scorer is made, with the op's own typed errors."""
    from hdao_diff import HDAOError

    z, n = _scene()
    t = dict(z=z, ao=np.ones(z.shape, np.float32), weight=np.ones(z.shape, np.float32),
             normals=n)
    if broken == "z":
        t["z"] = np.where(np.arange(z.size).reshape(z.shape) == 30, np.nan, z)
    elif broken == "normals":
        t["normals"] = np.where(np.arange(n.size).reshape(n.shape) == 7, np.inf, n)
    else:
        t.update(ao=np.ones(3, np.float32), weight=np.ones(3, np.float32),
                 pixels=np.asarray([5, 4, 9], np.int32))
    target = Target(**t)
    names = ("reject_radius", "accept_radius", "intensity")
    for make in (hard_scorer, intensity_scorer):
        with pytest.raises(HDAOError, match=f"^{broken}: expected"):
            make([target], names, KS, 1)


@pytest.mark.slow  # a fit in a fresh process
def test_cli_fit_keeps_its_compiled_solves_in_the_jax_cache(tmp_path):
    """A second hdao-fit reuses the first one's compiles: the solve (`one`) and the scorers
    (`score`) hold no host callback, which JAX's persistent cache would refuse to store."""
    z, _ = _scene(20, 22)
    d = _write(tmp_path, "d", Z=z)
    r = _write(tmp_path, "r", AO=_reference(z))
    argv = ["--depth", d, "--reference", r, "--quality", "1", "--kernel-scale", "1",
            "--no-grid", "--no-progress", "--out", str(tmp_path / "o"),
            "--cache", str(tmp_path / "c")]
    code = "import sys; from fit.cli import fit_main; sys.exit(fit_main(sys.argv[1:]))"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run([sys.executable, "-c", code, *argv], cwd=root, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    kept = {f.split("-")[0] for f in os.listdir(tmp_path / "c" / "jax")}
    assert {"jit_one", "jit_score"} <= kept, sorted(kept)


def test_cli_own_buffers_errors_are_one_line(tmp_path, capsys):
    from fit.cli import fit_main

    z, _ = _scene()
    d = _write(tmp_path, "d", Z=z)
    rc = fit_main(["--depth", d, "--reference", str(tmp_path / "missing.exr"),
                   "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "missing.exr" in err[0]


def test_hlsl_parses_as_five_constants_and_scale_formula():
    params = {**TRUE, "quality": 4, "kernel_scale": [2.0, 1.5], "resolution": [256, 192],
              "mse_fitted": 0.001, "mse_default": 0.01}
    text = hlsl_constants(params, ["crevices"])
    consts = dict(re.findall(r"static const float (\w+) = ([-0-9.e+]+)f;", text))
    assert set(consts) == set(HLSL_NAMES.values())
    assert float(consts["g_fHDAORejectRadius"]) == pytest.approx(0.3)
    assert float(consts["g_fHDAOIntensity"]) == pytest.approx(2.5)
    m = re.search(r"return f2RTSize \* float2\(([-0-9.e+]+)f, ([-0-9.e+]+)f\);", text)
    kx, ky = float(m.group(1)), float(m.group(2))
    # the formula reproduces the fitted scale at the fitted size and scales linearly
    assert kx * 256 == pytest.approx(2.0) and ky * 192 == pytest.approx(1.5)
    assert kx * 512 == pytest.approx(4.0)
    assert "crevices" in text and "256x192" in text


@pytest.mark.slow  # fits
def test_vmapped_per_scene_equals_sequential():
    def target(z, p):
        ao = np.asarray(hdj.hdao(z, **p, quality=2, kernel_scale=KS), np.float32)
        return Target(z.astype(np.float32), ao, np.isfinite(z).astype(np.float32))

    a = [target(scenes.sphere_on_floor(20, 20), TRUE)]
    b = [target(scenes.random_field(20, 20, seed=2),
                {"reject_radius": 0.2, "accept_radius": 0.002, "intensity": 1.5})]
    batched = fit_many([a, b], [KS], quality=2, progress=False)
    seq = [fit(a, [KS], quality=2, progress=False), fit(b, [KS], quality=2, progress=False)]
    for x, y in zip(batched, seq, strict=True):
        for k in x.params:
            assert x.params[k] == pytest.approx(y.params[k], rel=2e-3), k
        assert x.mse_fitted == pytest.approx(y.mse_fitted, rel=1e-3, abs=1e-7)
    assert batched[0].params != batched[1].params
