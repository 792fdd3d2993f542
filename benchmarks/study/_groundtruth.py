"""The study's ground truth: each scene's fit targets (rendered or cached), and the noise and
render time of one scene's ray-traced AO against spp."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ._config import cache_dir
from ._progress import bar


def load_scene_targets(cfg: Mapping[str, Any], cache: str, progress: bool | None,
                       engine: Any = None):
    """Per scene: (targets, projected radii in px, G-buffers), rendered or from the cache (with
    a Ray ``engine``, every missing view is first rendered as one task)."""
    from fit import groundtruth
    from fit.app import projected_radius_px, scene_effects
    from fit.cluster import render_views
    from fit.groundtruth import RenderKey
    from fit.objective import target_from_gbuffer
    from fit.scenes import get_scene

    folder = cache_dir(cache, cfg["resolution"], cfg["spp"], cfg["seed"])
    key = lambda sc, v: RenderKey(sc, v, cfg["resolution"], cfg["spp"], None, cfg["seed"])
    if engine is not None:
        render_views([key(sc, v) for sc in (get_scene(n, views=cfg["views"])
                                            for n in cfg["scenes"])
                      for v in range(len(sc.views))], folder, engine=engine, progress=progress)
    out = {}
    for name in bar(cfg["scenes"], progress, desc="ground truth"):
        scene = get_scene(name, views=cfg["views"])
        effects = scene_effects(scene)
        targets, radii, gbs = [], [], []
        for v in range(len(scene.views)):
            gb = groundtruth.render_cached(key(scene, v), folder, progress=False)
            t = target_from_gbuffer(gb, effects, scene.stem(v))
            gb.meta["view_name"] = scene.stem(v)
            targets.append(t)
            radii.append(projected_radius_px(scene.views[v].fov, t, float(gb.meta["radius"])))
            gbs.append(gb)
        out[name] = (targets, radii, gbs)
    return out


def noise_curve(cfg: Mapping[str, Any], cache: str, progress: bool | None,
                engine: Any = None) -> dict[str, Any]:
    """GT noise and render seconds against spp on one scene, view 0 (with a Ray ``engine``, one
    task per missing render)."""
    from fit import groundtruth
    from fit.cluster import render_views
    from fit.groundtruth import RenderKey
    from fit.scenes import get_scene

    scene = get_scene(cfg["noise_scene"], views=1)
    res, seed = cfg["noise_resolution"], cfg["seed"]
    ref_spp, ref_seed = cfg["noise_reference_spp"], seed + 1
    jobs = [(s, seed) for s in cfg["noise_spp"]] + [(ref_spp, ref_seed)]
    folders = {job: cache_dir(cache, res, job[0], job[1], kind="-noise") for job in jobs}
    keys = {job: RenderKey(scene, 0, res, job[0], None, job[1]) for job in jobs}
    if engine is not None:
        render_views([keys[job] for job in jobs], [folders[job] for job in jobs],
                     engine=engine, progress=progress)
    elif any(groundtruth.load_cached(keys[job], folders[job]) is None for job in jobs):
        # a throw-away render first, so no timed render pays the scene build and kernel set-up
        groundtruth.render(RenderKey(scene, 0, res, 2, None, seed), progress=False)
    renders = {}
    for job in bar(jobs, progress, desc="GT noise vs spp"):
        renders[job] = groundtruth.render_cached(keys[job], folders[job], progress=False)
    ref = renders[(ref_spp, ref_seed)]
    valid = np.asarray(ref.valid) > 0.5
    ref_var = float(np.mean(ref.ao_var[valid], dtype=np.float64))
    entries = []
    for spp in cfg["noise_spp"]:
        gb = renders[(spp, seed)]
        diff = (gb.ao - ref.ao)[valid].astype(np.float64)
        var = float(np.mean(gb.ao_var[valid], dtype=np.float64))
        entries.append({
            "spp": spp,
            "rms_vs_reference": float(np.sqrt(np.mean(diff**2))),
            "sqrt_mean_var": math.sqrt(var),
            # what the RMS should be for independent estimates: both standard errors combined
            "rms_expected": math.sqrt(var + ref_var),
            "render_seconds": float(gb.meta["render_seconds"]),
            "cached": bool(gb.meta.get("cached", False)),
        })
    return {
        "scene": scene.name,
        "view": 0,
        "resolution": list(res),
        "seed": seed,
        "valid_pixels": int(valid.sum()),
        "reference": {
            "spp": ref_spp,
            "seed": ref_seed,
            "sqrt_mean_var": math.sqrt(ref_var),
            "render_seconds": float(ref.meta["render_seconds"]),
            "cached": bool(ref.meta.get("cached", False)),
        },
        "entries": entries,
    }
