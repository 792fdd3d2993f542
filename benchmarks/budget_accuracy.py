"""What a pixel budget costs in accuracy: the full-image hard MSE of the constants fitted on a
budget's sample, and of the grid's, against an all-pixels fit of the same view; writes
docs/budget_accuracy.md.

    python -m benchmarks.budget_accuracy                      # 512x512 and 960x540
    python -m benchmarks.budget_accuracy --sizes 256x256 --pixels 5000,auto

Each size renders one view of the scene whole (`hdao-render`, `--spp`, into the work
directory's cache), then runs `hdao-fit` on it with `--pixels all` and with each budget, in
child processes as a user runs them. The renders cover every pixel, so params.json's `mse_*`
keys are full-image errors for every run; the ratios divide a budgeted run's by the all-pixels
run's (fitted by fitted, grid by grid).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

from .scale import FIT, RENDER, ROOT, _child, _read


def _run(work: str, scene: str, size: str, spp: int, pixels: str) -> dict:
    out = os.path.join(work, f"fit-{size}-{pixels}")
    wall, rss = _child(FIT, ["--scene", scene, "--views", "1", "--resolution", size,
                             "--spp", str(spp), "--cache", os.path.join(work, "cache"),
                             "--pixels", pixels, "--out", out, "--no-progress"])
    p = _read(os.path.join(out, "params.json"))
    return {"size": size, "pixels": pixels, "fitted": p["mse_fitted"], "grid": p["mse_grid"],
            "fitted_on": p["report"].get("pixels_fitted"), "wall": wall, "rss": rss}


def measure(scene: str, sizes: list[str], budgets: list[str], spp: int, work: str) -> list:
    rows = []
    for size in sizes:
        _child(RENDER, ["--scene", scene, "--views", "1", "--resolution", size, "--spp",
                        str(spp), "--out", os.path.join(work, "cache"), "--no-progress"])
        full = _run(work, scene, size, spp, "all")
        rows.append(full)
        for b in budgets:
            r = _run(work, scene, size, spp, b)
            r["fitted_ratio"], r["grid_ratio"] = r["fitted"] / full["fitted"], \
                r["grid"] / full["grid"]
            rows.append(r)
            print(r, flush=True)
    return rows


def table(rows: list[dict], args) -> str:
    lines = [
        "# A pixel budget's accuracy: full-image error against an all-pixels fit",
        "",
        f"Written by `python -m benchmarks.budget_accuracy --scene {args.scene} --sizes "
        f"{args.sizes} --pixels {args.pixels} --spp {args.spp}`: one view, rendered whole, "
        "fitted by `hdao-fit` at its defaults with each `--pixels`; hard MSE over the whole "
        "image (params.json's `mse_fitted`, `mse_grid`). The target a default budget is held "
        "to: at most 1.002x the all-pixels fit's, fitted and grid.",
        "",
        "| size | --pixels | pixels fitted | fitted MSE | grid MSE | fitted / all-pixels "
        "fitted | grid / all-pixels grid | whole hdao-fit, s | peak RSS, MiB |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        f_ratio, g_ratio = (f"{r[k]:.4f}x" if k in r else "1 (reference)"
                            for k in ("fitted_ratio", "grid_ratio"))
        lines.append(f"| {r['size']} | {r['pixels']} | {r['fitted_on']} | {r['fitted']:.6f} | "
                     f"{r['grid']:.6f} | {f_ratio} | {g_ratio} | "
                     f"{r['wall']:.1f} | {r['rss']:.0f} |")
    lines += ["", f"Machine: {os.cpu_count()} CPUs; measured {time.strftime('%Y-%m-%d')}.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.budget_accuracy",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default="crevices", help="built-in scene (default crevices)")
    p.add_argument("--sizes", default="512x512,960x540",
                   help="comma-separated resolutions (default 512x512,960x540)")
    p.add_argument("--pixels", default="30000,auto",
                   help="comma-separated budgets, hdao-fit's --pixels (default 30000,auto)")
    p.add_argument("--spp", type=int, default=256, help="ground-truth spp (default 256)")
    p.add_argument("--work", default=None, help="work directory (default: a temporary one)")
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "budget_accuracy.md"),
                   help="the Markdown table (default docs/budget_accuracy.md)")
    args = p.parse_args(argv)
    sys.path.insert(0, ROOT)
    from fit.exr import write_text

    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or tmp
        os.makedirs(work, exist_ok=True)
        rows = measure(args.scene, args.sizes.split(","), args.pixels.split(","), args.spp,
                       work)
    write_text(args.out, table(rows, args))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
