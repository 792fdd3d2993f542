"""The emitted shaders (hdao_diff.shaders) run on a Vulkan adapter (lavapipe, Mesa's CPU device,
here) through wgpu, against the operator: `hdao(..., kernel="native")`, hard mode, float32.

Every language (HLSL, GLSL 4.50, WGSL) and stage (pixel / fragment shader, compute form) runs
each effect variant (depth encoding x normals x mask, covered pairwise); one pipeline of the
uniform form serves several cases: every quality, kernel scales on the rounding edge (exact
halves of scale * offset + 0.5, one only after the render-target-size scaling), borders, sky and
sizes that are multiples of nothing. Equal means the same float32 AO up to SHADER_ATOL; a pixel
may differ beyond it only where one of its valley or normal tests is a threshold tie (its two
sides within float32 round-off of each other: the two linearisations of hardware depth, the two
normalisations, round differently), and those pixels are counted and bounded.

The shader tests are skipped, with the reason, only when no GPU adapter exists.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from hdao_diff import rescale_kernel_scale
from hdao_diff._pattern import LANES, NORMAL_PAIRS, QUALITIES, recipe
from hdao_diff.shaders import (
    SHADER_FILES,
    NoAdapterError,
    Runner,
    ShaderError,
    Variant,
    emit,
    float_literal,
    validate,
    write_shaders,
)
from hdao_diff.shaders._runner import _device
from tests.helpers import scenes

#: The sums are of exact weights in the operator's order, so AO agrees to the last bits; the
#: slack is for a GPU's division (Vulkan allows 2.5 ulp).
SHADER_ATOL = 1e-6
#: A tie: the two sides of a test within this many float32 ulps of the larger magnitude.
TIE_ULPS = 64
#: Pixels allowed to differ (all of them at ties), as a fraction of the pixels compared.
MAX_TIE_FRACTION = 0.01

EPS32 = float(np.finfo(np.float32).eps)


@pytest.fixture(scope="module")
def adapter():
    try:
        _device()
    except NoAdapterError as e:
        pytest.skip(f"no GPU adapter for the shader tests: {e}")


# --- cases ------------------------------------------------------------------------------------

def _scene(name: str):
    """name -> (camera Z float64 with +inf sky, normals (3, H, W), mask (H, W))."""
    if name == "waves":  # 23 x 37, sky blobs on the border and inside
        z = scenes.add_sky(scenes.random_field(23, 37, seed=11), "blobs")
        n = scenes.flat_and_rough_normals(23, 37, seed=11)
    elif name == "sphere":  # 29 x 19, sky in the top rows
        z = scenes.add_sky(scenes.sphere_on_floor(29, 19), "top")
        n = scenes.normals_from_depth(z)
    elif name == "step":  # 17 x 31, a step inside the radii and a far slot
        z = scenes.step_edge(17, 31, 3.0, 2.96, 12)
        z[:, 5] = 3.03
        n = scenes.flat_and_rough_normals(17, 31, seed=5)
    elif name == "quant":  # 19 x 26, depths on a grid, discrete normals
        z, n = scenes.quantised_scene(19, 26, seed=4)
    elif name == "crease":  # 13 x 41, sky in the last column
        z = scenes.add_sky(scenes.v_crease(13, 41, 3.0, 0.0137, 20), "column")
        n = scenes.flat_and_rough_normals(13, 41, seed=9)
    else:
        raise KeyError(name)
    return z, n, scenes.random_mask(*z.shape, seed=len(name))


SCENES = ("waves", "sphere", "step", "quant", "crease")
#: (kernel scale, fitted at: None = the case's size, or a multiple of it)
SCALES = (
    ((1.0, 1.0), None),
    ((1.5, 1.5), None),  # scale * offset + 0.5 exactly an integer for every odd offset
    ((0.7, 0.7), None),  # 0.7 * 5 + 0.5 = 4 (in double; float32 alone would round it down)
    ((2.25, 0.5), None),  # anisotropic, reaching past the borders; 0.5 * odd + 0.5 exact
    ((1.4, 1.4), 2),  # fitted at twice the size: 0.7 at this one, from the target size
    ((0.3, 0.45), None),
)
PARAMS = (
    dict(reject_radius=0.07, accept_radius=0.00312, intensity=2.14, normal_scale=0.3,
         accept_angle=0.98),
    dict(reject_radius=0.05, accept_radius=0.0, intensity=3.5, normal_scale=0.05,
         accept_angle=0.9),
    dict(reject_radius=0.12, accept_radius=0.015, intensity=1.0, normal_scale=-0.1,
         accept_angle=0.5),
    dict(reject_radius=0.03, accept_radius=0.001, intensity=5.0, normal_scale=0.2,
         accept_angle=0.999),
)
CAMERA = {"hardware": (0.1, 50.0), "reversed": (0.5, 10.0), "linear": (None, None)}

#: The effect variants (depth kind, normals, mask), every pair of values covered.
VARIANTS = (("hardware", False, False), ("hardware", True, True), ("reversed", False, True),
            ("reversed", True, False), ("linear", False, False), ("linear", True, True))
LANGS = ("hlsl", "glsl", "wgsl")
#: Per language, the stage each variant runs in: alternating, so every language runs every
#: variant and every stage runs every variant across the languages.
PIPELINES = [(lang, "fragment" if (k + li) % 2 == 0 else "compute", k)
             for li, lang in enumerate(LANGS) for k in range(len(VARIANTS))]


def _cases(pipeline: int):
    """The cases one pipeline runs: every quality level, with scenes, scales and parameters
    rotating over the pipelines so that pairs of them meet."""
    for c, quality in enumerate(QUALITIES):
        yield (quality, SCENES[(pipeline + c) % len(SCENES)],
               SCALES[(2 * pipeline + c) % len(SCALES)], PARAMS[(pipeline + 2 * c) % len(PARAMS)])


def _params_json(p: dict, quality: int, scale, fitted_at, shape, normals: bool) -> dict:
    h, w = shape
    k = fitted_at or 1
    out = {key: p[key] for key in ("reject_radius", "accept_radius", "intensity")}
    if normals:
        out.update(normal_scale=p["normal_scale"], accept_angle=p["accept_angle"])
    out.update(quality=quality, kernel_scale=list(scale), resolution=[w * k, h * k])
    return out


def _inputs(kind: str, z: np.ndarray):
    """(what the shader reads, the camera Z the operator sees), float32."""
    import torch

    from hdao_diff.torch import linearize_depth

    near, far = CAMERA[kind]
    d = scenes.encode_depth(z, kind, near, far).astype(np.float32)
    if kind == "linear":
        return d, d
    zt = linearize_depth(torch.from_numpy(d), near, far, kind)
    return d, zt.numpy()


def _operator(z32, params: dict, normals, mask) -> np.ndarray:
    import torch

    from hdao_diff.torch import hdao

    h, w = z32.shape
    p = params
    ks = rescale_kernel_scale(p["kernel_scale"], p["resolution"], (w, h))
    kw = {}
    if normals is not None:
        kw = dict(normals=torch.from_numpy(normals)[None], normal_scale=p["normal_scale"],
                  accept_angle=p["accept_angle"])
    if mask is not None:
        kw["mask"] = torch.from_numpy(mask)[None, None]
    ao = hdao(torch.from_numpy(z32)[None, None], p["reject_radius"], p["accept_radius"],
              p["intensity"], quality=p["quality"], kernel_scale=ks, kernel="native", **kw)
    return ao[0, 0].numpy()


# --- ties -------------------------------------------------------------------------------------

def _close(a: float, b: float) -> bool:
    return abs(a - b) <= TIE_ULPS * EPS32 * max(abs(a), abs(b), 1e-30)


def _unit(n: np.ndarray) -> np.ndarray:
    return n / np.sqrt(np.maximum((n * n).sum(0), 1e-30))


def _tie_at(i: int, j: int, z, params: dict, normals) -> bool:
    """Whether pixel (i, j) has a valley or normal test whose sides are float32-close: computed
    in float64 from the operator's inputs, so it does not depend on either implementation."""
    h, w = z.shape
    ks = rescale_kernel_scale(params["kernel_scale"], params["resolution"], (w, h))
    rec = recipe(params["quality"], ks)
    acc, rej = params["accept_radius"], params["reject_radius"]
    paths = [z.astype(np.float64)]
    if normals is not None:
        nh = _unit(normals.astype(np.float64))
        paths.append(paths[0] + nh[2] * params["normal_scale"])
        for ox, oy in NORMAL_PAIRS:
            a = nh[:, min(max(i + oy, 0), h - 1), min(max(j + ox, 0), w - 1)]
            b = nh[:, min(max(i - oy - 1, 0), h - 1), min(max(j - ox - 1, 0), w - 1)]
            if _close(float(a @ b), params["accept_angle"]):
                return True
    for rx, ry in rec.gathers:
        for lx, ly in LANES:
            for sx, sy in ((rx + lx, ry + ly), (-rx - lx, -ry - ly)):
                ii, jj = min(max(i + sy, 0), h - 1), min(max(j + sx, 0), w - 1)
                for zp in paths:
                    if not math.isfinite(zp[ii, jj]):
                        continue
                    d = float(zp[i, j] - zp[ii, jj])
                    if _close(d, acc) or _close(d, rej):
                        return True
    return False


def _compare(out, expected, what: str, z, params, normals) -> tuple[int, int]:
    """Assert the shader's AO equals the operator's except at ties; (ties differing, pixels)."""
    assert out.shape == expected.shape, what
    assert np.all(np.isfinite(out)), what
    bad = np.argwhere(np.abs(out - expected) > SHADER_ATOL)
    not_ties = [tuple(map(int, p)) for p in bad if not _tie_at(*p, z, params, normals)]
    if not_ties:
        pytest.fail(f"{what}: {len(not_ties)} pixels differ by > {SHADER_ATOL} with no tie; "
                    + ", ".join(f"{p}: shader {out[p]!r} vs operator {expected[p]!r}"
                                for p in not_ties[:5]))
    return len(bad), out.size


# --- the shaders against the operator ---------------------------------------------------------

@pytest.mark.parametrize(
    ("lang", "stage", "k"), PIPELINES,
    ids=[f"{lang}-{stage}-{VARIANTS[k][0]}{'-normals' * VARIANTS[k][1]}{'-mask' * VARIANTS[k][2]}"
         for lang, stage, k in PIPELINES])
def test_shader_equals_operator(adapter, lang, stage, k):
    kind, with_normals, with_mask = VARIANTS[k]
    src = emit(None, lang, form="uniform", depth_kind=kind, normals=with_normals,
               mask=with_mask, stage=stage if lang == "glsl" else None)
    run = Runner(src, stage)
    pipeline = PIPELINES.index((lang, stage, k))
    differing = total = 0
    for quality, name, (scale, fitted_at), p in _cases(pipeline):
        z, n, m = _scene(name)
        d, z32 = _inputs(kind, z)
        n32 = n.astype(np.float32) if with_normals else None
        mask = m if with_mask else None
        params = _params_json(p, quality, scale, fitted_at, z.shape, with_normals)
        near, far = CAMERA[kind]
        out = run(d, normals=n32, mask=mask, params=params, near=near, far=far)
        expected = _operator(z32, params, n32, mask)
        what = f"{lang} {stage} {kind} q{quality} {name} scale {scale}"
        dn, dt = _compare(out, expected, what, z32, params, n32)
        differing, total = differing + dn, total + dt
        # the case is not vacuous: some pixels are occluded, some (sky, mask) are not
        assert (expected < 1).any() and (expected == 1).any(), what
    assert differing <= MAX_TIE_FRACTION * total, (
        f"{differing} of {total} pixels differ at threshold ties")


@pytest.mark.parametrize("lang", LANGS)
def test_composite_and_baked(adapter, lang, tmp_path):
    """The files hdao-fit writes (baked constants, `write_shaders`) and the colour * AO output,
    each against the operator."""
    z, n, _ = _scene("waves")
    p = _params_json(PARAMS[0], 3, (1.5, 1.5), None, z.shape, True)
    p["undetermined"] = {"accept_radius": {"bound": 0.002, "side": "below"}}
    shipped = {**p, "accept_radius": 0.002}  # an undetermined parameter ships its bound
    path = tmp_path / "params.json"
    path.write_text(json.dumps(p))
    files = write_shaders(path, tmp_path, depth_kind="reversed")
    name = next(f for f, (lg, _) in SHADER_FILES.items() if lg == lang)
    assert os.path.join(tmp_path, name) in files
    d, z32 = _inputs("reversed", z)
    n32 = n.astype(np.float32)
    near, far = CAMERA["reversed"]
    expected = _operator(z32, shipped, n32, None)
    stage = "fragment" if lang == "wgsl" else None
    out = Runner(tmp_path / name, stage)(d, normals=n32, near=near, far=far)
    _compare(out, expected, f"{lang} baked", z32, shipped, n32)

    colour = np.random.default_rng(3).random((4, *z.shape)).astype(np.float32)
    src = emit(None, lang, form="uniform", depth_kind="reversed", normals=True, composite=True,
               stage="fragment" if lang == "glsl" else None)
    out = Runner(src, "fragment")(d, normals=n32, colour=colour, params=shipped, near=near,
                                  far=far)
    np.testing.assert_allclose(out[:3], colour[:3] * expected, rtol=0, atol=SHADER_ATOL)
    np.testing.assert_array_equal(out[3], colour[3])


def test_runner_rejects_bad_inputs(adapter):
    src = emit(None, "wgsl", form="uniform", depth_kind="hardware", normals=True)
    run = Runner(src)
    z, n, _ = _scene("crease")
    p = _params_json(PARAMS[0], 1, (1.0, 1.0), None, z.shape, True)
    from hdao_diff import ParameterError, ShapeError

    with pytest.raises(ParameterError, match="near, far"):
        run(z, normals=n, params=p)
    with pytest.raises(ParameterError, match="normals"):
        run(z, params=p, near=0.1, far=10.0)
    with pytest.raises(ShapeError, match="normals"):
        run(z, normals=n[:, :-1], params=p, near=0.1, far=10.0)
    with pytest.raises(ParameterError, match="mask"):
        run(z, normals=n, mask=z > 0, params=p, near=0.1, far=10.0)
    baked = Runner(emit(p, "wgsl", depth_kind="linear", normals=False))
    with pytest.raises(ParameterError, match="baked"):
        baked(z, params=p)


# --- validation -------------------------------------------------------------------------------

@pytest.mark.parametrize("lang", LANGS)
def test_every_variant_validates(adapter, lang):
    """glslangValidator and spirv-val without errors or warnings (HLSL, GLSL; every stage:
    the vertex, pixel and compute entry points of an HLSL file), naga through wgpu (all
    three): every depth encoding and effect, with form and composite covered pairwise (the
    operator tests above compile and run the uniform form of each)."""
    p = _params_json(PARAMS[1], 2, (0.7, 0.7), None, (20, 30), True)
    stages = ("fragment", "compute") if lang == "glsl" else (None,)
    for k, (kind, with_normals, with_mask) in enumerate(VARIANTS):
        form, composite = ("baked", "uniform")[k % 2], (k // 2) % 2 == 1
        for stage in stages:
            src = emit(p, lang, form=form, depth_kind=kind, normals=with_normals,
                       mask=with_mask, composite=composite, stage=stage)
            assert validate(src) == Variant(lang, form, kind, with_normals, with_mask,
                                            composite, stage)


def test_validation_reports_errors(adapter):
    src = emit(None, "glsl", form="uniform").replace("HDAOGatherDepth(f2MirrorUV)",
                                                     "HDAOGatherDepth(f2Mirror)")
    with pytest.raises(ShaderError, match="glslangValidator failed"):
        validate(src)
    src = emit(None, "wgsl", form="uniform").replace("let f2UV", "let f2UV: i32")
    with pytest.raises(ShaderError, match="wgpu|naga"):
        validate(src)


def test_emit_from_a_module():
    hdt = pytest.importorskip("hdao_diff.torch")
    m = hdt.HDAO(reject_radius=0.05, intensity=3.0, quality=3)
    p = m.to_params(resolution=(64, 48))
    text = emit(p, "wgsl", normals=False)
    assert f"const g_fHDAORejectRadius: f32 = {float_literal(p['reject_radius'])};" in text
    assert "const g_iHDAOQuality: i32 = 3;" in text
    assert "const g_fHDAOKernelScaleX: f32 = 0.0625f;" in text  # 64 / 1024 at 64x48


def test_generated_text_names_the_spec_steps():
    text = emit(None, "hlsl", form="uniform", normals=True, mask=True)
    for step in ("Inputs", "Sample pattern", "Valley test", "Normals", "Result",
                 "Low-density meshes"):
        assert f'Spec "{step}"' in text
    assert ".Gather(" in text and ".zwxy" in text


# --- the CLI ----------------------------------------------------------------------------------

def _cli(*args):
    """hdao-shader as its own process (python -m fit.shader_cli)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return subprocess.run([sys.executable, "-m", "fit.shader_cli", *map(str, args)],
                          capture_output=True, text=True, check=False, cwd=root)


def test_cli(tmp_path, capsys):
    from fit.shader_cli import main

    p = _params_json(PARAMS[0], 4, (1.0, 1.0), None, (64, 96), False)
    path = tmp_path / "params.json"
    path.write_text(json.dumps(p))
    r = _cli("--help")
    assert r.returncode == 0 and "--lang" in r.stdout
    r = _cli(path, "--lang", "glsl", "--out", tmp_path / "a.glsl")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "a.glsl").read_text() == emit(path, "glsl")
    bad = tmp_path / "bad.json"
    bad.write_text('{"reject_radius": 0.07, "quality": 9}')
    r = _cli(bad, "--lang", "hlsl")
    assert r.returncode == 1 and r.stderr.startswith("hdao-shader: error: params: missing")
    assert len(r.stderr.strip().splitlines()) == 1

    capsys.readouterr()
    assert main([str(path), "--lang", "wgsl", "--form", "uniform", "--mask"]) == 0
    assert capsys.readouterr().out == emit(path, "wgsl", form="uniform", mask=True)
    # usage errors: exit code 2, one line
    for args in ((path, "--lang", "msl"), (path,), (path, "--lang", "wgsl", "--depth-kind", "z"),
                 (path, "--lang", "hlsl", "--stage", "compute")):
        with pytest.raises(SystemExit) as e:
            main(list(map(str, args)))
        assert e.value.code == 2, args
        assert len(capsys.readouterr().err.strip().splitlines()) == 1, args
    # failures: exit code 1, one line naming the problem
    for args, what in (((tmp_path / "none.json", "--lang", "hlsl"), "cannot read"),
                       ((path, "--lang", "hlsl", "--out", path / "x.hlsl"), "params.json")):
        assert main(list(map(str, args))) == 1, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hdao-shader: error:") and what in err[0]
    bad.write_text("{not json")
    assert main([str(bad), "--lang", "wgsl"]) == 1
    assert "not valid JSON" in capsys.readouterr().err


# --- hdao-fit's shaders compute what was fitted -----------------------------------------------

@pytest.mark.slow  # a fit
def test_fit_writes_shaders_that_compute_the_fit(adapter, tmp_path):
    """hdao-fit on an engine's own buffers (hardware depth, normals, a mask) leaves the three
    baked shaders beside params.json; each, run on the fitted buffers, gives the operator's AO
    at the params.json values."""
    pytest.importorskip("optimistix")
    from fit.app import run_fit_buffers
    from fit.exr import write_exr

    near, far = 0.5, 20.0
    z = scenes.add_sky(scenes.sphere_on_floor(21, 27), "corner")
    n = scenes.normals_from_depth(z)
    mask = scenes.random_mask(21, 27, seed=2, p_true=0.85)
    truth = dict(reject_radius=0.3, accept_radius=0.003, intensity=2.5, normal_scale=0.05,
                 accept_angle=0.95, quality=2, kernel_scale=[1.0, 1.0], resolution=[27, 21])
    d = scenes.encode_depth(z, "hardware", near, far).astype(np.float32)
    _, z32 = _inputs("hardware", z)
    n32 = n.astype(np.float32)
    reference = _operator(z32, truth, n32, mask)

    def exr(name, **channels):
        path = str(tmp_path / f"{name}.exr")
        write_exr(path, {k: np.ascontiguousarray(v, np.float32) for k, v in channels.items()})
        return path

    out = tmp_path / "out"
    [params] = run_fit_buffers(
        [exr("depth", Z=d)], [exr("ref", AO=reference)],
        normals=[exr("n", **{"N.X": n[0], "N.Y": n[1], "N.Z": n[2]})],
        mask=[exr("m", mask=mask.astype(np.float32))], depth_kind="hardware", near=near,
        far=far, quality=2, kernel_scale=(1.0, 1.0), grid=False, out=str(out), progress=False,
        echo=lambda *_: None)
    from hdao_diff import load_params

    fitted = load_params(out / "params.json")
    shipped = {**fitted}
    for key, und in (params.get("undetermined") or {}).items():
        shipped[key] = und["bound"]
    expected = _operator(z32, shipped, n32, mask)
    for name in SHADER_FILES:
        path = out / name
        run = Runner(path)
        assert run.variant.depth_kind == "hardware" and run.variant.normals and run.variant.mask
        ao = run(d, normals=n32, mask=mask, near=near, far=far)
        _compare(ao, expected, f"hdao-fit's {name}", z32, shipped, n32)
