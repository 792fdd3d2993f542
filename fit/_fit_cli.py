"""`hdao-fit`: argument parsing and error reporting around `fit.app.run_fit`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .app import DEFAULT_RESOLUTION, DEFAULT_SPP


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _kernel_scale(text: str) -> tuple[float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SX or SX,SY numbers, got {text!r}") from None
    if len(vals) not in (1, 2) or any(not v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected SX or SX,SY with values > 0, got {text!r}")
    return (vals[0], vals[-1])


def fit_parser() -> argparse.ArgumentParser:
    from .scenes import BUILTIN, DEFAULT_SCENE
    from .solve import SOLVERS

    p = _OneLineParser(
        prog="hdao-fit",
        description=(
            "Fit HDAO's reject radius, accept radius and intensity (plus normal scale and accept "
            "angle on scenes that declare normals) to ray-traced AO. Renders the ground truth "
            "with Mitsuba 3 (or reuses it from --cache), fits with optimistix in soft mode under "
            "a temperature continuation, and reports the exact (hard) shader's error against "
            "the sample's defaults and a grid search. With no arguments: the default scene at "
            f"{DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}."
        ),
    )
    p.add_argument("--scene", action="append", metavar="NAME|PATH.xml",
                   help=f"scene to fit, repeatable: one shared parameter set is fitted over all "
                   f"of them (mean error). Built-ins: {', '.join(BUILTIN)}; default "
                   f"{DEFAULT_SCENE}")
    p.add_argument("--resolution", default=f"{DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}",
                   metavar="W[xH]", help="fitting resolution (default %(default)s)")
    p.add_argument("--spp", type=int, default=DEFAULT_SPP,
                   help="ground-truth AO rays per pixel (default %(default)s)")
    p.add_argument("--radius", type=float, default=None,
                   help="world-space AO radius of the ground truth (default: the scene's)")
    p.add_argument("--seed", type=int, default=0, help="ground-truth random seed (default 0)")
    p.add_argument("--views", type=int, default=1,
                   help="views of each scene to fit together (default %(default)s)")
    p.add_argument("--quality", type=int, default=4, choices=(1, 2, 3, 4),
                   help="HDAO rings, 1..4 (default %(default)s)")
    p.add_argument("--kernel-scale", type=_kernel_scale, default=None, metavar="SX[,SY]",
                   help="fix the kernel scale at this resolution instead of searching a few "
                   "scales around the AO radius projected to pixels")
    p.add_argument("--solver", choices=SOLVERS, default="lm",
                   help="lm: Levenberg-Marquardt (default), gn: Gauss-Newton, dogleg, bfgs "
                   "(on the summed squares)")
    p.add_argument("--weighting", choices=("uniform", "inverse_variance"), default="uniform",
                   help="residual weights: uniform, or 1 / (AO.var + floor)")
    p.add_argument("--no-grid", action="store_true",
                   help="skip the grid-search baseline (the report then omits it)")
    p.add_argument("--out", default="out/fit",
                   help="directory for params.json, report.png, run.json (default %(default)s)")
    p.add_argument("--cache", default="out/cache",
                   help="ground-truth cache directory (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def fit_main(argv: Sequence[str] | None = None) -> int:
    """`hdao-fit`. Bad input or a failed fit: one line on stderr, a non-zero exit code, and no
    output file half-written (every output is written atomically, after the fit)."""
    parser = fit_parser()
    args = parser.parse_args(argv)
    from hdao_diff import HDAOError

    from .app import run_fit
    from .exr import EXRError
    from .groundtruth import parse_resolution
    from .scenes import DEFAULT_SCENE, SceneError

    try:
        run_fit(
            args.scene or [DEFAULT_SCENE],
            resolution=parse_resolution(args.resolution),
            spp=args.spp,
            radius=args.radius,
            seed=args.seed,
            views=args.views,
            quality=args.quality,
            kernel_scale=args.kernel_scale,
            solver=args.solver,
            grid=not args.no_grid,
            weighting=args.weighting,
            out=args.out,
            cache=args.cache,
            progress=False if args.no_progress else None,
        )
    except (HDAOError, SceneError, EXRError, ValueError, OSError, RuntimeError) as exc:
        print(f"hdao-fit: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hdao-fit: interrupted", file=sys.stderr)
        return 130
    return 0
