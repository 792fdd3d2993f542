"""Bad input to hdao / linearize_depth / resolve_msaa gets a typed error naming the argument,
in both backends; under `jax.jit` the value checks are `eqx.error_if` run-time
errors (torch.compile leaves them unchecked, documented in hdao_diff/torch/_inputs.py)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hdao_diff import DTypeError, HDAOError, NonFiniteError, ParameterError, ShapeError

torch = pytest.importorskip("torch")
jax = pytest.importorskip("jax")
eqx = pytest.importorskip("equinox")

import jax.numpy as jnp  # noqa: E402

import hdao_diff.jax as hdj  # noqa: E402
import hdao_diff.torch as hdt  # noqa: E402

H, W = 8, 9
KW = dict(quality=1, kernel_scale=(1.0, 1.0))
Z = 2.0 + 0.05 * np.random.default_rng(0).random((H, W))


def tz(z=Z, dtype=torch.float64):
    return torch.as_tensor(np.asarray(z)).to(dtype)[None, None]


def tn(v=1.0, dtype=torch.float64, shape=(1, 3, H, W)):
    return torch.full(shape, v, dtype=dtype)


def jn(v=1.0, dtype=jnp.float32, shape=(3, H, W)):
    return jnp.full(shape, v, dtype=dtype)


nan_z = Z.copy()
nan_z[3, 4] = np.nan
neginf_z = Z.copy()
neginf_z[0, 0] = -np.inf

# (id, callable, expected error class, text the message must contain: the argument's name)
CASES = [
    # --- wrong rank / channels / sizes
    ("t-z-rank3", lambda: hdt.hdao(tz()[0], **KW), ShapeError, "z"),
    ("t-z-rank5", lambda: hdt.hdao(tz()[None], **KW), ShapeError, "z"),
    ("t-z-channels", lambda: hdt.hdao(tz().expand(1, 2, H, W), **KW), ShapeError, "z"),
    ("t-z-empty", lambda: hdt.hdao(tz()[..., :0], **KW), ShapeError, "z"),
    ("t-z-not-tensor", lambda: hdt.hdao(Z, **KW), ShapeError, "z"),
    ("j-z-rank3", lambda: hdj.hdao(jnp.asarray(Z)[None], **KW), ShapeError, "z"),
    ("j-z-rank1", lambda: hdj.hdao(jnp.asarray(Z)[0], **KW), ShapeError, "z"),
    ("j-z-empty", lambda: hdj.hdao(jnp.zeros((0, W)), **KW), ShapeError, "z"),
    ("t-normals-channels", lambda: hdt.hdao(tz(), normals=tn(shape=(1, 2, H, W)), **KW),
     ShapeError, "normals"),
    ("t-normals-size", lambda: hdt.hdao(tz(), normals=tn(shape=(1, 3, H, W - 1)), **KW),
     ShapeError, "normals"),
    ("t-normals-batch", lambda: hdt.hdao(tz(), normals=tn(shape=(2, 3, H, W)), **KW),
     ShapeError, "normals"),
    ("t-normals-rank", lambda: hdt.hdao(tz(), normals=tn(shape=(3, H, W)), **KW),
     ShapeError, "normals"),
    ("j-normals-channels", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(shape=(4, H, W)), **KW),
     ShapeError, "normals"),
    ("j-normals-size", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(shape=(3, H + 1, W)), **KW),
     ShapeError, "normals"),
    ("t-mask-size", lambda: hdt.hdao(tz(), mask=torch.ones(1, 1, H, W + 1, dtype=bool), **KW),
     ShapeError, "mask"),
    ("t-mask-channels", lambda: hdt.hdao(tz(), mask=torch.ones(1, 2, H, W, dtype=bool), **KW),
     ShapeError, "mask"),
    ("j-mask-size", lambda: hdj.hdao(jnp.asarray(Z), mask=jnp.ones((H + 1, W), bool), **KW),
     ShapeError, "mask"),
    ("j-mask-rank", lambda: hdj.hdao(jnp.asarray(Z), mask=jnp.ones((1, H, W), bool), **KW),
     ShapeError, "mask"),
    ("t-param-shape", lambda: hdt.hdao(tz(), torch.ones(2), **KW), ShapeError, "reject_radius"),
    ("j-param-shape", lambda: hdj.hdao(jnp.asarray(Z), intensity=jnp.ones(3), **KW),
     ShapeError, "intensity"),
    # --- dtypes
    *[
        (f"t-z-{name}", (lambda dt=dt: hdt.hdao(tz(dtype=dt), **KW)), DTypeError, "z")
        for name, dt in (("int", torch.int32), ("complex", torch.complex64),
                         ("bool", torch.bool), ("uint8", torch.uint8))
    ],
    *[
        (f"j-z-{name}", (lambda dt=dt: hdj.hdao(jnp.asarray(Z).astype(dt), **KW)), DTypeError,
         "z")
        for name, dt in (("int", jnp.int32), ("complex", jnp.complex64), ("bool", jnp.bool_))
    ],
    ("t-normals-int", lambda: hdt.hdao(tz(), normals=tn(dtype=torch.int64), **KW), DTypeError,
     "normals"),
    ("j-normals-complex", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(dtype=jnp.complex64),
                                           **KW), DTypeError, "normals"),
    ("t-mask-float", lambda: hdt.hdao(tz(), mask=torch.ones(1, 1, H, W), **KW), DTypeError,
     "mask"),
    ("j-mask-int", lambda: hdj.hdao(jnp.asarray(Z), mask=jnp.ones((H, W), int), **KW),
     DTypeError, "mask"),
    # --- NaN / -inf in depth or normals (eager)
    ("t-z-nan", lambda: hdt.hdao(tz(nan_z), **KW), NonFiniteError, "z"),
    ("t-z-neginf", lambda: hdt.hdao(tz(neginf_z), **KW), NonFiniteError, "z"),
    ("j-z-nan", lambda: hdj.hdao(jnp.asarray(nan_z), **KW), NonFiniteError, "z"),
    ("j-z-neginf", lambda: hdj.hdao(jnp.asarray(neginf_z), **KW), NonFiniteError, "z"),
    ("t-normals-nan", lambda: hdt.hdao(tz(), normals=tn(np.nan), **KW), NonFiniteError,
     "normals"),
    ("t-normals-inf", lambda: hdt.hdao(tz(), normals=tn(np.inf), **KW), NonFiniteError,
     "normals"),
    ("j-normals-nan", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(np.nan), **KW),
     NonFiniteError, "normals"),
    ("j-normals-inf", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(np.inf), **KW),
     NonFiniteError, "normals"),
    # --- parameters: negative / non-finite radii and intensity, quality, temperature, scale
    *[
        (f"{b}-{name}-{v}", (lambda b=b, name=name, v=v: (hdt if b == "t" else hdj).hdao(
            tz() if b == "t" else jnp.asarray(Z), **{name: v}, **KW)), ParameterError, name)
        for b in ("t", "j")
        for name, bad in (("reject_radius", (-0.1, 0.0, np.inf, np.nan)),
                          ("accept_radius", (-1e-3, np.inf, np.nan)),
                          ("intensity", (-1.0, np.inf, -np.inf, np.nan)))
        for v in bad
    ],
    ("t-reject-tensor-neg", lambda: hdt.hdao(tz(), torch.tensor(-0.5), **KW), ParameterError,
     "reject_radius"),
    ("t-intensity-tensor-nan", lambda: hdt.hdao(tz(), intensity=torch.tensor(np.nan), **KW),
     ParameterError, "intensity"),
    ("j-accept-array-neg", lambda: hdj.hdao(jnp.asarray(Z), accept_radius=jnp.asarray(-1.0),
                                            **KW), ParameterError, "accept_radius"),
    ("t-reject-str", lambda: hdt.hdao(tz(), "big", **KW), ParameterError, "reject_radius"),
    ("j-reject-str", lambda: hdj.hdao(jnp.asarray(Z), "big", **KW), ParameterError,
     "reject_radius"),
    ("t-normal_scale-inf", lambda: hdt.hdao(tz(), normals=tn(), normal_scale=np.inf, **KW),
     ParameterError, "normal_scale"),
    ("j-normal_scale-nan", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(), normal_scale=np.nan,
                                            **KW), ParameterError, "normal_scale"),
    ("t-accept_angle-2", lambda: hdt.hdao(tz(), normals=tn(), accept_angle=2.0, **KW),
     ParameterError, "accept_angle"),
    ("j-accept_angle--1.5", lambda: hdj.hdao(jnp.asarray(Z), normals=jn(), accept_angle=-1.5,
                                             **KW), ParameterError, "accept_angle"),
    *[
        (f"{b}-quality-{q!r}", (lambda b=b, q=q: (hdt if b == "t" else hdj).hdao(
            tz() if b == "t" else jnp.asarray(Z), quality=q, kernel_scale=(1.0, 1.0))),
         ParameterError, "quality")
        for b in ("t", "j")
        for q in (0, 5, -1, 2.0, True, "4")
    ],
    *[
        (f"{b}-temperature-{t!r}", (lambda b=b, t=t: (hdt if b == "t" else hdj).hdao(
            tz() if b == "t" else jnp.asarray(Z), temperature=t, **KW)),
         ParameterError, "temperature")
        for b in ("t", "j")
        for t in (0.0, -1.0, np.inf, np.nan, True, "hot")
    ],
    *[
        (f"{b}-kernel_scale-{ks!r}", (lambda b=b, ks=ks: (hdt if b == "t" else hdj).hdao(
            tz() if b == "t" else jnp.asarray(Z), quality=1, kernel_scale=ks)),
         ParameterError, "kernel_scale")
        for b in ("t", "j")
        for ks in ((1.0,), (-1.0, 1.0), (np.nan, 1.0), 2.0)
    ],
]

# linearize_depth and resolve_msaa
D = np.linspace(0.0, 1.0, H * W).reshape(H, W)
for b, mod, arr in (("t", hdt, lambda a: torch.as_tensor(np.asarray(a))[None, None]),
                    ("j", hdj, jnp.asarray)):
    CASES += [
        (f"{b}-lin-kind", (lambda m=mod, a=arr: m.linearize_depth(a(D), 0.1, 10.0, "log")),
         ParameterError, "kind"),
        (f"{b}-lin-near=far", (lambda m=mod, a=arr: m.linearize_depth(a(D), 1.0, 1.0,
                                                                      "hardware")),
         ParameterError, "near"),
        (f"{b}-lin-near>far", (lambda m=mod, a=arr: m.linearize_depth(a(D), 5.0, 1.0,
                                                                      "reversed")),
         ParameterError, "near"),
        (f"{b}-lin-near0", (lambda m=mod, a=arr: m.linearize_depth(a(D), 0.0, 1.0, "hardware")),
         ParameterError, "near"),
        (f"{b}-lin-far-inf", (lambda m=mod, a=arr: m.linearize_depth(a(D), 0.1, np.inf,
                                                                     "hardware")),
         ParameterError, "far"),
        (f"{b}-lin-near-str", (lambda m=mod, a=arr: m.linearize_depth(a(D), "near", 1.0,
                                                                      "hardware")),
         ParameterError, "near"),
        (f"{b}-lin-nan", (lambda m=mod, a=arr: m.linearize_depth(a(np.where(D > 0.5, np.nan, D)),
                                                                 0.1, 10.0, "hardware")),
         NonFiniteError, "depth"),
        (f"{b}-lin-range", (lambda m=mod, a=arr: m.linearize_depth(a(D + 0.5), 0.1, 10.0,
                                                                   "hardware")),
         ParameterError, "depth"),
        (f"{b}-lin-negative", (lambda m=mod, a=arr: m.linearize_depth(a(D - 0.5), 0.1, 10.0,
                                                                      "reversed")),
         ParameterError, "depth"),
        (f"{b}-lin-linear-nonpositive", (lambda m=mod, a=arr: m.linearize_depth(
            a(D), 0.1, 10.0, "linear")), ParameterError, "depth"),
        (f"{b}-lin-int", (lambda m=mod, a=arr: m.linearize_depth(a(D.astype(np.int32)), 0.1,
                                                                 10.0, "hardware")),
         DTypeError, "depth"),
        (f"{b}-lin-empty", (lambda m=mod, a=arr: m.linearize_depth(a(D[:0]), 0.1, 10.0,
                                                                   "hardware")),
         ShapeError, "depth"),
        (f"{b}-lin-empty-linear", (lambda m=mod, a=arr: m.linearize_depth(a(D[:, :0]), 0.1, 10.0,
                                                                          "linear")),
         ShapeError, "depth"),
        (f"{b}-msaa-mode", (lambda m=mod, a=arr: m.resolve_msaa(a(Z[None]) if m is hdj
                                                                else a(Z), "mean")),
         ParameterError, "mode"),
    ]
S = 1.0 + np.random.default_rng(1).random((4, H, W))
CASES += [
    ("t-msaa-rank3", lambda: hdt.resolve_msaa(torch.as_tensor(S)), ShapeError, "z_samples"),
    ("t-msaa-rank5", lambda: hdt.resolve_msaa(torch.as_tensor(S)[None, None]), ShapeError,
     "z_samples"),
    ("t-msaa-S0", lambda: hdt.resolve_msaa(torch.as_tensor(S)[None, :0]), ShapeError,
     "z_samples"),
    ("t-msaa-H0", lambda: hdt.resolve_msaa(torch.as_tensor(S)[None, :, :0]), ShapeError,
     "z_samples"),
    ("t-msaa-W0", lambda: hdt.resolve_msaa(torch.as_tensor(S)[None, :, :, :0]), ShapeError,
     "z_samples"),
    ("j-msaa-H0", lambda: hdj.resolve_msaa(jnp.asarray(S[:, :0])), ShapeError, "z_samples"),
    ("t-msaa-int", lambda: hdt.resolve_msaa(torch.as_tensor(S).int()[None]), DTypeError,
     "z_samples"),
    ("t-msaa-nan", lambda: hdt.resolve_msaa(torch.as_tensor(S * np.nan)[None]), NonFiniteError,
     "z_samples"),
    ("j-msaa-rank2", lambda: hdj.resolve_msaa(jnp.asarray(S[0])), ShapeError, "z_samples"),
    ("j-msaa-S0", lambda: hdj.resolve_msaa(jnp.asarray(S[:0])), ShapeError, "z_samples"),
    ("j-msaa-bool", lambda: hdj.resolve_msaa(jnp.asarray(S > 1.5)), DTypeError, "z_samples"),
    ("j-msaa-nan", lambda: hdj.resolve_msaa(jnp.asarray(S * np.nan)), NonFiniteError,
     "z_samples"),
]


@pytest.mark.parametrize("fn,error,name", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input(fn, error, name):
    with pytest.raises(error) as info:
        fn()
    assert isinstance(info.value, HDAOError)
    msg = str(info.value)
    assert msg.startswith(name) or f"{name}:" in msg or f"{name}," in msg, msg


def test_case_ids_unique():
    ids = [c[0] for c in CASES]
    assert len(ids) == len(set(ids))


# --------------------------------------------------------------------------------------------
# Under jax.jit the value checks run as eqx.error_if: a run-time error naming the argument.
# (jax.jit reports it as a JaxRuntimeError; equinox.filter_jit as an EquinoxRuntimeError.)

JIT_CASES = [  # (id, fn(z, n, p), name, good inputs, bad inputs)
    ("z-nan", lambda z, n, p: hdj.hdao(z, **KW), "z", {}, dict(z=nan_z)),
    ("z-neginf", lambda z, n, p: hdj.hdao(z, **KW), "z", {}, dict(z=neginf_z)),
    ("normals-nan", lambda z, n, p: hdj.hdao(z, normals=n, **KW), "normals", {},
     dict(n=np.full((3, H, W), np.nan))),
    ("normals-inf", lambda z, n, p: hdj.hdao(z, normals=n, **KW), "normals", {},
     dict(n=np.full((3, H, W), np.inf))),
    ("reject-neg", lambda z, n, p: hdj.hdao(z, reject_radius=p, **KW), "reject_radius",
     dict(p=0.07), dict(p=-0.1)),
    ("accept-nan", lambda z, n, p: hdj.hdao(z, accept_radius=p, **KW), "accept_radius",
     dict(p=0.003), dict(p=np.nan)),
    ("intensity-inf", lambda z, n, p: hdj.hdao(z, intensity=p, **KW), "intensity",
     dict(p=1.0), dict(p=np.inf)),
    ("temperature-neg", lambda z, n, p: hdj.hdao(z, temperature=p, **KW), "temperature",
     dict(p=0.3), dict(p=-1.0)),
    ("lin-nan", lambda z, n, p: hdj.linearize_depth(z, 0.1, 10.0, "linear"), "depth", {},
     dict(z=nan_z)),
    ("lin-range", lambda z, n, p: hdj.linearize_depth(z, 0.1, 10.0, "hardware"), "depth",
     dict(z=D), dict(z=D + 0.5)),
    ("msaa-nan", lambda z, n, p: hdj.resolve_msaa(z[None]), "z_samples", {}, dict(z=nan_z)),
]


@pytest.mark.xdist_group("errors_jit")
@pytest.mark.parametrize("jit", ["jax.jit", "eqx.filter_jit"])
@pytest.mark.parametrize("fn,name,good,bad", [c[1:] for c in JIT_CASES],
                         ids=[c[0] for c in JIT_CASES])
def test_jit_runtime_errors(fn, name, good, bad, jit):
    jitted = jax.jit(fn) if jit == "jax.jit" else eqx.filter_jit(fn)
    args = dict(z=Z, n=np.ones((3, H, W)), p=0.5)
    args.update(good)
    # the good inputs run: the error below comes from the bad value, not from tracing
    out = jax.block_until_ready(jitted(**{k: jnp.asarray(v, jnp.float32) for k, v in args.items()}))
    assert not bool(jnp.any(jnp.isnan(out)))
    args.update(bad)
    # jax.jit surfaces the callback's error as an XLA runtime error whose class varies with the
    # jax version (JaxRuntimeError, or ValueError under pytest here); its message is the check's.
    expected = Exception if jit == "jax.jit" else eqx.EquinoxRuntimeError
    with pytest.raises(expected, match=f"{name}[:,]"):
        jax.block_until_ready(jitted(**{k: jnp.asarray(v, jnp.float32) for k, v in args.items()}))


# ----------------------------------------------------------------------------------- the CLIs
# One convention for hdao-render and hdao-fit (fit.cli): usage errors exit 2 (argparse), failures
# return 1 (a missing or unreadable input file included), each with one line on stderr.
CLI_USAGE = [
    ("render", ["--spp", "0"]),
    ("render", ["--spp", "many"]),
    ("render", ["--resolution", "12y8"]),
    ("render", ["--radius", "-1"]),
    ("render", ["--no-such-option"]),
    ("fit", ["--views", "0"]),
    ("fit", ["--resolution", "0"]),
    ("fit", ["--per-scene"]),
    ("fit", ["--depth", "d.exr", "--reference", "r.exr", "--scene", "crevices"]),
]


def _cli(which):
    from fit.cli import fit_main, render_main

    return {"render": render_main, "fit": fit_main}[which]


@pytest.mark.parametrize("which,argv", CLI_USAGE, ids=[" ".join(c[1]) for c in CLI_USAGE])
def test_cli_usage_error_exits_2_with_one_line(which, argv, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        _cli(which)([*argv, "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], err
    assert not (tmp_path / "o").exists()


def test_cli_missing_input_file_returns_1_with_one_line(tmp_path, capsys):
    missing = str(tmp_path / "missing.xml")
    assert _cli("render")(["--scene", missing, "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hdao-render: error:") and "missing.xml" in err[0]
    rc = _cli("fit")(["--depth", str(tmp_path / "d.exr"), "--reference",
                      str(tmp_path / "r.exr"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and err[0].startswith("hdao-fit: error:")
    assert "d.exr" in err[0]
    unreadable = tmp_path / "junk.exr"
    unreadable.write_bytes(b"not an exr")
    rc = _cli("fit")(["--depth", str(unreadable), "--reference", str(unreadable),
                      "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "junk.exr" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("which,prog", [("render", "hdao-render"), ("fit", "hdao-fit")])
def test_cli_version(which, prog, capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as info:
        _cli(which)(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"{prog} {version('hdao-diff')}"


def test_fit_main_restores_the_jax_compilation_cache_settings(tmp_path, capsys):
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {k: getattr(jax.config, k) for k in keys}
    seen = {}

    from fit import cli

    real = cli._fit

    def record(args):  # the settings while the fit runs, then the real (failing) fit
        seen.update({k: getattr(jax.config, k) for k in keys})
        return real(args)

    cli._fit = record
    try:
        rc = cli.fit_main(["--depth", str(tmp_path / "d.exr"), "--reference",
                           str(tmp_path / "r.exr"), "--cache", str(tmp_path / "c")])
    finally:
        cli._fit = real
    assert rc == 1
    assert seen["jax_compilation_cache_dir"] == os.path.abspath(tmp_path / "c" / "jax")
    assert {k: getattr(jax.config, k) for k in keys} == before
