"""Command-line entry points. ``hdao-render`` (:func:`render_main`) renders ground truth."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence

import numpy as np

__all__ = ["render_main", "save_preview"]


class _OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad argument as one line on stderr (exit code 2)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _render_parser() -> argparse.ArgumentParser:
    from .scenes import BUILTIN, DEFAULT_SCENE

    p = _OneLineParser(
        prog="hdao-render",
        description=(
            "Render ray-traced ground truth (camera-space Z, AO, AO variance, and the effects a "
            "scene declares: normals, MSAA depth, mask) with Mitsuba 3, one EXR + JSON sidecar "
            "+ PNG preview per view. Existing files are reused when every render input matches."
        ),
    )
    p.add_argument(
        "--scene",
        default=DEFAULT_SCENE,
        metavar="NAME|PATH.xml",
        help=f"built-in scene ({', '.join(BUILTIN)}) or a Mitsuba 3 XML file whose sensors are "
        f"the views (default: {DEFAULT_SCENE})",
    )
    p.add_argument(
        "--resolution",
        default="256",
        metavar="W[xH]",
        help="image size in pixels, e.g. 256 (square) or 320x240 (default: 256)",
    )
    p.add_argument(
        "--spp",
        type=int,
        default=256,
        metavar="N",
        help="AO rays per pixel; the AO noise std falls like 1/sqrt(N) (default: 256)",
    )
    p.add_argument(
        "--radius",
        type=float,
        default=None,
        metavar="R",
        help="world-space AO radius: occluders further than R along a ray do not count "
        "(default: the scene's own, e.g. 0.5 m for crevices)",
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="random seed of the AO rays (default: 0)"
    )
    p.add_argument(
        "--views",
        type=int,
        default=1,
        metavar="K",
        help="render the scene's first K views; with K=1 the file is <scene>.exr, otherwise "
        "<scene>.view<k>.exr (default: 1)",
    )
    p.add_argument("--out", default="out", metavar="DIR", help="output directory (default: out)")
    p.add_argument(
        "--force", action="store_true", help="re-render even when a matching render exists"
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def save_preview(gbuffer, path: str | os.PathLike[str], title: str = "") -> None:
    """PNG with AO and camera Z side by side (plus normals / mask / MSAA spread if present)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .exr import atomic_path

    panels = [("AO", gbuffer.ao, "gray", (0.0, 1.0))]
    z = np.where(np.isfinite(gbuffer.z), gbuffer.z, np.nan)
    finite = z[np.isfinite(z)]
    zlim = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    panels.append(("camera Z (sky blank)", z, "viridis", zlim))
    if gbuffer.normals is not None:
        panels.append(("normals (camera space)", np.moveaxis(gbuffer.normals, 0, -1), None, None))
    if gbuffer.mask is not None:
        panels.append(("mask (1 = HDAO applies)", gbuffer.mask, "gray", (0.0, 1.0)))
    if gbuffer.msaa is not None:
        ms = gbuffer.msaa
        fin = np.isfinite(ms)
        spread = np.where(fin, ms, -np.inf).max(0) - np.where(fin, ms, np.inf).min(0)
        full = fin.all(0)
        top = float(spread[full].max()) if full.any() else 1.0
        # pixels where only some samples hit show at the top of the scale
        spread = np.where(full, spread, np.where(fin.any(0), top, 0.0))
        panels.append(("MSAA Z spread (max - min)", spread, "magma", None))
    h, w = gbuffer.z.shape
    fig = Figure(figsize=(4.2 * len(panels), 4.2 * h / w + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    for k, (name, img, cmap, lim) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        if cmap is None:  # normals: map [-1, 1] to [0, 1] (RGB = x right, y up, -z towards viewer)
            rgb = np.clip(img * np.array([0.5, 0.5, -0.5]) + 0.5, 0.0, 1.0)
            ax.imshow(np.where(np.isfinite(z)[..., None], rgb, 1.0), interpolation="nearest")
        else:
            kwargs = {} if lim is None else {"vmin": lim[0], "vmax": lim[1]}
            im = ax.imshow(img, cmap=cmap, interpolation="nearest", **kwargs)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png")


def _render(args: argparse.Namespace) -> int:
    from . import groundtruth
    from .scenes import get_scene

    resolution = groundtruth.parse_resolution(args.resolution)
    if args.spp < 1:
        raise ValueError(f"--spp must be >= 1, got {args.spp}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if args.radius is not None and not (math.isfinite(args.radius) and args.radius > 0):
        raise ValueError(f"--radius must be finite and > 0, got {args.radius}")
    if args.views < 1:
        raise ValueError(f"--views must be >= 1, got {args.views}")
    scene = get_scene(args.scene, views=args.views)
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ValueError(f"--out {args.out} exists and is not a directory")
    for view in range(len(scene.views)):
        gb = groundtruth.render_cached(
            scene,
            view,
            resolution,
            args.spp,
            args.radius,
            args.seed,
            args.out,
            force=args.force,
            progress=False if args.no_progress else True,
        )
        exr_path, _ = groundtruth.cache_paths(scene, view, args.out)
        png_path = os.path.splitext(exr_path)[0] + ".png"
        m = gb.meta
        save_preview(
            gb,
            png_path,
            f"{scene.name} view {view}  {resolution[0]}x{resolution[1]}  {m['spp']} spp  "
            f"radius {m['radius']:g}",
        )
        valid = gb.valid > 0
        noise = float(np.sqrt(gb.ao_var[valid].mean())) if valid.any() else 0.0
        state = "cached" if m.get("cached") else f"{m['render_seconds']:.2f} s"
        print(
            f"{exr_path}: {state}, mean AO {float(gb.ao[valid].mean()) if valid.any() else 1:.4f}"
            f", AO noise std {noise:.4f}, sky {1 - valid.mean():.1%}"
        )
    return 0


def render_main(argv: Sequence[str] | None = None) -> int:
    """``hdao-render``: parse ``argv`` (default ``sys.argv[1:]``), render, return 0.

    Bad input ends the process with one line on stderr and exit code 2.
    """
    parser = _render_parser()
    args = parser.parse_args(argv)
    from .exr import EXRError
    from .scenes import SceneError

    try:
        return _render(args)
    except (ValueError, SceneError, EXRError, OSError) as exc:
        parser.exit(2, f"hdao-render: error: {exc}\n")
    except KeyboardInterrupt:
        parser.exit(130, "hdao-render: interrupted\n")
    return 1  # pragma: no cover - parser.exit does not return
