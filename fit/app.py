"""`run_fit`: scenes in, fitted HDAO constants out. Every knob is a keyword argument; the CLI
(`fit.cli.fit_main`) only parses arguments and calls this."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from hdao_diff import DEFAULTS, Effects, ParameterError

from .objective import Target, param_names, target_from_gbuffer
from .report import evaluate, save_report_png, table
from .solve import fit, grid_search, kernel_scale_candidates

DEFAULT_RESOLUTION = (128, 128)
DEFAULT_SPP = 256


def scene_effects(scene: Any) -> Effects:
    e = scene.effects
    return Effects(normals=bool(e["normals"]), mask=bool(e["mask"]), msaa=e["msaa"] or None)


def projected_radius_px(scene: Any, view: int, t: Target, radius: float) -> float:
    """The world AO radius in pixels at the view's median depth (pinhole, horizontal fov)."""
    fov = math.radians(scene.views[view].fov)
    focal_px = t.shape[1] / (2.0 * math.tan(fov / 2.0))
    z = np.asarray(t.z)[np.asarray(t.counted)]
    return float(radius * focal_px / np.median(z))


def load_targets(
    scenes: Sequence[str],
    *,
    resolution: Any = DEFAULT_RESOLUTION,
    spp: int = DEFAULT_SPP,
    radius: float | None = None,
    seed: int = 0,
    views: int | None = 1,
    cache: str = "out/cache",
    weighting: str = "uniform",
    progress: bool | None = None,
) -> tuple[list[Target], list[float], list[dict[str, Any]]]:
    """Render (or reuse from cache) every view of every scene; returns the targets, each view's
    projected AO radius in pixels, and the ground-truth sidecars (their `view_name` is the
    EXR stem)."""
    from . import groundtruth
    from .scenes import get_scene

    targets, radii, sidecars = [], [], []
    for name in scenes:
        scene = get_scene(name, views=views)
        effects = scene_effects(scene)
        for v in range(len(scene.views)):
            gb = groundtruth.render_cached(
                scene, v, resolution, spp, radius, seed, cache, progress=progress
            )
            t = target_from_gbuffer(gb, effects, scene.stem(v), weighting=weighting)
            targets.append(t)
            radii.append(projected_radius_px(scene, v, t, float(gb.meta["radius"])))
            meta = {k: v_ for k, v_ in gb.meta.items() if k != "cached"}
            sidecars.append({**meta, "view_name": scene.stem(v)})
    return targets, radii, sidecars


def run_fit(
    scenes: Sequence[str] = ("crevices",),
    *,
    resolution: Any = DEFAULT_RESOLUTION,
    spp: int = DEFAULT_SPP,
    radius: float | None = None,
    seed: int = 0,
    views: int | None = 1,
    quality: int = 4,
    kernel_scale: tuple[float, float] | None = None,
    solver: str = "lm",
    grid: bool = True,
    weighting: str = "uniform",
    out: str = "out/fit",
    cache: str = "out/cache",
    progress: bool | None = None,
    echo: Any = print,
) -> dict[str, Any]:
    """Fit one shared parameter set to every view of `scenes`; write params.json, report.png and
    run.json into `out`. Returns the params.json content."""
    t_start = time.perf_counter()
    targets, radii, sidecars = load_targets(
        scenes,
        resolution=resolution,
        spp=spp,
        radius=radius,
        seed=seed,
        views=views,
        cache=cache,
        weighting=weighting,
        progress=progress,
    )
    return fit_targets(
        targets,
        radii,
        sidecars,
        scenes=list(scenes),
        quality=quality,
        kernel_scale=kernel_scale,
        solver=solver,
        grid=grid,
        out=out,
        progress=progress,
        echo=echo,
        t_start=t_start,
    )


def fit_targets(
    targets: Sequence[Target],
    radii: Sequence[float | None],
    sidecars: Sequence[dict[str, Any]],
    *,
    scenes: Sequence[str],
    quality: int = 4,
    kernel_scale: tuple[float, float] | None = None,
    solver: str = "lm",
    grid: bool = True,
    out: str = "out/fit",
    progress: bool | None = None,
    echo: Any = print,
    t_start: float | None = None,
) -> dict[str, Any]:
    """The fit proper, on prepared targets (also used for users' own buffers)."""
    from hdao_diff._params_file import save_params

    from .exr import write_json

    t_start = time.perf_counter() if t_start is None else t_start
    if os.path.exists(out) and not os.path.isdir(out):
        raise ParameterError(f"out: {out} exists and is not a directory")
    width = targets[0].shape[1]
    if kernel_scale is not None:
        candidates = [tuple(float(v) for v in kernel_scale)]
    else:
        known = [r for r in radii if r is not None]
        r_px = float(np.median(known)) if known else None
        candidates = kernel_scale_candidates(r_px, quality, width)
    result = fit(targets, candidates, quality=quality, solver=solver, progress=progress)
    if not result.ok:
        raise RuntimeError(f"fit failed: solver result {result.solver_result}; nothing was written")
    names = param_names(targets)
    view_names = [sc.get("view_name", f"view{i}") for i, sc in enumerate(sidecars)]
    default = {n: DEFAULTS[n] for n in names}
    ks = result.kernel_scale
    img_d, m_d = evaluate(targets, default, ks, quality)
    img_f, m_f = evaluate(targets, result.params, ks, quality)
    rows = [
        {"method": "default", "params": default, **m_d},
        {
            "method": f"fitted ({solver})",
            "params": result.params,
            **m_f,
            "steps": result.steps,
            "evaluations": result.evaluations,
            "seconds": result.seconds,
        },
    ]
    g = None
    if grid:
        g = grid_search(targets, ks, quality=quality, progress=progress)
        _, m_g = evaluate(targets, g.params, ks, quality)
        rows.append(
            {
                "method": "grid",
                "params": g.params,
                **m_g,
                "evaluations": g.evaluations,
                "seconds": g.seconds,
            }
        )
    res = targets[0].shape[::-1]
    params: dict[str, Any] = {
        **result.params,
        "quality": quality,
        "kernel_scale": list(ks),
        "resolution": [int(res[0]), int(res[1])],
        "mse_default": m_d["mse"],
        "mse_fitted": m_f["mse"],
        "evaluations": result.evaluations,
        "seconds": result.seconds,
        "solver_result": result.solver_result,
        "scenes": list(scenes),
        "groundtruth": list(sidecars),
    }
    if g is not None:
        params.update(mse_grid=m_g["mse"], evaluations_grid=g.evaluations, seconds_grid=g.seconds)
    os.makedirs(out, exist_ok=True)
    save_report_png(
        os.path.join(out, "report.png"),
        targets,
        img_d,
        img_f,
        view_names,
        title=f"HDAO fit: {', '.join(scenes)}  quality {quality}  kernel scale {ks[0]:g}",
    )
    save_params(os.path.join(out, "params.json"), params)
    write_json(
        os.path.join(out, "run.json"),
        {
            "scenes": list(scenes),
            "quality": quality,
            "solver": solver,
            "kernel_scale_candidates": [list(c) for c in candidates],
            "searched": result.searched,
            "stages": [vars(s) for s in result.stages],
            "views": view_names,
            "mse_views_fitted": result.mse_views,
            "seconds_total": time.perf_counter() - t_start,
        },
    )
    echo(table(rows))
    echo(
        f"kernel scale {ks[0]:g} x {ks[1]:g} at {res[0]}x{res[1]} (searched "
        f"{', '.join(f'{c[0]:g}' for c in candidates)}); solver result {result.solver_result}"
    )
    echo(
        f"hard MSE {m_d['mse']:.6f} (default) -> {m_f['mse']:.6f} (fitted), "
        f"{m_f['mse'] / m_d['mse']:.2f}x; wrote {out}/params.json, report.png"
    )
    return params
