"""The native kernel at a pixel sample against the whole image, in one process.

For each kernel scale: the soft forward and the VJP (quality 4, float32) at 1920x1080 over the
whole image and at a seeded, stratified sample of `--pixels` pixels (`fit.pixel_sample`, 16-pixel
row segments), best of a few calls, with the ratio and the process's peak memory. Writes
docs/pixels.md atomically.

    python -m benchmarks.pixels [--pixels 28000] [--kernel-scale 1 15] [--out docs/pixels.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from collections.abc import Callable

import numpy as np

from fit.pixel_sample import sample_pixels
from hdao_diff import _native as nat
from hdao_diff._atomic import atomic_path
from hdao_diff._pattern import recipe
from tests.helpers.scenes import add_sky, random_field

H, W = 1080, 1920


def _best(n: int, fn: Callable[..., object], *args, **kwargs) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        times.append(time.perf_counter() - t0)
    return min(times)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run(budget: int, scales: list[float], repeats: int = 3) -> list[str]:
    z = add_sky(random_field(H, W, seed=1)).astype(np.float32)
    px = sample_pixels(np.isfinite(z), budget).pixels
    runs = 1 + int(np.count_nonzero((np.diff(px) != 1) | (px[1:] % W == 0)))
    z = z[None]
    rows = []
    for ks in scales:
        cfg = nat.config(recipe(4, (ks, ks)), H, W, soft=True)
        p = nat.params_vector(0.07 * ks, 0.00312, 2.14, 0.3, 0.98, 0.15, dtype=np.float32)[None]
        g_full = np.ones((1, H, W), np.float32)
        g_sub = np.ones((1, px.size), np.float32)
        fwd = _best(repeats, nat.forward, cfg, z, p)
        fwd_s = _best(repeats, nat.forward, cfg, z, p, pixels=px)
        vjp = _best(repeats, nat.vjp, cfg, z, p, g_full)
        vjp_s = _best(repeats, nat.vjp, cfg, z, p, g_sub, pixels=px)
        rows.append(f"| {ks:g} | {fwd * 1e3:.1f} | {fwd_s * 1e3:.1f} | {fwd / fwd_s:.1f}x | "
                    f"{vjp * 1e3:.1f} | {vjp_s * 1e3:.1f} | {vjp / vjp_s:.1f}x |")
    head = [
        "# The native kernel at a pixel sample",
        "",
        f"Regenerate: `python -m benchmarks.pixels --pixels {budget} --kernel-scale "
        f"{' '.join(f'{s:g}' for s in scales)}`.",
        "",
        f"{W}x{H}, quality 4, float32, soft (T = 0.15), {nat.default_threads()} threads, "
        f"{nat.isa()} kernel, {platform.processor() or platform.machine()}, "
        f"load average {os.getloadavg()[0]:.1f}. Sample: {px.size} pixels in {runs} row "
        f"segments. Best of {repeats} calls; ratios from the same run. Peak memory of the "
        f"process: {_peak_mb():.0f} MB.",
        "",
        "| kernel scale | forward, image (ms) | forward, sample (ms) | ratio | VJP, image (ms) "
        "| VJP, sample (ms) | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    return [*head, *rows, ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.pixels", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pixels", type=int, default=28000, help="sample size (default: 28000)")
    ap.add_argument("--kernel-scale", type=float, nargs="+", default=[1.0, 15.0])
    ap.add_argument("--out", default="docs/pixels.md")
    args = ap.parse_args(argv)
    text = "\n".join(run(args.pixels, args.kernel_scale))
    with atomic_path(args.out) as tmp, open(tmp, "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
