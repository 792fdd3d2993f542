"""Command-line entry points: ``hdao-render`` (:func:`render_main`) renders ground truth,
``hdao-fit`` (:func:`fit_main`) fits HDAO to it.

Exit codes, the same for both: 0 done; 2 a usage error (an unknown option, or a value argparse
rejects: every numeric argument has a range, `fit._options`); 1 any failure once the arguments
parsed (a missing or unreadable input file, an unknown scene, a fit that would not fit in
memory, a failed render or fit, a Ray cluster that cannot be reached); 130 interrupted, at any
moment (`fit._signals`). Each is one line on stderr (``--debug`` adds a failure's traceback),
and outputs are written only once everything they report has been computed. Parsing imports
neither JAX nor Mitsuba.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence

from . import _signals  # stdlib only: in place before anything heavy loads

__all__ = ["fit_main", "render_main"]


USAGE_ERROR = 2
FAILURE = 1
INTERRUPTED = _signals.INTERRUPTED


class _OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad argument as one line on stderr (exit code 2), with
    ``--version`` and ``--debug``."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
        self.add_argument("--debug", action="store_true",
                          help="on a failure, print the full traceback after the one line")

    def error(self, message: str):  # type: ignore[override]
        self.exit(USAGE_ERROR, f"{self.prog}: error: {message} (see --help)\n")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hdao-diff")
    except PackageNotFoundError:  # a source checkout that is not installed
        from hdao_diff import __version__

        return __version__


def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {value}")
        return value

    return parse


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _float_in(lo: float, hi: float, what: str):
    """A finite float in [lo, hi] (`what` says so in the message)."""

    def parse(text: str) -> float:
        value = _number(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


def _length(text: str) -> float:
    """A positive length the fit computes with in float32."""
    from ._options import FLOAT32_RANGE

    tiny, huge = FLOAT32_RANGE
    return _float_in(tiny, huge, f"a finite number > 0 (a normal float32: {tiny:.3g} to "
                     f"{huge:.3g})")(text)


def _resolution(text: str) -> tuple[int, int]:
    from ._render_args import parse_resolution

    try:
        return parse_resolution(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _ray_address(text: str) -> str:
    from .cluster import parse_address

    try:
        return parse_address(text, name=None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_ray(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--ray", type=_ray_address, default=None, metavar="ADDRESS",
                   help=f"run {what} as Ray tasks: local (a Ray instance on this machine), auto "
                   "(the cluster this job runs in), HOST:PORT or ray://HOST:PORT (join a "
                   "running cluster); needs the cluster extra (default: in this process)")


def _one_line(exc: BaseException) -> str:
    """An exception as one line: its message's first line (and its class when it is none of
    the errors this package reports by message)."""
    from hdao_diff import HDAOError

    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    text = lines[0] if lines else type(exc).__name__
    # SceneError, EXRError and BufferError are ValueErrors (naming them here would load JAX)
    if not isinstance(exc, (HDAOError, ValueError, OSError, RuntimeError)):
        text = f"{type(exc).__name__}: {text} (an internal error; --debug shows where)"
    return text


def _run(prog: str, parse: Callable[[Sequence[str] | None], argparse.Namespace],
         work: Callable[[argparse.Namespace], None], argv: Sequence[str] | None,
         own: bool) -> int:
    """Parse ``argv`` and run ``work(args)``: any failure is one line on stderr and exit code
    1 (``--debug`` adds the traceback), Ctrl-C 130 (run as the process's command, ``own``,
    through `fit._signals.leave`). A usage error raises SystemExit(2) from the parser."""
    debug = False
    try:
        _signals.stage("parse")
        args = parse(argv)
        debug = args.debug
        _signals.stage("imports")
        work(args)
    except KeyboardInterrupt:
        if own:
            _signals.leave()
        print(f"{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except Exception as exc:
        if own and _signals.interrupted():  # the interrupt, turned into another error
            _signals.leave()
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        if debug:
            traceback.print_exc()
        return FAILURE
    return 0


def _main(prog: str, parse: Callable[[Sequence[str] | None], argparse.Namespace],
          work: Callable[[argparse.Namespace], None], argv: Sequence[str] | None) -> int:
    """A command. With ``argv`` None it is this process's command: Ctrl-C is handled from
    here on (`fit._signals`), and the process ends here, by ``os._exit`` once stdout and
    stderr are flushed, which skips the interpreter's teardown (where a native XLA or Ray
    thread can abort, or an exit handler print a traceback). With explicit arguments (a
    test, a notebook) it returns the exit code, and Python's own KeyboardInterrupt is kept."""
    if argv is not None:
        return _run(prog, parse, work, argv, own=False)
    _signals.install(prog)
    try:
        code = _run(prog, parse, work, None, own=True)
    except SystemExit as exc:  # argparse: a usage error (2), --help or --version (0)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    with _signals.deferred():  # a Ctrl-C from here on only marks the command interrupted
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
            sys.stderr.flush()
        if _signals.interrupted():
            _signals.leave()
        os._exit(code)


def _spp(text: str) -> int:
    from ._options import SPP_RANGE

    return _int_in(*SPP_RANGE)(text)


def _seed(text: str) -> int:
    from ._options import SEED_RANGE

    return _int_in(*SEED_RANGE)(text)


def _pixels(text: str) -> int | str | None:
    """``all`` (None: every pixel), ``auto`` (`fit._options.view_budget`) or a per-view pixel
    budget."""
    from ._options import AUTO, PIXELS_RANGE

    word = text.strip().lower()
    return None if word == "all" else AUTO if word == AUTO else _int_in(*PIXELS_RANGE)(text)


def _views(text: str) -> int:
    from ._options import MAX_VIEWS

    return _int_in(1, MAX_VIEWS)(text)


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
        type=_resolution,
        default="256",
        metavar="W[xH]",
        help="image size in pixels, e.g. 256 (square) or 320x240 (default: 256)",
    )
    p.add_argument(
        "--spp",
        type=_spp,
        default=256,
        metavar="N",
        help="AO rays per pixel; the AO noise std falls like 1/sqrt(N) (default: 256)",
    )
    p.add_argument(
        "--radius",
        type=_length,
        default=None,
        metavar="R",
        help="world-space AO radius: occluders further than R along a ray do not count "
        "(default: the scene's own, e.g. 0.5 m for crevices)",
    )
    p.add_argument(
        "--seed", type=_seed, default=0, metavar="S",
        help="random seed of the AO rays (default: 0)",
    )
    p.add_argument(
        "--pixels", type=_pixels, default=None, metavar="N|auto|all",
        help="trace AO only at a seeded, stratified sample of N valid, unmasked pixels per "
        "view (the G-buffer stays whole; a later, larger N traces only the pixels it adds, and "
        "they equal a full render's there); auto: hdao-fit's default budget for this scene's "
        "views (default: all)",
    )
    p.add_argument(
        "--pixel-seed", type=_seed, default=0, metavar="S",
        help="seed of the --pixels sample (default: 0)",
    )
    p.add_argument(
        "--views",
        type=_views,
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
    _add_ray(p, "each view's render")
    return p


def _render(args: argparse.Namespace) -> None:
    from . import groundtruth
    from .scenes import get_scene

    resolution = args.resolution
    scene = get_scene(args.scene, views=args.views)
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ValueError(f"--out {args.out} exists and is not a directory")
    from .cluster import RenderKey, connect, render_samples, render_views, run_record

    t0 = time.perf_counter()
    keys = [RenderKey(scene, v, resolution, args.spp, args.radius, args.seed)
            for v in range(len(scene.views))]
    samples = None
    progress = False if args.no_progress else True
    with connect(args.ray) as engine:
        if args.pixels is None:
            gbs = render_views(keys, args.out, engine=engine, force=args.force,
                               progress=progress)
        else:
            from ._options import view_budget

            budget = groundtruth.PixelBudget(view_budget(args.pixels, len(keys)),
                                             args.pixel_seed)
            pairs = render_samples(keys, args.out, budget, engine=engine, force=args.force,
                                   progress=progress)
            gbs, samples = [g for g, _ in pairs], [s.record() for _, s in pairs]
    _signals.stage("report")
    import numpy as np

    from ._commit import commit
    from .exr import write_json
    from .report import save_preview  # loads JAX and matplotlib: only once the renders are in

    outputs, lines = [], []
    for view, gb in enumerate(gbs):
        exr_path, _ = groundtruth.cache_paths(scene, view, args.out)
        m = gb.meta
        title = (f"{scene.name} view {view}  {resolution[0]}x{resolution[1]}  {m['spp']} spp  "
                 f"radius {m['radius']:g}")
        outputs.append((os.path.splitext(exr_path)[0] + ".png",
                        lambda path, gb=gb, title=title: save_preview(gb, path, title)))
        valid = (gb.valid > 0) & np.isfinite(gb.ao)  # AO is NaN where a sample did not trace
        noise = float(np.sqrt(gb.ao_var[valid].mean())) if valid.any() else 0.0
        state = "cached" if m.get("cached") else f"{m['render_seconds']:.2f} s"
        lines.append(
            f"{exr_path}: {state}, mean AO {float(gb.ao[valid].mean()) if valid.any() else 1:.4f}"
            f", AO noise std {noise:.4f}, sky {1 - (gb.valid > 0).mean():.1%}"
        )
    run = {"scene": scene.name, "ray": args.ray, "renders": [run_record(g.meta) for g in gbs],
           "seconds_total": time.perf_counter() - t0}
    if samples is not None:
        run["samples"] = samples
    outputs.append((os.path.join(args.out, "run.json"), lambda path: write_json(path, run)))
    _signals.stage("write")
    commit(outputs)
    print("\n".join(lines))


def render_main(argv: Sequence[str] | None = None) -> int:
    """``hdao-render``: parse ``argv``, render; the exit code (see the module docstring).

    With ``argv`` None (the installed command) this is the process's command: Ctrl-C is
    handled from the first line and ends the process (exit code 130, one line on stderr).
    A usage error exits (``SystemExit``) with code 2; a failure returns 1, each with one
    line on stderr.
    """
    return _main("hdao-render", lambda a: _render_parser().parse_args(a), _render, argv)


# ------------------------------------------------------------------------------ hdao-fit
def _kernel_scale(text: str) -> tuple[float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SX or SX,SY numbers, got {text!r}") from None
    from ._options import MAX_KERNEL_SCALE, MAX_SIDE

    top = MAX_KERNEL_SCALE
    if len(vals) not in (1, 2) or not all(math.isfinite(v) and 0 < v <= top for v in vals):
        raise argparse.ArgumentTypeError(f"expected SX or SX,SY with values in (0, {top:g}] "
                                         f"(beyond, the pattern reaches past a "
                                         f"{MAX_SIDE}-pixel image), got {text!r}")
    return (vals[0], vals[-1])


def _channels(text: str) -> tuple[str, str, str]:
    parts = tuple(text.split(","))
    if len(parts) != 3 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected three channel names X,Y,Z, got {text!r}")
    return parts  # type: ignore[return-value]


def fit_parser() -> argparse.ArgumentParser:
    from hdao_diff import DEPTH_KINDS

    from ._options import (
        AUTO_TOTAL_PIXELS,
        AUTO_VIEW_PIXELS,
        DEFAULT_PIXELS,
        DEFAULT_RESOLUTION,
        DEFAULT_SPP,
        FOV_RANGE,
        LOSSES,
        QUALITY_CHOICES,
        SOLVERS,
    )
    from .scenes import BUILTIN, DEFAULT_SCENE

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
    s.add_argument("--views", type=_views, default=None,
                   help="how many views of each scene to fit together (default: all)")
    s.add_argument("--resolution", type=_resolution,
                   default=f"{DEFAULT_RESOLUTION[0]}x{DEFAULT_RESOLUTION[1]}",
                   metavar="W[xH]", help="fitting resolution (default %(default)s)")
    s.add_argument("--spp", type=_spp, default=DEFAULT_SPP,
                   help="ground-truth AO rays per pixel (default %(default)s)")
    s.add_argument("--seed", type=_seed, default=0,
                   help="ground-truth random seed (default 0)")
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
    b.add_argument("--depth-kind", choices=DEPTH_KINDS, default="linear",
                   help="depth encoding (see hdao_diff.torch.linearize_depth): linear camera Z, "
                   "or one the camera planes decode (--near, --far); the far-plane clear value "
                   "is sky (default %(default)s)")
    b.add_argument("--near", type=_length, help="near plane (every depth kind but linear)")
    b.add_argument("--far", type=_length, help="far plane (every depth kind but linear)")
    fov_lo, fov_hi = FOV_RANGE
    b.add_argument("--fov", type=_float_in(fov_lo, fov_hi, f"degrees in [{fov_lo:g}, {fov_hi:g}]"),
                   default=None,
                   help=f"horizontal field of view in degrees ({fov_lo:g} to {fov_hi:g}); with "
                   "--radius, narrows the kernel-scale search to the AO radius projected to "
                   "pixels"),
    b.add_argument("--depth-channel", help="depth channel name (instead of Z/Y/R)")
    b.add_argument("--reference-channel", help="reference AO channel name (instead of AO/Y/R)")
    b.add_argument("--normals-channels", type=_channels, metavar="X,Y,Z",
                   help="normal channel names (instead of N.X,N.Y,N.Z / R,G,B)")
    b.add_argument("--mask-channel", help="mask channel name (instead of mask)")
    f = p.add_argument_group("fit")
    f.add_argument("--radius", type=_length, default=None,
                   help="world-space AO radius: of the ground truth render (default: the "
                   "scene's), or of the reference for own buffers (with --fov)")
    f.add_argument("--quality", type=int, default=QUALITY_CHOICES[-1], choices=QUALITY_CHOICES,
                   help=f"HDAO rings, {QUALITY_CHOICES[0]}..{QUALITY_CHOICES[-1]} "
                   "(default %(default)s)")
    f.add_argument("--kernel-scale", type=_kernel_scale, default=None, metavar="SX[,SY]",
                   help="fix the kernel scale at this resolution instead of searching a few "
                   "scales around the AO radius projected to pixels")
    f.add_argument("--solver", choices=SOLVERS, default="lm",
                   help="lm: Levenberg-Marquardt (default), gn: Gauss-Newton, dogleg, bfgs "
                   "(on the summed squares)")
    f.add_argument("--loss", choices=LOSSES, default="linear",
                   help="what the fit and the grid minimise: linear (MSE of AO) or srgb (MSE "
                   "after the sRGB transfer, as XeGTAO's auto-tune compares); the report "
                   "shows both (default %(default)s)")
    f.add_argument("--pixels", type=_pixels, default=DEFAULT_PIXELS, metavar="N|auto|all",
                   help="pixel budget per view: the scan, the solves, the polish, the standard "
                   "errors and the grid run on a seeded, stratified sample of N pixels of each "
                   "view (rendered scenes trace ground-truth AO only there), and the report adds "
                   "the error on the sample with its standard error; auto: "
                   f"{AUTO_TOTAL_PIXELS} pixels shared by the views of a parameter set, at "
                   f"least {AUTO_VIEW_PIXELS} a view; all: every pixel (default "
                   f"{'all' if DEFAULT_PIXELS is None else DEFAULT_PIXELS})")
    f.add_argument("--pixel-seed", type=_seed, default=0,
                   help="seed of the pixel sample (default 0)")
    f.add_argument("--no-grid", action="store_true",
                   help="skip the grid-search baseline (the report then omits it)")
    f.add_argument("--out", default="out/fit",
                   help="directory for params.json, hdao_constants.hlsl, report.png, run.json "
                   "(default %(default)s)")
    f.add_argument("--no-progress", action="store_true", help="hide progress bars")
    _add_ray(p, "each (scene, view) render and each --per-scene fit group")
    return p


@contextlib.contextmanager
def _persistent_jax_cache(path: str) -> Iterator[None]:
    """Keep XLA's compiled solves between runs: most of a small fit is compilation, so a
    repeated `hdao-fit` (or `make demo`) is quick once it has run. The process's own settings
    come back on exit, so an in-process caller (a test, a notebook) keeps its own."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    saved = {k: getattr(jax.config, k) for k in keys}
    jax.config.update(keys[0], os.path.abspath(path))
    jax.config.update(keys[1], 0.0)  # the solver is many small compiles: keep them all
    try:
        yield
    finally:
        for k, v in saved.items():
            jax.config.update(k, v)
        compilation_cache.reset_cache()  # the cache object opened on this run's folder


def _fit(args: argparse.Namespace) -> None:
    from .app import run_fit, run_fit_buffers
    from .scenes import DEFAULT_SCENE

    common = dict(
        quality=args.quality,
        kernel_scale=args.kernel_scale,
        solver=args.solver,
        loss=args.loss,
        grid=not args.no_grid,
        out=args.out,
        progress=False if args.no_progress else None,
        pixels=args.pixels,
        pixel_seed=args.pixel_seed,
    )
    if args.depth or args.reference:
        channels = {k: getattr(args, k) for k in (
            "depth_channel", "reference_channel", "normals_channels", "mask_channel")
            if getattr(args, k)}
        run_fit_buffers(
            args.depth or [], args.reference or [], normals=args.normals, mask=args.mask,
            depth_kind=args.depth_kind, near=args.near, far=args.far, radius=args.radius,
            fov=args.fov, channels=channels, **common,
        )
    else:
        run_fit(
            args.scene or [DEFAULT_SCENE],
            resolution=args.resolution,
            spp=args.spp,
            radius=args.radius,
            seed=args.seed,
            views=args.views,
            per_scene=args.per_scene,
            weighting=args.weighting,
            cache=args.cache,
            ray=args.ray,
            **common,
        )


def _fit_command(args: argparse.Namespace) -> None:
    with _persistent_jax_cache(os.path.join(args.cache, "jax")):
        _signals.test_hooks()
        _fit(args)


def _fit_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = fit_parser()
    args = parser.parse_args(argv)
    if (args.depth or args.reference) and (args.scene or args.per_scene):
        parser.error("--depth/--reference fit own buffers: drop --scene/--per-scene")
    if args.per_scene and not args.scene:
        parser.error("--per-scene needs one or more --scene")
    if args.ray and (args.depth or args.reference):
        parser.error("--ray runs renders and per-scene fits: own buffers have neither")
    if args.near is not None and args.far is not None and not args.near < args.far:
        parser.error(f"--near {args.near:g} must be below --far {args.far:g}")
    return args


def fit_main(argv: Sequence[str] | None = None) -> int:
    """`hdao-fit`: parse ``argv``, fit; the exit code (see the module docstring). With
    ``argv`` None (the installed command) this is the process's command: Ctrl-C is handled
    from the first line and ends the process (exit code 130, one line on stderr). A usage
    error exits with code 2; a failure returns 1, with one line on stderr and no output
    written (every output is written after the fit and its report have been computed, all
    or none)."""
    return _main("hdao-fit", _fit_args, _fit_command, argv)
