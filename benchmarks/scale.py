"""How `hdao-fit` scales with the view size, with and without the pixel budget; writes
docs/scale.md.

    python -m benchmarks.scale            # every row (tens of minutes on 2 cores)
    python -m benchmarks.scale --quick    # the two smallest rows
    python -m benchmarks.scale --rows 1080p,1080p-x8   # these rows, in this order

Rows: one view at 256x144, 960x540, 1920x1080 and 3840x2160 and 8 views at 1920x1080, each with
the budget (`--pixels`, default `hdao-fit`'s); without it (`--pixels all`) up to 960x540 only,
the larger sizes extrapolated in proportion to the pixel count (and marked so).

Each row runs as commands in child processes, the way a user runs them:
- engine buffers: `hdao-render` of the built-in scene's views, whole, at `--buffer-spp` (a low
  count: these stand for an engine's depth and AO, they are not timed); the fit then reads its
  EXRs with `--depth` / `--reference`, as it reads any engine's buffers;
- ground truth: `hdao-render` at the default spp, at the sample only (`--pixels`), or whole for
  a row without the budget; its run.json gives the seconds;
- the fit: `hdao-fit --depth ... --reference ... --pixels N`, grid baseline and outputs
  included; seconds from its params.json (fit, grid) and the child's wall time (the whole
  command), peak memory the child's maximum resident set size (`os.wait4`).
A warm-up fit of the smallest row runs first (not recorded), so the JAX compile cache in the
work directory is warm, as on a second run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# built-in scenes hold 3 views each: a row of more views takes them scene after scene
SCENES = ("crevices", "terrain", "detail")
# (name, width, height, views); the budget runs every row, the all-pixels run up to FULL_MAX
ROWS = [("256x144", 256, 144, 1), ("960x540", 960, 540, 1), ("1080p", 1920, 1080, 1),
        ("4K", 3840, 2160, 1), ("1080p-x8", 1920, 1080, 8)]
QUICK = ("256x144", "960x540")
FULL_MAX = 960 * 540


def _child(code: str, argv: list[str]) -> tuple[float, float]:
    """Run ``code`` with ``argv`` in a child Python; (wall seconds, peak RSS in MiB)."""
    cmd = [sys.executable, "-c", code, *argv]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = proc.stdout.read() if proc.stdout else b""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}):\n"
                           f"{out.decode(errors='replace')[-3000:]}")
    return wall, usage.ru_maxrss / 1024.0  # kilobytes on Linux


RENDER = "import sys; from fit.cli import render_main; sys.exit(render_main(sys.argv[1:]))"
FIT = "import sys; from fit.cli import fit_main; sys.exit(fit_main(sys.argv[1:]))"


def _read(path: str) -> dict:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _split(views: int) -> list[tuple[str, int]]:
    """(scene, view count) pairs making up ``views`` views."""
    out = []
    for name in SCENES:
        if views <= 0:
            break
        out.append((name, min(views, 3)))
        views -= 3
    if views > 0:
        raise ValueError(f"at most {3 * len(SCENES)} views")
    return out


def _renders(out: str, w: int, h: int, views: int, extra: list[str]) -> float:
    """`hdao-render` of ``views`` views into ``out/<scene>``; the seconds its run.json gives."""
    seconds = 0.0
    for name, n in _split(views):
        d = os.path.join(out, name)
        _child(RENDER, ["--scene", name, "--views", str(n), "--resolution", f"{w}x{h}",
                        "--out", d, "--no-progress", *extra])
        seconds += float(_read(os.path.join(d, "run.json"))["seconds_total"])
    return seconds


def _buffers(work: str, w: int, h: int, views: int, spp: int) -> list[str]:
    """The engine buffers of a size: one whole render per view, reused across rows."""
    from fit.groundtruth import cache_paths
    from fit.scenes import get_scene

    out = os.path.join(work, f"buffers-{w}x{h}-{views}")
    paths = [cache_paths(get_scene(name, views=n), v, os.path.join(out, name))[0]
             for name, n in _split(views) for v in range(n)]
    if not all(os.path.exists(p) for p in paths):
        _renders(out, w, h, views, ["--spp", str(spp)])
    return paths


def _groundtruth(work: str, tag: str, w: int, h: int, views: int, pixels: str) -> float:
    """Seconds of the ground-truth renders at the default spp (render time, all views)."""
    extra = ["--force"] + (["--pixels", pixels] if pixels != "all" else [])
    return _renders(os.path.join(work, f"gt-{tag}"), w, h, views, extra)


def _fit(work: str, tag: str, exrs: list[str], pixels: str) -> dict:
    out = os.path.join(work, f"fit-{tag}")
    meta = _read(os.path.splitext(exrs[0])[0] + ".json")  # the scene's camera and AO radius
    argv = ["--fov", f"{meta['camera']['fov']:g}", "--radius", f"{meta['radius']:g}",
            "--pixels", pixels, "--out", out, "--cache", os.path.join(work, "cache"),
            "--no-progress"]
    for p in exrs:
        argv += ["--depth", p, "--reference", p]
    wall, rss = _child(FIT, argv)
    params = _read(os.path.join(out, "params.json"))
    return {"wall": wall, "rss": rss, "fit": params["seconds"],
            "grid": params.get("seconds_grid"), "mse_fitted": params["mse_fitted"],
            "mse_grid": params.get("mse_grid"),
            "pixels": params["report"].get("pixels_fitted")}


def _per_view(pixels: str, views: int) -> str:
    """The budget a view of a fit over ``views`` views gets (``auto`` resolved as hdao-fit
    does), as its ``--pixels`` text; the ground truth is traced at that sample."""
    from fit._options import AUTO, view_budget

    return str(view_budget(AUTO, views)) if pixels == AUTO else pixels


def measure(names, *, pixels: str, buffer_spp: int, work: str, done=print) -> list[dict]:
    """The table's rows, in the order of ``names``: one with the budget per name, one without
    where the size allows; ``done(results)`` after each."""
    rows = [next(r for r in ROWS if r[0] == n) for n in names]
    _fit(work, "warmup", _buffers(work, *ROWS[0][1:], buffer_spp), pixels)
    results = []
    for name, w, h, views in rows:
        exrs = _buffers(work, w, h, views, buffer_spp)
        runs = [pixels] + (["all"] if w * h <= FULL_MAX and views == 1 else [])
        for px in runs:
            tag = f"{name}-{px}"
            per_view = _per_view(px, views)
            row = {"name": name, "resolution": f"{w}x{h}", "views": views, "budget": px,
                   "per_view": per_view,
                   "render": _groundtruth(work, tag, w, h, views, per_view)}
            try:
                row.update(_fit(work, tag, exrs, px))
            except RuntimeError as exc:  # a refused fit is a result of the table
                row["failed"] = str(exc).strip().splitlines()[-1]
            print(json.dumps(row), flush=True)
            results.append(row)
            done(results)
    return results


def _extrapolated(results: list[dict]) -> list[dict]:
    """All-pixels rows for the sizes not run: the largest measured one, scaled by pixels."""
    full = [r for r in results if r["budget"] == "all" and "failed" not in r]
    if not full:
        return []
    base = max(full, key=lambda r: r["pixels"] or 0)
    bw, bh = map(int, base["resolution"].split("x"))
    out = []
    for name, w, h, views in ROWS:
        if w * h <= FULL_MAX and views == 1:
            continue
        k = w * h * views / (bw * bh)
        out.append({"name": name, "resolution": f"{w}x{h}", "views": views, "budget": "all",
                    "render": base["render"] * k, "fit": base["fit"] * k,
                    "grid": (base["grid"] or 0) * k, "wall": base["wall"] * k,
                    "rss": None, "extrapolated": True})
    return out


def table(results: list[dict], missing: list[str], args) -> str:
    lines = [
        "# Scale: one view to 4K and 8 views at 1080p, with and without the pixel budget",
        "",
        f"Written by `python -m benchmarks.scale` (budget `--pixels {args.pixels}`, scenes "
        f"{', '.join(SCENES)}: their views in turn, crevices' first; the fit at its defaults: "
        "quality 4, LM, grid baseline, with the first view's field of view and AO radius). "
        "Engine buffers: "
        f"`hdao-render` of the scene's views, whole, at {args.buffer_spp} spp, passed to "
        "`hdao-fit` with `--depth` / `--reference` (the same EXR: its `Z` and `AO`). Ground "
        "truth: `hdao-render` at the default spp, at the sample only with the budget (whole "
        "without); seconds from its run.json, all views. Fit and grid: params.json's seconds; "
        "whole command: the `hdao-fit` child's wall time (warm JAX compile cache, outputs "
        "included); peak memory: that child's maximum resident set size.",
        "",
        "| views | resolution | budget | ground truth, s | fit, s | grid, s | whole hdao-fit, s |"
        " s per view | peak RSS, MiB |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results + _extrapolated(results):
        ex = " (extrapolated)" if r.get("extrapolated") else ""
        if "failed" in r:
            lines.append(f"| {r['views']} | {r['resolution']} | {r['budget']} | "
                         f"{r['render']:.1f} | failed: {r['failed']} | | | | |")
            continue
        grid = f"{r['grid']:.1f}" if r.get("grid") is not None else "-"
        rss = f"{r['rss']:.0f}" if r.get("rss") else "-"
        budget = r["budget"] if r.get("per_view", r["budget"]) == r["budget"] else \
            f"{r['budget']} ({r['per_view']} a view)"
        lines.append(f"| {r['views']} | {r['resolution']} | {budget}{ex} | "
                     f"{r['render']:.1f} | {r['fit']:.1f} | {grid} | {r['wall']:.1f} | "
                     f"{r['wall'] / r['views']:.1f} | {rss} |")
    lines += ["", "Extrapolated rows scale the largest all-pixels row measured by the pixel "
              "count (renders, fit and grid grow with every pixel without the budget); their "
              "memory is not estimated."]
    if missing:
        lines += ["", f"Rows not measured in this run: {', '.join(missing)}."]
    lines += ["", f"Machine: {os.cpu_count()} CPUs; measured {time.strftime('%Y-%m-%d')}.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="the two smallest rows only")
    p.add_argument("--rows", default=None,
                   help=f"comma-separated rows out of {', '.join(r[0] for r in ROWS)}")
    p.add_argument("--pixels", default="auto",
                   help="the budget: hdao-fit's --pixels (default auto, hdao-fit's own)")
    p.add_argument("--buffer-spp", type=int, default=16,
                   help="spp of the renders standing for engine buffers (default 16)")
    p.add_argument("--work", default=None, help="work directory (default: a temporary one)")
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "scale.md"),
                   help="the Markdown table (default docs/scale.md)")
    args = p.parse_args(argv)
    known = [r[0] for r in ROWS]
    names = QUICK if args.quick else (args.rows.split(",") if args.rows else known)
    bad = [n for n in names if n not in known]
    if bad:
        p.error(f"--rows: unknown {', '.join(bad)} (choose from {', '.join(known)})")
    sys.path.insert(0, ROOT)
    from fit.exr import write_text

    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or tmp
        os.makedirs(work, exist_ok=True)

        saved = os.path.join(work, "results.json")  # rows of earlier runs in this work dir
        earlier = [r for r in (_read(saved) if os.path.exists(saved) else [])
                   if r["name"] not in names]

        def done(results: list[dict]) -> None:  # the table so far: a cut-short run keeps it
            rows = sorted(earlier + results, key=lambda r: known.index(r["name"]))
            write_text(saved, json.dumps(rows))
            measured = {r["name"] for r in rows}
            write_text(args.out, table(rows, [n for n in known if n not in measured], args))
            print(f"wrote {args.out}", flush=True)

        measure(names, pixels=args.pixels, buffer_spp=args.buffer_spp, work=work, done=done)
    return 0


if __name__ == "__main__":
    sys.exit(main())
