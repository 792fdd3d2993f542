"""The study from start to end: every measurement in order, the JSON data, the three files."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Mapping
from typing import Any

from ._config import OUT_NAMES, SCHEMA
from ._fits import effect_key, fit_variants, run_fits
from ._groundtruth import load_scene_targets, noise_curve
from ._markdown import markdown
from ._plot import plot
from ._summary import attach_times, summarise
from ._timing import frame_times


def write_outputs(data: Mapping[str, Any], out: str) -> dict[str, Any]:
    """JSON, Markdown and PNG into ``out``, each atomically; returns what the plot draws."""
    from fit.exr import atomic_path, write_json

    json_name, md_name, png_name = OUT_NAMES
    shown = plot(data, os.path.join(out, png_name))
    with atomic_path(os.path.join(out, md_name), ".md") as tmp, open(tmp, "w") as f:
        f.write(markdown(data))
    write_json(os.path.join(out, json_name), data)
    return shown


def run_study(
    cfg: Mapping[str, Any],
    *,
    out: str = "docs",
    cache: str = "out/cache",
    progress: bool | None = None,
    echo: Callable[[str], Any] = print,
    ray: str | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run every measurement and write the three files; returns (JSON data, what the plot draws).
    ``cfg`` comes from :func:`resolve_config`. With ``ray`` (an address, see ``fit.cluster``)
    the renders and the study points (scene x quality level) run as Ray tasks; the frame
    timings run here while no task is in flight."""
    from fit.cluster import connect

    with connect(ray) as engine:
        return _run_study(cfg, out=out, cache=cache, progress=progress, echo=echo, engine=engine)


def _run_study(cfg, *, out, cache, progress, echo, engine):
    import jax

    if os.path.exists(out) and not os.path.isdir(out):
        raise NotADirectoryError(f"out: {out} exists and is not a directory")
    t_start = time.perf_counter()
    phases: dict[str, float] = {}

    t0 = time.perf_counter()
    scene_data = load_scene_targets(cfg, cache, progress, engine)
    phases["groundtruth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    gt = noise_curve(cfg, cache, progress, engine)
    phases["groundtruth_noise"] = time.perf_counter() - t0

    # one rendered view per effect combination that a fit row uses
    samples: dict[str, tuple[Any, Any, Any]] = {}
    for _name, (targets, _radii, gbs) in scene_data.items():
        for _label, _normals, ts in fit_variants(_name, targets):
            samples.setdefault(effect_key(ts[0].effects), (ts[0].effects, ts[0], gbs[0]))
    t0 = time.perf_counter()
    times = frame_times(cfg, samples, progress)  # every task has finished: nothing runs beside
    phases["frame_time"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    rows = run_fits(cfg, scene_data, progress, engine)
    phases["fits"] = time.perf_counter() - t0
    attach_times(rows, times)

    phases["total"] = time.perf_counter() - t_start
    data = {
        "schema": SCHEMA,
        "config": dict(cfg),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "jax_backend": jax.default_backend(),
        },
        "runtime_seconds": phases,
        "timing": {
            "backend": f"jax.jit on {jax.default_backend()}",
            "resolution": list(cfg["time_resolution"]),
            "repeats": cfg["repeats"],
            "statistic": "median",
            "temperature": cfg["temperature"],
            "entries": times,
        },
        "fits": rows,
        "summary": summarise(rows, cfg["qualities"]),
        "groundtruth": gt,
    }
    shown = write_outputs(data, out)
    echo(data["summary"]["sentence"])
    echo(f"study took {phases['total']:.0f} s; wrote "
         + ", ".join(os.path.join(out, n) for n in OUT_NAMES))
    return data, shown
