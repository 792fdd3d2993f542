"""torch.compile(fullgraph=True) of `hdao` and of `HDAO` as the first call of a fresh process.

Each case runs in its own interpreter, so nothing (the native library, dynamo's caches) is
loaded before the compiled call: static and dynamic=True shapes, the module and the function,
the automatic kernel (native on CPU) and kernel="compiled". Values and the gradient of the
reject radius equal eager's in the same process; dynamic=True then takes a second image size.
aot_eager (dynamo and AOTAutograd, no C++ compile) by default; inductor in the slow cases.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-12

CODE = r"""
import json, sys
import torch
import hdao_diff.torch as hdt
from tests.helpers import scenes

what, dynamic, backend, kernel = sys.argv[1], sys.argv[2] == "1", sys.argv[3], sys.argv[4]
kernel = None if kernel == "auto" else kernel
opts = dict(quality=1, kernel_scale=(1.0, 1.0), temperature=0.2)
m = hdt.HDAO(**opts).double()
r = torch.tensor(0.07, dtype=torch.float64, requires_grad=True)


def fn(z):
    return hdt.hdao(z, r, 0.00312, 2.14, kernel=kernel, **opts)


f, leaf = (m, m.u_reject_radius) if what == "module" else (fn, r)
c = torch.compile(f, fullgraph=True, dynamic=dynamic, backend=backend)
out = {}
for h, w in ((12, 14), (11, 16)) if dynamic else ((12, 14),):
    z = torch.tensor(scenes.add_sky(scenes.random_field(h, w, seed=4), "blobs"))[None, None]
    got = c(z)  # the first call of the process: compiles
    (g_got,) = torch.autograd.grad(got.sum(), leaf)
    want = f(z)
    (g_want,) = torch.autograd.grad(want.sum(), leaf)
    out[f"{h}x{w}"] = dict(value=float((got - want).abs().max()),
                           grad=float((g_got - g_want).abs().max()), g=float(g_want.detach()),
                           occluded=int((want < 1).sum()))
print(json.dumps(out))
"""


def _run(what, dynamic, backend, kernel):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("HDAO_KERNEL", None)
    if kernel != "auto":
        env["HDAO_KERNEL"] = kernel  # the module follows it; the function gets kernel= too
    res = subprocess.run([sys.executable, "-c", CODE, what, "1" if dynamic else "0", backend,
                          kernel], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _check(out, dynamic):
    assert len(out) == (2 if dynamic else 1)
    for size, d in out.items():
        assert d["occluded"] >= 10, size
        assert abs(d["g"]) > 0, size
        assert d["value"] <= TOL and d["grad"] <= TOL * max(1.0, abs(d["g"])), (size, d)


FAST = [("module", False, "aot_eager", "auto"), ("function", True, "aot_eager", "auto")]
SLOW = [
    ("function", False, "aot_eager", "auto"),
    ("module", True, "aot_eager", "auto"),
    ("module", False, "aot_eager", "compiled"),
    ("function", True, "aot_eager", "compiled"),
    ("module", False, "inductor", "auto"),
    ("function", True, "inductor", "auto"),
]


def _id(case):
    what, dynamic, backend, kernel = case
    return f"{what}-{'dynamic' if dynamic else 'static'}-{backend}-{kernel}"


@pytest.mark.parametrize("case", FAST, ids=[_id(c) for c in FAST])
def test_first_call_compiles(case):
    _check(_run(*case), case[1])


@pytest.mark.slow
@pytest.mark.parametrize("case", SLOW, ids=[_id(c) for c in SLOW])
def test_first_call_compiles_every_combination(case):
    _check(_run(*case), case[1])
