"""Milliseconds of the emitted HDAO pass per frame through wgpu; writes docs/shaders.md.

    python -m benchmarks.shaders              # 1920x1080, every quality level
    python -m benchmarks.shaders --size 640x360 --repeats 3

On the adapter wgpu picks (lavapipe, Mesa's CPU Vulkan device, where there is no GPU): each
language's compute form and WGSL's full-screen fragment pass at every quality level, baked constants
(the sample's defaults), linear depth, no normals; plus the highest quality with normals and a mask.
Each figure is the median of `--repeats` passes, each submitted alone and waited for, after one
warm-up (which compiles the pipeline). For scale, the native CPU kernel's hard mode on the same
frame (torch, float32, this machine's threads).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from benchmarks.bench import scene
from hdao_diff import DEFAULTS, QUALITIES, atomic_path, default_kernel_scale
from hdao_diff.shaders import Runner, adapter_name, emit

ROOT = Path(__file__).resolve().parent.parent
FORMS = (("hlsl", "compute"), ("glsl", "compute"), ("wgsl", "compute"), ("wgsl", "fragment"))


def _params(quality: int, w: int, h: int) -> dict:
    return {**{k: DEFAULTS[k] for k in ("reject_radius", "accept_radius", "intensity",
                                        "normal_scale", "accept_angle")},
            "quality": quality, "kernel_scale": list(default_kernel_scale(w, h)),
            "resolution": [w, h]}


def _native_ms(z, normals, mask, quality, repeats) -> float:
    import torch

    from hdao_diff.torch import hdao

    zt = torch.from_numpy(z.astype(np.float32))[None, None]
    kw = {}
    if normals is not None:
        kw = dict(normals=torch.from_numpy(normals.astype(np.float32))[None],
                  mask=torch.from_numpy(mask)[None, None])
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        hdao(zt, quality=quality, kernel="native", **kw)
        if i:
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="1920x1080", help="W x H (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=5, help="timed passes per row (default 5)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "shaders.md"))
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    z = scene(w, h)
    rng = np.random.default_rng(1)
    normals = np.stack([0.2 * rng.standard_normal((h, w)), 0.2 * rng.standard_normal((h, w)),
                        -np.ones((h, w))])
    mask = rng.random((h, w)) < 0.9
    load = [os.getloadavg()[0]]
    rows = []
    cases = [(q, False) for q in QUALITIES] + [(QUALITIES[-1], True)]
    for quality, effects in cases:
        p = _params(quality, w, h)
        extra = dict(normals=normals.astype(np.float32), mask=mask) if effects else {}
        row = {"quality": quality, "effects": "normals, mask" if effects else "none"}
        for lang, stage in FORMS:
            src = emit(p, lang, normals=effects, mask=effects,
                       stage=stage if lang == "glsl" else None)
            run = Runner(src, stage)
            row[f"{lang} {stage}"] = statistics.median(run.time_ms(z, repeats=a.repeats,
                                                                   **extra))
            print(f"q{quality} {row['effects']} {lang} {stage}: {row[f'{lang} {stage}']:.1f} ms",
                  flush=True)
        row["native CPU kernel"] = _native_ms(z, normals if effects else None, mask, quality,
                                              a.repeats)
        rows.append(row)
    load.append(os.getloadavg()[0])
    keys = [f"{lang} {stage}" for lang, stage in FORMS] + ["native CPU kernel"]
    sx, sy = default_kernel_scale(w, h)
    lines = [
        "# The emitted shaders' timings",
        "",
        "Written by `python -m benchmarks.shaders` (do not edit by hand). Milliseconds per "
        f"{w}x{h} frame, the median of {a.repeats} passes each submitted alone and waited for, "
        "after a warm-up; baked constants (the sample's defaults, kernel scale "
        f"({sx:g}, {sy:g})), linear depth.",
        "",
        f"Adapter: {adapter_name()}; CPU: {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, load average {load[0]:.1f} at the start and {load[1]:.1f} "
        "at the end (lavapipe and the native kernel share those cores with whatever else "
        "runs: compare figures of one run). No "
        "machine with a Vulkan GPU was at hand for these figures: on a GPU the pass is a "
        "full-screen pass like any other, and `hdao_diff.shaders.Runner.time_ms` measures it "
        "there the same way.",
        "",
        "| quality | effects | " + " | ".join(keys) + " |",
        "|---|---|" + "---|" * len(keys),
    ]
    for r in rows:
        lines.append(f"| {r['quality']} | {r['effects']} | "
                     + " | ".join(f"{r[k]:.1f}" for k in keys) + " |")
    lines += ["", "The native CPU kernel is hdao_diff's own C++ hard mode (`kernel=\"native\"`) "
              "on the same frame, for scale: lavapipe runs the shader on the same CPU cores."]
    text = "\n".join(lines) + "\n"
    with atomic_path(a.out, ".md") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main()
