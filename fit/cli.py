"""Command-line entry points: ``hdao-render`` (:func:`render_main`) renders ground truth,
``hdao-fit`` (:func:`fit_main`) fits HDAO to it."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence

import numpy as np

__all__ = ["fit_main", "render_main", "save_preview"]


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


# ------------------------------------------------------------------------------ hdao-fit
def _kernel_scale(text: str) -> tuple[float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SX or SX,SY numbers, got {text!r}") from None
    if len(vals) not in (1, 2) or any(not v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected SX or SX,SY with values > 0, got {text!r}")
    return (vals[0], vals[-1])


def _channels(text: str) -> tuple[str, str, str]:
    parts = tuple(text.split(","))
    if len(parts) != 3 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected three channel names X,Y,Z, got {text!r}")
    return parts  # type: ignore[return-value]


def fit_parser() -> argparse.ArgumentParser:
    from .app import DEFAULT_RESOLUTION, DEFAULT_SPP
    from .scenes import BUILTIN, DEFAULT_SCENE
    from .solve import SOLVERS

    p = _OneLineParser(
        prog="hdao-fit",
        description=(
            "Fit HDAO's reject radius, accept radius and intensity (plus normal scale and accept "
            "angle where there are normals) to ray-traced AO, and hand the constants to the "
            "engine. Scenes are rendered with Mitsuba 3 (or reused from --cache); an engine's "
            "own buffers are read from EXR (--depth/--reference). The fit runs optimistix in "
            "soft mode under a temperature continuation and reports the exact (hard) shader's "
            "error against the sample's defaults and a grid search. Writes params.json, "
            "hdao_constants.hlsl, report.png and run.json. With no arguments: every view of "
            f"the default scene at {DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}."
        ),
    )
    s = p.add_argument_group("scenes (Mitsuba ground truth)")
    s.add_argument("--scene", action="append", metavar="NAME|PATH.xml",
                   help=f"scene to fit, repeatable: one shared parameter set over all of them "
                   f"(mean error) unless --per-scene. Built-ins: {', '.join(BUILTIN)}; default "
                   f"{DEFAULT_SCENE}")
    s.add_argument("--per-scene", action="store_true",
                   help="one parameter set per --scene, written to OUT/<scene>/ plus "
                   "OUT/summary.md; scenes of equal shapes are solved together with jax.vmap")
    s.add_argument("--views", type=int, default=None,
                   help="how many views of each scene to fit together (default: all)")
    s.add_argument("--resolution", default=f"{DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}",
                   metavar="W[xH]", help="fitting resolution (default %(default)s)")
    s.add_argument("--spp", type=int, default=DEFAULT_SPP,
                   help="ground-truth AO rays per pixel (default %(default)s)")
    s.add_argument("--seed", type=int, default=0, help="ground-truth random seed (default 0)")
    s.add_argument("--cache", default="out/cache",
                   help="ground-truth cache directory (default %(default)s)")
    s.add_argument("--weighting", choices=("uniform", "inverse_variance"), default="uniform",
                   help="residual weights: uniform, or 1 / (AO.var + floor)")
    b = p.add_argument_group("own buffers (EXR)")
    b.add_argument("--depth", action="append", metavar="D.exr",
                   help="depth buffer, repeatable (one per view, paired in order with "
                   "--reference); channel Z, else Y, else R")
    b.add_argument("--reference", action="append", metavar="AO.exr",
                   help="reference AO of the same view; channel AO, else Y, else R")
    b.add_argument("--normals", action="append", metavar="N.exr",
                   help="camera-space normals per view; channels N.X/N.Y/N.Z, else R/G/B")
    b.add_argument("--mask", action="append", metavar="M.exr",
                   help="per-view mask, channel mask: 1 where HDAO applies")
    b.add_argument("--depth-kind", choices=("hardware", "reversed", "linear"), default="linear",
                   help="depth encoding: hardware (0 near, 1 far), reversed (1 near, 0 far) or "
                   "linear camera Z; the far-plane clear value is sky (default %(default)s)")
    b.add_argument("--near", type=float, help="near plane (hardware / reversed depth)")
    b.add_argument("--far", type=float, help="far plane (hardware / reversed depth)")
    b.add_argument("--fov", type=float, default=None,
                   help="horizontal field of view in degrees; with --radius, narrows the "
                   "kernel-scale search to the AO radius projected to pixels")
    b.add_argument("--depth-channel", help="depth channel name (instead of Z/Y/R)")
    b.add_argument("--reference-channel", help="reference AO channel name (instead of AO/Y/R)")
    b.add_argument("--normals-channels", type=_channels, metavar="X,Y,Z",
                   help="normal channel names (instead of N.X,N.Y,N.Z / R,G,B)")
    b.add_argument("--mask-channel", help="mask channel name (instead of mask)")
    f = p.add_argument_group("fit")
    f.add_argument("--radius", type=float, default=None,
                   help="world-space AO radius: of the ground truth render (default: the "
                   "scene's), or of the reference for own buffers (with --fov)")
    f.add_argument("--quality", type=int, default=4, choices=(1, 2, 3, 4),
                   help="HDAO rings, 1..4 (default %(default)s)")
    f.add_argument("--kernel-scale", type=_kernel_scale, default=None, metavar="SX[,SY]",
                   help="fix the kernel scale at this resolution instead of searching a few "
                   "scales around the AO radius projected to pixels")
    f.add_argument("--solver", choices=SOLVERS, default="lm",
                   help="lm: Levenberg-Marquardt (default), gn: Gauss-Newton, dogleg, bfgs "
                   "(on the summed squares)")
    f.add_argument("--no-grid", action="store_true",
                   help="skip the grid-search baseline (the report then omits it)")
    f.add_argument("--out", default="out/fit",
                   help="directory for params.json, hdao_constants.hlsl, report.png, run.json "
                   "(default %(default)s)")
    f.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def _persistent_jax_cache(path: str) -> None:
    """Keep XLA's compiled solves between runs: most of a small fit is compilation, so a
    repeated `hdao-fit` (or `make demo`) is quick once it has run."""
    import jax

    jax.config.update("jax_compilation_cache_dir", os.path.abspath(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def fit_main(argv: Sequence[str] | None = None) -> int:
    """`hdao-fit`. Bad input or a failed fit: one line on stderr, a non-zero exit code, and no
    output file half-written (every output is written atomically, after the fit)."""
    parser = fit_parser()
    args = parser.parse_args(argv)
    _persistent_jax_cache(os.path.join(args.cache, "jax"))
    from hdao_diff import HDAOError

    from .app import run_fit, run_fit_buffers
    from .buffers import BufferError
    from .exr import EXRError
    from .groundtruth import parse_resolution
    from .scenes import DEFAULT_SCENE, SceneError

    common = dict(
        quality=args.quality,
        kernel_scale=args.kernel_scale,
        solver=args.solver,
        grid=not args.no_grid,
        out=args.out,
        progress=False if args.no_progress else None,
    )
    try:
        if args.depth or args.reference:
            if args.scene or args.per_scene:
                raise ValueError("--depth/--reference fit own buffers: drop --scene/--per-scene")
            channels = {k: getattr(args, k) for k in (
                "depth_channel", "reference_channel", "normals_channels", "mask_channel")
                if getattr(args, k)}
            run_fit_buffers(
                args.depth or [], args.reference or [], normals=args.normals, mask=args.mask,
                depth_kind=args.depth_kind, near=args.near, far=args.far, radius=args.radius,
                fov=args.fov, channels=channels, **common,
            )
        else:
            if args.per_scene and not args.scene:
                raise ValueError("--per-scene needs one or more --scene")
            run_fit(
                args.scene or [DEFAULT_SCENE],
                resolution=parse_resolution(args.resolution),
                spp=args.spp,
                radius=args.radius,
                seed=args.seed,
                views=args.views,
                per_scene=args.per_scene,
                weighting=args.weighting,
                cache=args.cache,
                **common,
            )
    except (HDAOError, SceneError, EXRError, BufferError, ValueError, OSError,
            RuntimeError) as exc:
        print(f"hdao-fit: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hdao-fit: interrupted", file=sys.stderr)
        return 130
    return 0
