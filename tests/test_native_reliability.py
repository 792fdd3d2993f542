"""The native kernel at its edges: status codes, size and scale bounds, empty batches, thread
start failures and bad environment variables. Right, or a typed error naming the argument.

The environment and thread-start tests run in NumPy-only subprocesses (the library reads
HDAO_ISA once per process; HDAO_TEST_FAIL_THREAD_START is a test-only injection point of the
thread pool, pool.cc).
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    from helpers import reference as ref
except ImportError:  # run from the repository root with tests/ not on sys.path
    from tests.helpers import reference as ref

from hdao_diff import _native as nat
from hdao_diff._errors import ParameterError, ShapeError
from hdao_diff._pattern import MAX_KERNEL_SCALE, check_kernel_scale, recipe

ROOT = Path(__file__).resolve().parent.parent
HEADER = ROOT / "hdao_diff" / "_native" / "hdao_native.h"
PARAMS = (0.07, 0.00312, 2.14, 0.3, 0.9)


@pytest.fixture(scope="module", autouse=True)
def _library():
    assert nat.available(), nat.unavailable_reason()


def _scene(h, w, seed=0, dtype=np.float64):
    rng = np.random.default_rng(seed)
    z = (2.0 + 0.05 * rng.standard_normal((h, w))).astype(dtype)
    n = rng.standard_normal((3, h, w)).astype(dtype)
    return z, n


# --------------------------------------------------------------------------------------------
# Status codes: by value, as the header defines them


def test_status_values_match_the_header():
    body = re.search(r"typedef enum \{(.*?)\} hdao_status;", HEADER.read_text(), re.S).group(1)
    values = {m[0]: int(m[1]) for m in re.findall(r"HDAO_(?:ERR_)?(\w+) = (\d+)", body)}
    assert values == {s.name: s.value for s in nat.Status}
    assert set(nat.STATUS_ERRORS) == set(nat.Status) - {nat.Status.OK}


def _raw_forward(cfg: nat.Config, z, p):
    lib = nat.load()
    ao = np.empty_like(z)
    return lib.hdao_forward_f64(ctypes.byref(cfg), z.shape[0], nat.Strides(z[0].size, 0, 0, 0),
                                z.ctypes.data, None, None, p.ctypes.data, ao.ctypes.data)


@pytest.mark.parametrize("field,value,status,error", [
    ("h", 0, nat.Status.SHAPE, ShapeError),
    ("w", nat.MAX_SIDE + 1, nat.Status.SHAPE, ShapeError),
    ("n_gathers", 0, nat.Status.ARGUMENT, ParameterError),
    ("norm", float("inf"), nat.Status.ARGUMENT, ParameterError),
    ("offsets", None, nat.Status.INTERNAL, nat.NativeError),
])
def test_c_checks_return_their_status(field, value, status, error):
    """The C side's own checks (a defence behind the bindings'), mapped to errors by value."""
    z, _ = _scene(5, 6)
    cfg = nat.config(recipe(1, (1.0, 1.0)), 5, 6)
    p = nat.params_vector(*PARAMS[:3])
    assert _raw_forward(cfg.struct, z[None], p) == nat.Status.OK
    setattr(cfg.struct, field, value)
    rc = _raw_forward(cfg.struct, z[None], p)
    assert rc == status
    with pytest.raises(error, match="native kernel: "):
        nat.check(nat.load(), rc)


def test_parameter_errors_are_params_status():
    z, _ = _scene(5, 6)
    cfg = nat.config(recipe(1, (1.0, 1.0)), 5, 6)
    assert _raw_forward(cfg.struct, z[None], nat.params_vector(0.0, *PARAMS[1:3])) == \
        nat.Status.PARAMS


# --------------------------------------------------------------------------------------------
# Kernel scales and image sizes


@pytest.mark.parametrize("ks", [(306783378.1, 1.0), (1.0, 1.6e8), (MAX_KERNEL_SCALE * 1.01, 1.0),
                                (1e300, 1e300)])
def test_front_end_bounds_the_kernel_scale(ks):
    with pytest.raises(ParameterError, match="kernel_scale"):
        check_kernel_scale(ks, 24, 1)
    assert check_kernel_scale((MAX_KERNEL_SCALE, 0.5), 24, 1) == (MAX_KERNEL_SCALE, 0.5)


def test_front_end_bound_reaches_the_torch_op():
    torch = pytest.importorskip("torch")
    import hdao_diff.torch as hdt

    z = torch.full((1, 1, 24, 1), 2.0)
    for kernel in ("native", "compiled", "plain"):
        with pytest.raises(ParameterError, match="kernel_scale"):
            hdt.hdao(z, 0.07, 0.003, 2.0, kernel_scale=(306783378.1, 1.0), kernel=kernel)


@pytest.mark.parametrize("ks", [(306783378.1, 1.0), (1.0, 306783378.1), (-306783378.1, 1.0),
                                (3.0e8, 3.0e8)])
def test_offsets_at_the_int32_limit_clamp_like_the_definition(ks):
    """Gather offsets up to int32's limit (lanes added in 64 bits) read the border texels: the
    forward equals the reference, which clamps unbounded integers."""
    h, w = 9, 7
    z, n = _scene(h, w, seed=3)
    z[2, 3] = np.inf
    rec = recipe(4, ks)
    assert max(abs(v) for g in rec.gathers for v in g) > 2**31 - 10**8
    for soft in (None, 0.3):
        cfg = nat.config(rec, h, w, normals=True, soft=soft is not None)
        p = nat.params_vector(*PARAMS, soft)
        got = nat.forward(cfg, z[None], p, n[None])[0]
        want = ref.reference_hdao(z, *PARAMS[:3], quality=4, kernel_scale=ks, normals=n,
                                  normal_scale=PARAMS[3], accept_angle=PARAMS[4],
                                  temperature=soft)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_vjp_at_a_huge_row_scale_is_deterministic_and_right():
    """(1, 1.6e8) on a (24, 1) float32 image: every sample row clamps, so the VJP equals that
    at scale (1, 100) bit for bit, at any thread count, on every run."""
    h, w = 24, 1
    z, _ = _scene(h, w, seed=5, dtype=np.float32)
    g = np.random.default_rng(6).standard_normal((1, h, w)).astype(np.float32)
    p = nat.params_vector(*PARAMS, 0.3, dtype=np.float32)

    def vjp(ks, n_threads):
        cfg = nat.config(recipe(4, ks), h, w, soft=True, n_threads=n_threads)
        return nat.vjp(cfg, z[None], p, g)

    want = vjp((1.0, 100.0), 1)
    assert np.abs(want[0]).max() > 0
    for n_threads in (1, 2, 3, 3, 3):
        got = vjp((1.0, 1.6e8), n_threads)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[2], want[2])


def test_offsets_beyond_32_bits_are_a_parameter_error():
    rec = recipe(1, (1e10, 1.0))
    with pytest.raises(ParameterError, match="kernel_scale"):
        nat.config(rec, 4, 4)


@pytest.mark.parametrize("hw", [(0, 4), (4, 0), (nat.MAX_SIDE + 1, 1), (1, nat.MAX_SIDE + 1),
                                (1 << 17, 1 << 18)])
def test_image_size_bounds(hw):
    with pytest.raises(ShapeError, match="h, w"):
        nat.config(recipe(1, (1.0, 1.0)), *hw)


@pytest.mark.parametrize("dtype,temperature", [(np.float64, 1e-306), (np.float64, 1e300),
                                               (np.float32, 1e-40), (np.float32, 1e29)])
def test_temperatures_the_kernel_cannot_represent_are_parameter_errors(dtype, temperature):
    """Too small: an inverse temperature overflows; too large: sky's pairs would no longer be
    dropped. Either is a ParameterError, never NaN or a silently different AO."""
    z, _ = _scene(5, 6, dtype=dtype)
    z[2, 2] = np.inf
    cfg = nat.config(recipe(2, (1.0, 1.0)), 5, 6, soft=True)
    p = nat.params_vector(1.0, 0.0, *PARAMS[2:], temperature, dtype=dtype)
    with pytest.raises(ParameterError, match="temperature"):
        nat.forward(cfg, z[None], p)
    nearer = temperature * (1e10 if temperature < 1 else 1e-6)
    fine = nat.params_vector(1.0, 0.0, *PARAMS[2:], nearer, dtype=dtype)
    assert np.isfinite(nat.forward(cfg, z[None], fine)).all()


# --------------------------------------------------------------------------------------------
# Empty batches


@pytest.mark.parametrize("normals", [False, True])
def test_empty_batch_returns_empty_results(normals):
    h, w = 6, 5
    cfg = nat.config(recipe(2, (1.0, 1.0)), h, w, normals=normals, soft=True)
    z = np.zeros((0, h, w))
    n = np.zeros((0, 3, h, w)) if normals else None
    p = np.zeros((0, nat.NPARAM))
    ao, res = nat.forward(cfg, z, p, n, residual=True)
    assert ao.shape == (0, h, w) and res.shape == (0, 2, h, w)
    ao, t_ao = nat.jvp(cfg, z, p, t_z=np.zeros((0, 2, h, w)), normals=n)
    assert t_ao.shape == (0, 2, h, w)
    gz, gn, gp = nat.vjp(cfg, z, p, np.zeros((0, h, w)), n)
    assert gz.shape == (0, h, w) and gp.shape == (0, nat.NPARAM)
    assert gn is None if not normals else gn.shape == (0, 3, h, w)


# --------------------------------------------------------------------------------------------
# Threads and environment variables (NumPy-only subprocesses)


def _run(code: str, **env) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items()
            if not k.startswith("HDAO_") or k == nat.LIB_ENV}
    full.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=full, cwd=ROOT, timeout=120)


_OUTPUTS = """
import json, sys, numpy as np
from hdao_diff import _native as nat
from hdao_diff._pattern import recipe
rng = np.random.default_rng(0)
h, w = 64, 23
z = 2.0 + 0.05 * rng.standard_normal((1, h, w)); n = rng.standard_normal((1, 3, h, w))
g = rng.standard_normal((1, h, w)); tz = rng.standard_normal((1, 2, h, w))
p = nat.params_vector(0.07, 0.00312, 2.14, 0.3, 0.9, 0.2)
def run(nt):
    cfg = nat.config(recipe(4, (1.0, 1.0)), h, w, normals=True, soft=True, n_threads=nt)
    out = [nat.forward(cfg, z, p, n), nat.jvp(cfg, z, p, tz, normals=n)[1],
           *nat.vjp(cfg, z, p, g, n)]
    return [a.tobytes().hex() for a in out]
"""


@pytest.mark.parametrize("fail_after", ["0", "1", "2"])
def test_failed_thread_start_falls_back_to_fewer_threads(fail_after):
    code = _OUTPUTS + "print(json.dumps([run(1) == run(n) for n in (4, 2, 4)]))"
    run = _run(code, HDAO_TEST_FAIL_THREAD_START=fail_after)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout) == [True, True, True]


_ENV_CHECK = """
import json, hdao_diff
from hdao_diff import _native as nat
from hdao_diff._errors import ParameterError
out = {}
try:
    nat.load(); out["load"] = "ok"
except ParameterError as e:
    out["load"] = "ParameterError: " + str(e)
info = hdao_diff.kernel_info()
out["cpu"], out["why"], out["native"] = info["cpu"], info["why"], info["native"]
print(json.dumps(out))
"""


def _cpu_isas() -> list[str]:
    return ["baseline", "avx2", "avx512"][: ["baseline", "avx2", "avx512"].index(nat.isa()) + 1]


@pytest.mark.parametrize("var,value,match", [
    ("HDAO_NUM_THREADS", "abc", "HDAO_NUM_THREADS: expected a whole number"),
    ("HDAO_NUM_THREADS", "-1", "HDAO_NUM_THREADS: expected a whole number"),
    ("HDAO_NUM_THREADS", "0", "HDAO_NUM_THREADS: expected a whole number"),
    ("HDAO_NUM_THREADS", "3x", "HDAO_NUM_THREADS: expected a whole number"),
    ("HDAO_ISA", "garbage", "HDAO_ISA: expected one of baseline, avx2, avx512"),
    ("HDAO_ISA", "AVX2", "HDAO_ISA: expected one of"),
])
def test_bad_environment_is_a_typed_error(var, value, match):
    out = json.loads(_run(_ENV_CHECK, **{var: value}).stdout)
    assert out["load"].startswith("ParameterError: ") and match in out["load"]
    assert out["cpu"].startswith("error: ") and match in out["cpu"]
    assert match in out["why"] and out["native"]["invalid_environment"]


def test_an_isa_the_cpu_lacks_is_a_typed_error():
    missing = [i for i in ("avx2", "avx512") if i not in _cpu_isas()]
    if not missing:
        pytest.skip("this CPU runs every copy")
    out = json.loads(_run(_ENV_CHECK, HDAO_ISA=missing[-1]).stdout)
    assert f"HDAO_ISA: this CPU cannot run '{missing[-1]}'" in out["load"]


@pytest.mark.parametrize("var,value", [("HDAO_NUM_THREADS", "3"), ("HDAO_NUM_THREADS", " 2 "),
                                       ("HDAO_ISA", "baseline"), ("HDAO_NUM_THREADS", "")])
def test_good_environment_is_reported(var, value):
    out = json.loads(_run(_ENV_CHECK, **{var: value}).stdout)
    assert out["load"] == "ok" and out["cpu"] == "native"
    if var == "HDAO_ISA":
        assert out["native"]["isa"] == value
    elif value.strip():
        assert out["native"]["threads"] == int(value)


def test_nan_is_never_silent():
    """The front-ends reject NaN in z before the kernel; at the C level a NaN depth is left
    unoccluded like sky and spreads no NaN."""
    z, _ = _scene(6, 7)
    z[3, 3] = np.nan
    cfg = nat.config(recipe(2, (1.0, 1.0)), 6, 7, soft=True)
    ao = nat.forward(cfg, z[None], nat.params_vector(*PARAMS, 0.3))
    assert np.isfinite(ao).all() and ao[0, 3, 3] == 1.0


def test_kept_scratch_never_changes_results():
    """The kernel keeps large scratch blocks between calls and hands them to later calls with
    an earlier call's contents: results are bit for bit those of fresh memory, and
    `release_native_scratch` frees what is kept."""
    from hdao_diff import kernel_info, release_native_scratch

    h, w = 240, 320  # planes above the size the kernel starts keeping
    cfg = nat.config(recipe(4, (2.0, 2.0)), h, w, normals=True, soft=True)
    p = nat.params_vector(*PARAMS, 0.3)[None]
    px = np.sort(np.random.default_rng(3).choice(h * w, 4000, replace=False))

    def run(seed):
        z, n = _scene(h, w, seed=seed)
        g = np.random.default_rng(seed).standard_normal((1, h * w))
        outs = [nat.forward(cfg, z[None], p, normals=n[None]),
                *nat.vjp(cfg, z[None], p, g.reshape(1, h, w), normals=n[None]),
                nat.forward(cfg, z[None], p, normals=n[None], pixels=px),
                *nat.vjp(cfg, z[None], p, g[:, px], normals=n[None], pixels=px)]
        return [np.asarray(o).copy() for o in outs]

    kept = lambda: kernel_info()["native"]["scratch_kept_bytes"]
    release_native_scratch()
    assert kept() == 0
    fresh = run(1)
    assert kept() > 0
    run(2)  # leaves other contents in the kept blocks
    again = run(1)
    for a, b in zip(fresh, again, strict=True):
        np.testing.assert_array_equal(a, b)
    release_native_scratch()
    assert kept() == 0
