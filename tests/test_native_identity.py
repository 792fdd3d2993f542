"""Bit identity of the native kernel: a committed hash of its outputs on fixed seeded cases.

Every case's outputs (forward, forward with residual, JVP with spatial and with parameter-only
tangents, VJP with and without the residual; float32 and float64; hard, soft with reflected
exponentials and soft too steep to reflect; with and without normals and mask) are hashed and
compared with tests/helpers/native_identity.json, at 1, 2 and 3 threads and on every SIMD code
path the CPU has (each forced with HDAO_ISA in its own process). A change of the kernel's
arithmetic changes a hash: a deliberate one rewrites the file in a commit of its own
(`python tests/test_native_identity.py --update`).

The inputs come from NumPy's seeded generator here, not from the shared scene helpers, so that
the hashes depend on the kernel alone.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hdao_diff import _native as nat
from hdao_diff._pattern import recipe

HASH_FILE = Path(__file__).parent / "helpers" / "native_identity.json"
ISA_ORDER = ("baseline", "avx2", "avx512")

# (name, quality, kernel_scale, (h, w), temperature or None, parameters)
# parameters: reject, accept, intensity, normal_scale, accept_angle
_P = (0.07, 0.00312, 2.14, 0.3, 0.9)
SCENES = [
    ("hard", 4, (1.0, 1.0), (37, 29), None, _P),
    ("soft_reflect", 4, (1.0, 1.0), (37, 29), 0.15, _P),
    ("soft_direct", 2, (1.3, 0.8), (23, 31), 0.004, (0.3, 0.01, 2.14, 0.3, 0.9)),
    ("soft_floors", 3, (0.7, 1.6), (19, 26), 0.3, (0.07, 0.0, 2.14, 0.3, 1.0)),
    ("soft_tiny", 2, (1.0, 1.0), (3, 40), 0.3, _P),
]
EFFECTS = [(False, False), (True, False), (False, True), (True, True)]
DTYPES = (np.float64, np.float32)
K = 5  # spatial tangents run in chunks: more than one chunk


def _inputs(h, w, seed, dtype):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    z = 2.0 + 0.4 * np.sin(xx / 5.0) * np.cos(yy / 7.0) + 0.03 * rng.standard_normal((h, w))
    z[rng.random((h, w)) < 0.08] = np.inf  # sky
    n = rng.standard_normal((3, h, w))
    n[2] = -np.abs(n[2]) - 0.5
    n[:, 0, 0] = 0.0  # a zero normal
    m = rng.random((h, w)) < 0.8
    g = rng.standard_normal((h, w))
    tz = np.where(np.isfinite(z), rng.standard_normal((K, h, w)), 0.0)
    tn = rng.standard_normal((K, 3, h, w))
    tp = rng.standard_normal((K, nat.NPARAM))
    tp[:, 5] = 0.0
    cast = [a.astype(dtype) for a in (z, n, g, tz, tn, tp)]
    return cast[0], cast[1], m, *cast[2:]


def case_outputs(n_threads: int):
    """{case name: its outputs in a fixed order} for every case, at n_threads."""
    out = {}
    for si, (name, q, ks, (h, w), t, params) in enumerate(SCENES):
        rec = recipe(q, ks)
        for normals, mask in EFFECTS:
            for dt in DTYPES:
                z, n, m, g, tz, tn, tp = _inputs(h, w, 100 + si, dt)
                # two batch items: the second with other parameters and a flipped image
                zb = np.stack([z, z[::-1]])
                nb = np.stack([n, n[:, ::-1]]) if normals else None
                mb = np.stack([m, m[::-1]]) if mask else None
                p1 = list(params)
                p1[0] *= 1.3
                p = np.stack([nat.params_vector(*params, t, dtype=dt),
                              nat.params_vector(*p1, None if t is None else 1.7 * t, dtype=dt)])
                cfg = nat.config(rec, h, w, normals=normals, mask=mask, soft=t is not None,
                                 n_threads=n_threads)
                gb = np.stack([g, -g])
                tzb, tpb = np.stack([tz, tz]), np.stack([tp, tp[::-1]])
                tnb = np.stack([tn, tn]) if normals else None
                ao, res = nat.forward(cfg, zb, p, nb, mb, residual=True)
                ao_j, t_ao = nat.jvp(cfg, zb, p, tzb, tnb, tpb, nb, mb)
                _, t_ao_p = nat.jvp(cfg, zb, p, t_params=tpb, normals=nb, mask=mb)
                vjp = nat.vjp(cfg, zb, p, gb, nb, mb)
                vjp_r = nat.vjp(cfg, zb, p, gb, nb, mb, res=res)
                vjp_p = nat.vjp(cfg, zb, p, gb, nb, mb, need_z=False, need_normals=False)
                key = f"{name}/n{int(normals)}m{int(mask)}/{np.dtype(dt).name}"
                out[key] = [ao, res, ao_j, t_ao, t_ao_p, *vjp, *vjp_r, vjp_p[2]]
    return out


def case_hashes(n_threads: int) -> dict[str, str]:
    hashes = {}
    for key, arrays in case_outputs(n_threads).items():
        h = hashlib.sha256()
        for a in arrays:
            if a is None:
                h.update(b"none")
            else:
                h.update(str(a.dtype).encode() + str(a.shape).encode())
                h.update(np.ascontiguousarray(a).tobytes())
        hashes[key] = h.hexdigest()
    return hashes


def _committed() -> dict[str, str]:
    return json.loads(HASH_FILE.read_text())["cases"]


def _compare(got: dict[str, str], what: str) -> None:
    want = _committed()
    assert sorted(got) == sorted(want), f"{what}: the case list changed"
    changed = [k for k in want if got[k] != want[k]]
    assert not changed, f"{what}: outputs changed bits in {len(changed)} cases: {changed}"


@pytest.fixture(scope="module", autouse=True)
def _library():
    assert nat.available(), nat.unavailable_reason()


@pytest.mark.parametrize("n_threads", [1, 2, 3])
def test_hash_at_every_thread_count(n_threads):
    _compare(case_hashes(n_threads), f"{n_threads} threads on {nat.isa()}")


def _isas_here() -> list[str]:
    return list(ISA_ORDER[: ISA_ORDER.index(nat.isa()) + 1])


@pytest.mark.parametrize("isa", ISA_ORDER)
def test_hash_on_every_simd_path(isa):
    if isa not in _isas_here():
        pytest.skip(f"this CPU runs {nat.isa()} at most")
    root = Path(__file__).resolve().parent.parent
    script = ("import sys, json; sys.path[:0] = [sys.argv[1], sys.argv[1] + '/tests'];"
              "import test_native_identity as t; from hdao_diff import _native as nat;"
              "print(json.dumps({'isa': nat.isa(), 'cases': t.case_hashes(2)}))")
    run = subprocess.run([sys.executable, "-c", script, str(root)], check=True,
                         capture_output=True, text=True, env={**os.environ, "HDAO_ISA": isa})
    got = json.loads(run.stdout)
    assert got["isa"] == isa
    _compare(got["cases"], isa)


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit("usage: python tests/test_native_identity.py --update")
    hashes = case_hashes(1)
    assert hashes == case_hashes(3), "not bit-identical across thread counts"
    HASH_FILE.write_text(json.dumps({"isa": nat.isa(), "cases": hashes}, indent=1,
                                    sort_keys=True) + "\n")
    print(f"wrote {len(hashes)} case hashes to {HASH_FILE}")
