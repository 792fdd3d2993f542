"""Scenes (or an engine's own buffers) in, fitted HDAO constants out.

`run_fit` and `run_fit_buffers` take every knob as a keyword argument; the CLI
(`fit.cli.fit_main`) only parses arguments and calls them.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdao_diff import DEFAULTS, Effects, ParameterError

from ._options import DEFAULT_RESOLUTION, DEFAULT_SPP, view_budget
from .baseline import grid_search
from .objective import (
    Target,
    counted_pixels,
    param_names,
    sample_errors,
    sample_target,
    target_from_gbuffer,
)
from .pixel_sample import estimate_mean, sample_pixels
from .report import (
    evaluate_sets,
    panel_shape,
    panel_sizes,
    save_report_png,
    stderr_row,
    table,
)
from .solve import FitResult, fit_many, kernel_scale_candidates, peak_bytes


@dataclass
class ViewGroup:
    """Views that share one parameter set: a scene's views, or several scenes' (shared fit)."""

    label: str
    scenes: list[str]
    targets: list[Target]
    view_names: list[str]
    radii_px: list[float | None] = field(default_factory=list)
    sidecars: list[dict[str, Any]] = field(default_factory=list)
    renders: list[dict[str, Any]] = field(default_factory=list)  # run.json: scene, view, node
    #: per view, the pixel budget's sample the ground truth was traced at (empty: none yet)
    samples: list[Any] = field(default_factory=list)


def scene_effects(scene: Any) -> Effects:
    e = scene.effects
    return Effects(normals=bool(e["normals"]), mask=bool(e["mask"]), msaa=e["msaa"] or None)


def projected_radius_px(fov_deg: float, t: Target, radius: float) -> float:
    """The world AO radius in pixels at the view's median depth (pinhole, horizontal fov)."""
    focal_px = t.shape[1] / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    z = np.asarray(t.z)[np.asarray(t.counted)]
    return float(radius * focal_px / np.median(z))


def scene_problem(
    name: str,
    *,
    resolution: Any = DEFAULT_RESOLUTION,
    spp: int = DEFAULT_SPP,
    radius: float | None = None,
    seed: int = 0,
    views: int | None = None,
    cache: str = "out/cache",
    weighting: str = "uniform",
    progress: bool | None = None,
    engine: Any = None,
    pixels: int | None = None,
    pixel_seed: int = 0,
) -> ViewGroup:
    """Render (or reuse from cache) the views of one scene: here, or on Ray with an `engine`
    (`fit.cluster.connect`); see `scene_problems` for `pixels`."""
    return scene_problems([name], resolution=resolution, spp=spp, radius=radius, seed=seed,
                          views=views, cache=cache, weighting=weighting, progress=progress,
                          engine=engine, pixels=pixels, pixel_seed=pixel_seed)[0]


def scene_problems(names: Sequence[str], *, resolution: Any = DEFAULT_RESOLUTION,
                   spp: int = DEFAULT_SPP, radius: float | None = None, seed: int = 0,
                   views: int | None = None, cache: str = "out/cache",
                   weighting: str = "uniform", progress: bool | None = None,
                   engine: Any = None, pixels: int | str | None = None,
                   pixel_seed: int = 0, shared: bool = False) -> list[ViewGroup]:
    """One problem per scene; every (scene, view) render is one task under Ray. With a pixel
    budget `pixels` (`fit._options.view_budget`: `AUTO` shares its total among the views of
    one parameter set: all the scenes' when `shared`, else each scene's), each view's G-buffer
    is rendered whole and its AO traced only at the sample the fit will use (`sample_pixels`
    of its counted pixels, `pixel_seed`), through the cache's sparse store, here or task by
    task on Ray (`fit.cluster.render_samples`)."""
    from .cluster import RenderKey, render_samples, render_views, run_record
    from .groundtruth import PixelBudget
    from .scenes import get_scene

    scenes = [get_scene(n, views=views) for n in names]
    keys = [RenderKey(sc, v, resolution, spp, radius, seed)
            for sc in scenes for v in range(len(sc.views))]
    budgets = scene_budgets(scenes, pixels, shared)
    if all(b is None for b in budgets):
        renders = ((gb, None) for gb in render_views(keys, cache, engine=engine,
                                                     progress=progress))
    else:  # one round per budget (scenes of one budget together: one Ray round)
        by = {b: [k for k in keys if budgets[scenes.index(k.scene)] == b] for b in budgets}
        done = {}
        for b, ks in by.items():
            got = render_samples(ks, cache, PixelBudget(b, pixel_seed, drawable=_counted),
                                 engine=engine, progress=progress)
            done.update({id(k): r for k, r in zip(ks, got, strict=True)})
        renders = iter(done[id(k)] for k in keys)
    problems = []
    for scene in scenes:
        effects = scene_effects(scene)
        p = ViewGroup(scene.name, [scene.name], [], [])
        for v in range(len(scene.views)):
            gb, sample = next(renders)
            if sample is not None:
                p.samples.append(sample)
            t = target_from_gbuffer(gb, effects, scene.stem(v), weighting=weighting)
            p.targets.append(t)
            p.view_names.append(scene.stem(v))
            p.radii_px.append(projected_radius_px(scene.views[v].fov, t,
                                                  float(gb.meta["radius"])))
            p.sidecars.append({"node": "local", **{k: val for k, val in gb.meta.items()
                                                   if k != "cached"}})
            p.renders.append(run_record(gb.meta))
        problems.append(p)
    return problems


def scene_budgets(scenes: Sequence[Any], pixels: int | str | None, shared: bool) -> list:
    """Each scene's per-view budget (`view_budget`): one parameter set over every scene's
    views when `shared`, else one per scene."""
    total = sum(len(sc.views) for sc in scenes)
    return [view_budget(pixels, total if shared else len(sc.views)) for sc in scenes]


def _counted(key: Any, gb: Any) -> np.ndarray:
    """The pixels a view's fit counts (`counted_pixels`): what its pixel budget draws from."""
    target = target_from_gbuffer(gb, scene_effects(key.scene), key.scene.stem(key.view))
    return counted_pixels(target)


def merge(problems: Sequence[ViewGroup]) -> ViewGroup:
    """One shared set over several scenes (their mean error)."""
    out = ViewGroup("+".join(p.label for p in problems), [], [], [])
    for p in problems:
        out.scenes += p.scenes
        out.targets += p.targets
        out.view_names += p.view_names
        out.radii_px += p.radii_px
        out.sidecars += p.sidecars
        out.renders += p.renders
        out.samples += p.samples
    return out


def run_fit(
    scenes: Sequence[str] = ("crevices",),
    *,
    resolution: Any = DEFAULT_RESOLUTION,
    spp: int = DEFAULT_SPP,
    radius: float | None = None,
    seed: int = 0,
    views: int | None = None,
    per_scene: bool = False,
    weighting: str = "uniform",
    cache: str = "out/cache",
    ray: str | None = None,
    pixels: int | None = None,
    pixel_seed: int = 0,
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """Fit the scenes' views: one shared set (default) or one set per scene (`per_scene`).
    `ray` (`local`, `auto`, `HOST:PORT`, `ray://HOST:PORT`; `fit.cluster`) runs each render,
    and with `per_scene` each fit group, as a Ray task; the shared fit stays here. `pixels`:
    a per-view pixel budget (None: every pixel), whose sample alone gets ground-truth AO, here
    or on Ray (`scene_problems`). Other keywords go to `fit_problems`. Returns the
    params.json contents."""
    from ._render_args import parse_resolution
    from .cluster import connect
    from .scenes import get_scene

    t0 = time.perf_counter()
    if ray is None or not per_scene:  # the fit runs here: will it fit, before any render
        w, h = parse_resolution(resolution)
        scs = [get_scene(n, views=views) for n in scenes]
        groups = [[(w * h if b is None else min(b, w * h), w * h,
                    _view_bytes(bool(sc.effects["normals"]), bool(sc.effects["mask"])))]
                  * len(sc.views) for sc, b in zip(scs, scene_budgets(scs, pixels, not per_scene),
                                                   strict=True)]
        check_memory(groups if per_scene else [sum(groups, [])], (h, w))
    with connect(ray) as engine:
        problems = scene_problems(scenes, resolution=resolution, spp=spp, radius=radius,
                                  seed=seed, views=views, cache=cache, weighting=weighting,
                                  progress=kwargs.get("progress"), engine=engine,
                                  pixels=pixels, pixel_seed=pixel_seed, shared=not per_scene)
        if not per_scene:
            problems = [merge(problems)]
        return fit_problems(problems, per_scene=per_scene, t_start=t0, engine=engine,
                            pixels=pixels, pixel_seed=pixel_seed, **kwargs)


def run_fit_buffers(
    depth: Sequence[str],
    reference: Sequence[str],
    *,
    normals: Sequence[str] | None = None,
    mask: Sequence[str] | None = None,
    depth_kind: str = "linear",
    near: float | None = None,
    far: float | None = None,
    radius: float | None = None,
    fov: float | None = None,
    channels: dict[str, Any] | None = None,
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """Fit an engine's own depth / reference AO EXRs (several pairs: views of one shared set)."""
    from .buffers import load_views

    if (radius is None) != (fov is None):
        raise ParameterError("--radius and --fov narrow the kernel-scale search together: "
                             "give both or neither")
    targets = load_views(depth, reference, normals=normals, mask=mask, depth_kind=depth_kind,
                         near=near, far=far, **(channels or {}))
    names = [os.path.splitext(os.path.basename(d))[0] for d in depth]
    radii = [projected_radius_px(fov, t, radius) if radius else None for t in targets]
    sidecars = [{"depth": d, "reference": r, "depth_kind": depth_kind, "near": near, "far": far}
                for d, r in zip(depth, reference, strict=True)]
    p = ViewGroup("buffers", ["buffers"], targets, names, radii, sidecars)
    return fit_problems([p], **kwargs)


def fit_problems(
    problems: Sequence[ViewGroup],
    *,
    quality: int = 4,
    kernel_scale: tuple[float, float] | None = None,
    solver: str = "lm",
    loss: str = "linear",
    grid: bool = True,
    per_scene: bool = False,
    out: str = "out/fit",
    progress: bool | None = None,
    echo: Any = print,
    t_start: float | None = None,
    engine: Any = None,
    pixels: int | None = None,
    pixel_seed: int = 0,
) -> list[dict[str, Any]]:
    """Solve (problems of equal shapes together under jax.vmap), then write per problem
    params.json, hdao_constants.hlsl, report.png and run.json: into `out`, or `out/<scene>/`
    with `per_scene` plus a summary table. `loss` (linear or srgb) is what the fit and the grid
    minimise; both errors are reported. Nothing is written for a failed fit. With an
    `engine` (`fit.cluster.connect`) and `per_scene`, each vmapped group is one Ray task.

    `pixels`: a per-view pixel budget (None: every counted pixel; `AUTO`: `view_budget` of
    each problem's view count). The scan, the solves, the
    polish, the standard errors and the grid then run on each view's sample (the problem's own
    `samples`, else `sample_pixels` of its counted pixels with `pixel_seed`); the report gives
    the error on the sample with its standard error, and the `mse_*` keys the full-image
    errors where the reference covers every counted pixel (else the sample's estimates)."""
    t_start = time.perf_counter() if t_start is None else t_start
    if os.path.exists(out) and not os.path.isdir(out):
        raise ParameterError(f"out: {out} exists and is not a directory")
    for p in problems:
        check_fittable(p)
    budgets = [view_budget(pixels, len(p.targets)) for p in problems]
    fitted_on = [fit_views(p, b, pixel_seed) for p, b in zip(problems, budgets, strict=True)]
    if engine is None or not per_scene:  # the fit runs in this process
        check_memory([memory_views(p, views) for p, views in zip(problems, fitted_on,
                                                                  strict=True)],
                     problems[0].targets[0].shape)
    width = problems[0].targets[0].shape[1]
    if kernel_scale is not None:
        candidates = [tuple(float(v) for v in kernel_scale)]
    else:
        # one candidate set for every problem, so that equal-shaped problems share compiles
        known = [r for p in problems for r in p.radii_px if r is not None]
        candidates = kernel_scale_candidates(float(np.median(known)) if known else None,
                                             quality, width)
    candidates = _within_bound(candidates)
    from . import _signals
    from .cluster import fit_many_on

    _signals.stage("solve")
    solve_many = fit_many if engine is None or not per_scene else fit_many_on(engine)
    results = solve_many(fitted_on, candidates, quality=quality,
                       solver=solver, loss=loss, progress=progress)
    failed = [f"{p.label} ({r.solver_result})"
              for p, r in zip(problems, results, strict=True) if not r.ok]
    if failed:
        raise RuntimeError(f"fit failed for {', '.join(failed)}; nothing was written")
    _signals.stage("report")
    written, summary, outputs, lines = [], [], [], []
    for p, r, views, b in zip(problems, results, fitted_on, budgets, strict=True):
        d = os.path.join(out, p.label) if per_scene else out
        rep = _report(p, r, views, grid=grid, out=d, progress=progress, candidates=candidates,
                      t_start=t_start, budget=b, pixel_seed=pixel_seed)
        written.append(rep.params)
        summary.append((p.label, rep.params, rep.rows))
        outputs += rep.outputs
        lines += rep.lines
    if per_scene:
        from .exr import write_text

        text = _summary(summary)
        outputs.append((os.path.join(out, "summary.md"), lambda path: write_text(path, text)))
        lines.append(text)
    from ._commit import commit

    _signals.stage("write")
    commit(outputs)  # every output at once, after everything above succeeded
    for line in lines:
        echo(line)
    return written


def fit_views(p: ViewGroup, budget: int | None, seed: int = 0) -> list[Target]:
    """The targets the fit runs on: each view on its pixel sample (drawn here, from its
    counted pixels, where the problem has none yet), or the whole view where the sample is
    every counted pixel (so an all-pixels fit stays what it was). Fills `p.samples`."""
    if not p.samples:
        p.samples = [sample_pixels(counted_pixels(t), budget, seed) for t in p.targets]
    return [t if len(s) == s.pixels_total else sample_target(t, s.pixels)
            for t, s in zip(p.targets, p.samples, strict=True)]


def covers_image(t: Target) -> bool:
    """The reference has AO at every counted pixel (an engine's buffers, a full render)."""
    return bool(np.isfinite(np.asarray(t.ao)[counted_pixels(t)]).all())


def sample_mse(targets: Sequence[Target], samples: Sequence[Any], params, kernel_scale,
               quality: int) -> dict[str, float]:
    """The full-image hard MSE (linear, sRGB) estimated from the sampled views, mean over
    views, with standard errors (`fit.pixel_sample.estimate_mean`; 0 on a whole view)."""
    out: dict[str, float] = {}
    for key, loss in (("mse", "linear"), ("mse_srgb", "srgb")):
        ests = [estimate_mean(s, sample_errors(t, params, kernel_scale, quality, loss))
                if t.pixels is not None else None for t, s in zip(targets, samples, strict=True)]
        whole = [np.mean(sample_errors(t, params, kernel_scale, quality, loss)[
            np.asarray(t.counted)]) for t, e in zip(targets, ests, strict=True) if e is None]
        n = len(targets)
        out[key] = float(sum(e.value for e in ests if e is not None) + sum(whole)) / n
        out[f"{key}_se"] = math.sqrt(sum(e.se**2 for e in ests if e is not None)) / n
    return out


def check_fittable(p: ViewGroup) -> None:
    """A view whose depth is one value over its counted pixels: HDAO occludes nothing there at
    any parameters, so nothing could be fitted (and every error ratio would be 0 / 0)."""
    for name, t in zip(p.view_names, p.targets, strict=True):
        z = np.asarray(t.z)[np.asarray(t.counted)]
        if z.size and float(z.max()) == float(z.min()):
            raise ParameterError(f"{name}: the depth is constant ({float(z[0]):g}) over every "
                                 "counted pixel: HDAO occludes nothing at any parameters, so "
                                 "there is nothing to fit")


def available_memory() -> int:
    """Bytes this process may still allocate: MemAvailable, else the physical memory."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _scored_pixels(t: Target) -> int:
    """The pixels a view's errors are taken at: its pixel sample's, else the whole image's."""
    sample = getattr(t, "pixels", None)
    return int(np.size(sample)) if sample is not None else int(np.prod(t.shape))


#: The fitting process's own memory before any view: the interpreter, NumPy, JAX and XLA, and
#: the fit's compiled functions.
BASE_BYTES = 640 * 2**20
#: Bytes per pixel of every view held, beyond its own arrays (`_view_bytes`), for the
#: whole-image work over all of a fit's views at once: the depth-noise estimate's float64
#: second differences of 1/z (two directions per view, kept, then joined and partitioned).
SHARED_PIXEL_BYTES = 56
#: Bytes per pixel of the whole-image work done one view at a time, on the largest view: the
#: report's full-image hard evaluation, its AO and error (float32) and its float64 errors,
#: linear and sRGB.
VIEW_PIXEL_BYTES = 32


def _view_bytes(normals: bool, mask: bool) -> int:
    """Bytes per pixel of a view's whole arrays: depth, reference AO and weight (float32), and
    its normals (3 float32) and mask (bool) where it has them."""
    return 12 + 12 * normals + mask


def memory_views(p: ViewGroup, views: Sequence[Target]) -> list[tuple[int, int, int]]:
    """`fit_memory`'s views of a problem fitted on `views` (`fit_views`): the pixels each
    scores (its sample's), its whole pixels and the bytes per pixel of its whole arrays."""
    return [(_scored_pixels(v), int(np.prod(t.shape)),
             _view_bytes(t.normals is not None, t.mask is not None))
            for t, v in zip(p.targets, views, strict=True)]


def fit_memory(views: Sequence[Sequence[tuple[int, int, int]]]) -> int:
    """About the peak memory of a fit of problems whose views are each (scored pixels, whole
    pixels, bytes per whole pixel of its arrays; per view, per problem): the process
    (`BASE_BYTES`), the work on the scored pixels (`fit.solve.peak_bytes`: the pixel sample,
    else the whole image) and the whole images, which a pixel budget leaves whole (the depth,
    normals and mask every sampled pixel gathers from; the reference, for the report's
    full-image errors): every view's arrays and shared work, and the largest view's own."""
    flat = [v for problem in views for v in problem]
    held = sum(whole * (own + SHARED_PIXEL_BYTES) for _, whole, own in flat)
    largest = max((whole for _, whole, _ in flat), default=0)
    return (BASE_BYTES + peak_bytes([[scored for scored, _, _ in p] for p in views]) + held
            + VIEW_PIXEL_BYTES * largest)


def check_memory(views: Sequence[Sequence[tuple[int, int, int]]],
                 shape: tuple[int, int]) -> None:
    """Refuse, before anything is rendered or solved, a fit whose estimated peak memory
    (`fit_memory` of `views`) exceeds what this machine has free. `shape` (H, W) is the views'
    size, for the message."""
    need = fit_memory(views)
    free = available_memory()
    if need > free:
        h, w = shape
        n = sum(len(v) for v in views)
        raise ParameterError(
            f"resolution: fitting {n} view(s) at {w}x{h} needs about {need / 2**30:.1f} GiB "
            f"of memory, and {free / 2**30:.1f} GiB is available; fit on a pixel sample "
            "(--pixels N, or a smaller N), at a lower --resolution or with fewer views"
        )


def _within_bound(candidates):
    from ._options import MAX_KERNEL_SCALE, MAX_SIDE

    kept = [c for c in candidates if max(c) <= MAX_KERNEL_SCALE]
    if not kept:
        raise ParameterError(
            f"kernel_scale: every candidate ({', '.join(f'{c[0]:g}' for c in candidates)}) "
            f"exceeds {MAX_KERNEL_SCALE:g}, where the pattern reaches past a {MAX_SIDE}-pixel "
            "image: check --radius and --fov (the AO radius projected to pixels)"
        )
    return kept


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


@dataclass
class _Report:
    """One problem's report: params.json's contents, the table rows, the files to write (the
    completion marker params.json last) and the lines to print once they are written."""

    params: dict[str, Any]
    rows: list[dict[str, Any]]
    outputs: list[Any]
    lines: list[str]


def _evaluate(p: ViewGroup, views: Sequence[Target], param_sets, ks, q):
    """Per parameter set, (report panels, metrics, sample estimates or None): the metrics over
    every counted pixel where the reference covers them all (SSIM at the panels' size), else
    the mse keys are the sample's estimates (and there is no SSIM); the estimates whenever the
    fit ran on samples."""
    covered = all(covers_image(t) for t in p.targets)
    panels, metrics = evaluate_sets(p.targets, param_sets, ks, q, panels=True, scored=covered)
    out = []
    for params, pan, m in zip(param_sets, panels, metrics, strict=True):
        est = None
        if any(t.pixels is not None for t in views):
            est = sample_mse(views, p.samples, params, ks, q)
            if not covered:
                m = {"mse": est["mse"], "mse_srgb": est["mse_srgb"],
                     "psnr": 10.0 * math.log10(1.0 / est["mse"]) if est["mse"] > 0
                     else math.inf}
        out.append((pan, m, est))
    return out


def _metric_record(p: ViewGroup, s: _Scores) -> dict[str, Any]:
    """At what size the report's metrics were taken (run.json, params.json's report): the
    MSE and PSNR over the full image, SSIM (where there is one) per view at its report
    panel's size, [W, H]."""
    out: dict[str, Any] = {"mse_resolution": [[int(t.shape[1]), int(t.shape[0])]
                                              for t in p.targets]}
    if "ssim" in s.m_f:
        out["ssim_resolution"] = [[int(panel_shape(t.shape)[1]), int(panel_shape(t.shape)[0])]
                                  for t in p.targets]
    return out


def _pixel_record(p: ViewGroup, budget: int | None, seed: int) -> dict[str, Any]:
    """The pixel budget's record (run.json, params.json's report): totals over views."""
    return {"pixel_budget": "all" if budget is None else int(budget),
            "pixels_fitted": int(sum(len(s) for s in p.samples)),
            "pixels_total": int(sum(s.pixels_total for s in p.samples)),
            "pixel_seed": int(seed), "pixel_segment": int(p.samples[0].segment),
            "mse_of": ("image" if all(covers_image(t) for t in p.targets)
                       else "sample estimate")}


@dataclass
class _Scores:
    """One problem's evaluation: the default, fitted and (with the grid) grid sets' metrics,
    their sample estimates (None: the fit ran on whole views), the report panels
    (`fit.report.Panel`) of the first two and the table rows."""

    img_d: Any
    img_f: Any
    m_d: dict[str, float]
    m_f: dict[str, float]
    m_g: dict[str, float] | None
    grid: Any
    estimates: dict[str, Any]
    rows: list[dict[str, Any]]


def _score(p: ViewGroup, r: FitResult, views: Sequence[Target], *, grid, progress) -> _Scores:
    """Run the grid search (`grid`), then evaluate the defaults, the fit and the grid's set
    together (each view's reference prepared once)."""
    names = param_names(p.targets)
    default = {n: DEFAULTS[n] for n in names}
    ks, q = r.kernel_scale, r.quality
    g = grid_search(views, ks, quality=q, loss=r.loss, progress=progress) if grid else None
    sets = [default, r.params] + ([g.params] if g is not None else [])
    (img_d, m_d, e_d), (img_f, m_f, e_f), *by_grid = _evaluate(p, views, sets, ks, q)
    estimates = {"default": e_d, "fitted": e_f}
    rows = [
        {"method": "default", "params": default, **m_d},
        {"method": f"fitted ({r.solver})", "params": r.params, **m_f, "steps": r.steps,
         "evaluations": r.evaluations, "seconds": r.seconds},
    ]
    m_g = None
    if g is not None:
        ((_, m_g, estimates["grid"]),) = by_grid
        rows.append({"method": "grid", "params": g.params, **m_g,
                     "evaluations": g.evaluations, "seconds": g.seconds})
    rows.insert(2, stderr_row(r.params, r.stderr, r.undetermined))
    return _Scores(img_d, img_f, m_d, m_f, m_g, g, estimates, rows)


def _params_json(p: ViewGroup, r: FitResult, s: _Scores, pixels: dict[str, Any]) -> dict[str, Any]:
    """params.json's contents: the fitted set, its record and the report's errors."""
    w, h = p.targets[0].shape[::-1]
    params: dict[str, Any] = {
        **r.params,
        "quality": r.quality,
        "kernel_scale": list(r.kernel_scale),
        "resolution": [int(w), int(h)],
        "loss": r.loss,
        "mse_default": s.m_d["mse"],
        "mse_fitted": s.m_f["mse"],
        "mse_srgb_default": s.m_d["mse_srgb"],
        "mse_srgb_fitted": s.m_f["mse_srgb"],
        "stderr": dict(r.stderr),
        "undetermined": {n: vars(u) for n, u in r.undetermined.items()},
        "evaluations": r.evaluations,
        "seconds": r.seconds,
        "solver_result": r.solver_result,
        "scenes": list(p.scenes),
        "groundtruth": list(p.sidecars),
    }
    if s.grid is not None:
        params.update(mse_grid=s.m_g["mse"], mse_srgb_grid=s.m_g["mse_srgb"],
                      evaluations_grid=s.grid.evaluations,
                      seconds_grid=s.grid.seconds)
    # mse_sample_fitted, mse_sample_fitted_se, mse_srgb_sample_fitted, ...
    params["report"] = {**pixels, **_metric_record(p, s), **{
        f"{k.removesuffix('_se')}_sample_{method}{'_se' if k.endswith('_se') else ''}": v
        for method, e in s.estimates.items() if e is not None for k, v in e.items()}}
    return params


def _outputs(p: ViewGroup, r: FitResult, s: _Scores, params, hlsl, pixels, *, out, candidates,
             t_start) -> list[Any]:
    """The files of one problem as (path, writer): params.json, the completion marker, last."""
    from hdao_diff import save_params
    from hdao_diff.shaders import shader_texts

    from .exr import write_json, write_text

    run = {
        "scenes": list(p.scenes), "views": p.view_names, "quality": r.quality,
        "solver": r.solver,
        "kernel_scale_candidates": [list(c) for c in candidates], "searched": r.searched,
        "stages": [st.record() for st in r.stages], "mse_views_fitted": r.mse_views,
        "renders": list(p.renders),
        "pixels": {**pixels, "views": [sm.record() for sm in p.samples]},
        "metrics": _metric_record(p, s),
        "seconds_total": time.perf_counter() - t_start,
    }
    title = (f"HDAO fit: {', '.join(p.scenes)}  quality {r.quality}  "
             f"kernel scale {r.kernel_scale[0]:g}")
    return [
        (os.path.join(out, "report.png"),
         lambda path: save_report_png(path, p.targets, s.img_d, s.img_f, p.view_names,
                                      title=title)),
        (os.path.join(out, "hdao_constants.hlsl"), lambda path: write_text(path, hlsl)),
        *((os.path.join(out, name), lambda path, text=text: write_text(path, text)) for name, text
          in shader_texts(params, mask=any(t.effects.mask for t in p.targets)).items()),
        (os.path.join(out, "run.json"), lambda path: write_json(path, run)),
        (os.path.join(out, "params.json"), lambda path: save_params(path, params)),  # last
    ]


def _lines(p: ViewGroup, r: FitResult, s: _Scores, hlsl, pixels, *, out, candidates,
           pixel_seed) -> list[str]:
    """What is printed for one problem once its files are written."""
    w, h = p.targets[0].shape[::-1]
    ks, m_d, m_f = r.kernel_scale, s.m_d, s.m_f
    key = "mse_srgb" if r.loss == "srgb" else "mse"  # the grid against the fit in its loss
    vs_grid = (f", {_ratio(m_f[key], s.m_g[key]):.4f}x the grid's {r.loss} error"
               if s.grid is not None else "")
    lines = [
        f"== {', '.join(p.scenes)} ({len(p.targets)} view(s), {w}x{h})",
        table(s.rows),
        f"kernel scale {ks[0]:g} x {ks[1]:g} at {w}x{h} (searched "
        f"{', '.join(f'{c[0]:g}' for c in candidates)}); solver result {r.solver_result}",
        f"hard MSE {m_d['mse']:.6f} (default) -> {m_f['mse']:.6f} (fitted), "
        f"{_ratio(m_f['mse'], m_d['mse']):.2f}x{vs_grid} (loss {r.loss}); wrote "
        f"{out}/params.json, hdao_constants.hlsl, hdao.hlsl, hdao.glsl, hdao.wgsl, report.png",
        hlsl,
    ]
    if s.estimates["fitted"] is not None:
        on = ", ".join(f"{e['mse']:.6f} +- {e['mse_se']:.2g} ({m})"
                       for m, e in s.estimates.items() if e is not None)
        lines.insert(4, f"pixel budget {pixels['pixel_budget']} a view: fitted on "
                     f"{pixels['pixels_fitted']} of {pixels['pixels_total']} pixels (seed "
                     f"{pixel_seed}); hard MSE on the sample {on}; the MSE above is the "
                     f"{'full image' if pixels['mse_of'] == 'image' else 'sample estimate'}")
    sizes = panel_sizes(p.targets) if "ssim" in m_f else ""
    if sizes:
        lines.insert(2, f"SSIM at the report panels' size, area-averaged ({sizes}); MSE and "
                     "PSNR over the full image")
    return lines


def _report(p: ViewGroup, r: FitResult, views: Sequence[Target], *, grid, out, progress,
            candidates, t_start, budget: int | None = None, pixel_seed: int = 0) -> _Report:
    """Score one problem, then the files to write and the lines to print (nothing written)."""
    from .hlsl import hlsl_constants

    s = _score(p, r, views, grid=grid, progress=progress)
    pixels = _pixel_record(p, budget, pixel_seed)
    params = _params_json(p, r, s, pixels)
    hlsl = hlsl_constants(params, p.scenes)
    outputs = _outputs(p, r, s, params, hlsl, pixels, out=out, candidates=candidates,
                       t_start=t_start)
    lines = _lines(p, r, s, hlsl, pixels, out=out, candidates=candidates,
                   pixel_seed=pixel_seed)
    return _Report(params, s.rows, outputs, lines)


def _summary(summary) -> str:
    lines = ["| scene | loss | MSE default | MSE fitted | MSE grid | fitted/grid | evaluations "
             "(fit / grid) | seconds (fit / grid) | kernel scale |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, params, _ in summary:
        has = "mse_grid" in params
        grid = f"{params['mse_grid']:.6f}" if has else "-"
        ratio = f"{_ratio(params['mse_fitted'], params['mse_grid']):.4f}" if has else "-"
        evals = f"{params['evaluations']} / {params['evaluations_grid'] if has else '-'}"
        secs = f"{params['seconds']:.1f} / " + (f"{params['seconds_grid']:.1f}" if has else "-")
        lines.append(f"| {label} | {params['loss']} | {params['mse_default']:.6f} | "
                     f"{params['mse_fitted']:.6f} | {grid} | {ratio} | {evals} | {secs} | "
                     f"{params['kernel_scale'][0]:g} |")
    return "\n".join(lines) + "\n"


def fit_targets(targets, radii, sidecars, *, scenes, view_names=None, **kwargs):
    """One shared set over prepared targets (tests, notebooks); see `fit_problems`."""
    names = list(view_names or [f"view{i}" for i in range(len(targets))])
    p = ViewGroup("+".join(scenes), list(scenes), list(targets), names, list(radii),
                list(sidecars))
    return fit_problems([p], **kwargs)[0]
