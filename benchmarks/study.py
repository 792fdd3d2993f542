"""What accuracy costs in time: fitted HDAO error against ray-traced AO per quality level, next to
the forward time per 1920x1080 frame, and the ground truth's own noise and cost against spp.

``python -m benchmarks.study`` (``make study``) writes ``docs/accuracy_vs_time.json`` (every
number), ``docs/accuracy_vs_time.md`` (tables) and ``docs/accuracy_vs_time.png`` (error against
milliseconds; ground-truth noise and render time against spp). ``--tiny`` runs a seconds-scale
configuration (one scene, two quality levels, 32x32) that the test suite uses.

Three measurements, each independent of the others:

- fits: every scene x quality level (x with and without the normals path, on scenes that declare
  normals) is fitted with :func:`fit.solve.fit` exactly as ``hdao-fit`` does (kernel-scale
  candidates from the projected AO radius, a hard-mode scan, several Levenberg-Marquardt starts
  under a temperature continuation, a hard-mode polish), and scored in hard mode: MSE and SSIM
  (:func:`fit.report.metrics`) over the valid, unmasked pixels; beside it the grid baseline
  (:func:`fit.baseline.grid_search`) at the same kernel scale, so a level where both rise is the
  operator's and one where only the fit does is the optimiser's.
- frame time: the JAX ``jit`` forward (hard and soft) of one 1920x1080 frame per quality level and
  effect combination, on the study's own rendered buffers upsampled (nearest) to 1920x1080. The
  op has no data-dependent control flow, so the time depends on the size, quality and effects
  only; each row of the fit table takes the time of its own effects. The median of ``repeats``
  runs after one compile-and-warm-up call; the runs go in rounds over every case, so a burst of
  load from other processes falls on all cases alike.
- ground truth: one scene at a small resolution rendered at every spp of ``--noise-spp``, and once
  at a reference spp (4x the largest, another seed); the RMS AO difference to the reference and
  ``sqrt(mean AO.var)`` (the estimator's own standard error) over valid pixels, and Mitsuba's
  render seconds (including scene set-up).

Ground truth is cached under ``<cache>/study-...`` (one folder per resolution, spp and seed, since
a cache folder holds one render per scene view); a warm cache skips every render and reports the
render seconds recorded when it was made.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

SCHEMA = 1

#: The full study (``make study``): fits at 128x128 with 1024-spp ground truth, noise curve at
#: 64x64 from 64 to 4096 spp. Chosen so a cold run fits in about 20 minutes on 2 CPU cores.
FULL: dict[str, Any] = {
    "scenes": None,  # None: every built-in scene
    "resolution": "128",
    "qualities": [1, 2, 3, 4],
    "spp": 1024,
    "views": 1,
    "scale_factors": None,  # None: fit.solve.SCALE_FACTORS
    "noise_scene": None,  # None: the first scene
    "noise_resolution": "64",
    "noise_spp": [64, 256, 1024, 4096],
    "time_resolution": "1920x1080",
    "repeats": 7,
    "temperature": 0.1,
}

#: ``--tiny``: the end-to-end test's configuration (seconds of rendering, two small fits).
TINY: dict[str, Any] = {
    "scenes": ["crevices"],
    "resolution": "32",
    "qualities": [1, 2],
    "spp": 32,
    "views": 1,
    "scale_factors": [1.0],
    "noise_scene": None,
    "noise_resolution": "16",
    "noise_spp": [16, 64],
    "time_resolution": "64x36",
    "repeats": 2,
    "temperature": 0.1,
}

OUT_NAMES = ("accuracy_vs_time.json", "accuracy_vs_time.md", "accuracy_vs_time.png")


# ----------------------------------------------------------------------------- configuration
def resolve_config(args: Mapping[str, Any]) -> dict[str, Any]:
    """Explicit options over the preset (``TINY`` with ``tiny``, else ``FULL``), validated."""
    from fit.groundtruth import parse_resolution
    from fit.scenes import BUILTIN, get_scene
    from fit.solve import SCALE_FACTORS
    from hdao_diff import QUALITIES

    preset = TINY if args.get("tiny") else FULL
    cfg = {k: (args[k] if args.get(k) is not None else v) for k, v in preset.items()}
    cfg["scenes"] = list(cfg["scenes"] or BUILTIN)
    for s in cfg["scenes"]:
        get_scene(s)  # raises SceneError naming the known scenes
    cfg["noise_scene"] = cfg["noise_scene"] or cfg["scenes"][0]
    get_scene(cfg["noise_scene"])
    for key in ("resolution", "noise_resolution", "time_resolution"):
        cfg[key] = list(parse_resolution(cfg[key]))
    cfg["qualities"] = sorted({int(q) for q in cfg["qualities"]})
    bad = [q for q in cfg["qualities"] if q not in QUALITIES]
    if bad or not cfg["qualities"]:
        raise ValueError(f"qualities: expected some of {list(QUALITIES)}, got {cfg['qualities']}")
    cfg["scale_factors"] = [float(f) for f in (cfg["scale_factors"] or SCALE_FACTORS)]
    cfg["noise_spp"] = sorted({int(s) for s in cfg["noise_spp"]})
    for key, values in (("spp", [cfg["spp"]]), ("noise_spp", cfg["noise_spp"]),
                        ("repeats", [cfg["repeats"]]), ("views", [cfg["views"]])):
        if not values or any(int(v) < 1 for v in values):
            raise ValueError(f"{key}: expected integers >= 1, got {values}")
    if any(s < 2 for s in cfg["noise_spp"]):
        raise ValueError("noise_spp: expected spp >= 2 (the variance needs two samples)")
    if not (cfg["temperature"] > 0 and math.isfinite(cfg["temperature"])):
        raise ValueError(f"temperature: expected a finite value > 0, got {cfg['temperature']}")
    cfg["noise_reference_spp"] = 4 * cfg["noise_spp"][-1]
    cfg["seed"] = int(args.get("seed") or 0)
    cfg["solver"] = "lm"
    cfg["tiny"] = bool(args.get("tiny"))
    return cfg


def cache_dir(root: str, resolution: Sequence[int], spp: int, seed: int, kind: str = "") -> str:
    """One cache folder per render configuration (a folder holds one render per scene view)."""
    w, h = resolution
    return os.path.join(root, f"study{kind}-{w}x{h}-{spp}spp-seed{seed}")


# ------------------------------------------------------------------------------ small helpers
def effect_key(effects: Any) -> str:
    """'depth' for the bare op, else the effects joined: 'normals', 'mask', 'msaa4', ..."""
    names = effects.names()
    return "+".join(names) if names else "depth"


def upsample_nearest(a: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of the last two axes (keeps +inf sky and exact normals)."""
    h, w = a.shape[-2:]
    rows = (np.arange(height) * h) // height
    cols = (np.arange(width) * w) // width
    return np.ascontiguousarray(a[..., rows[:, None], cols[None, :]])


def median_ms(runs: Sequence[float]) -> float:
    return 1000.0 * statistics.median(runs)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _bar(iterable, progress: bool | None, **kw):
    from tqdm import tqdm

    return tqdm(iterable, disable=progress is False, **kw)


# -------------------------------------------------------------------------------- ground truth
def load_scene_targets(cfg: Mapping[str, Any], cache: str, progress: bool | None,
                       engine: Any = None):
    """Per scene: (targets, projected radii in px, G-buffers), rendered or from the cache (with
    a Ray ``engine``, every missing view is first rendered as one task)."""
    from fit import groundtruth
    from fit.app import projected_radius_px, scene_effects
    from fit.cluster import RenderRequest, render_views
    from fit.objective import target_from_gbuffer
    from fit.scenes import get_scene

    folder = cache_dir(cache, cfg["resolution"], cfg["spp"], cfg["seed"])
    if engine is not None:
        render_views([RenderRequest(sc, v, cfg["resolution"], cfg["spp"], None, cfg["seed"])
                      for sc in (get_scene(n, views=cfg["views"]) for n in cfg["scenes"])
                      for v in range(len(sc.views))], folder, engine=engine, progress=progress)
    out = {}
    for name in _bar(cfg["scenes"], progress, desc="ground truth"):
        scene = get_scene(name, views=cfg["views"])
        effects = scene_effects(scene)
        targets, radii, gbs = [], [], []
        for v in range(len(scene.views)):
            gb = groundtruth.render_cached(scene, v, cfg["resolution"], cfg["spp"], None,
                                           cfg["seed"], folder, progress=False)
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
    from fit.cluster import RenderRequest, render_views
    from fit.scenes import get_scene

    scene = get_scene(cfg["noise_scene"], views=1)
    res, seed = cfg["noise_resolution"], cfg["seed"]
    ref_spp, ref_seed = cfg["noise_reference_spp"], seed + 1
    jobs = [(s, seed) for s in cfg["noise_spp"]] + [(ref_spp, ref_seed)]
    folders = {job: cache_dir(cache, res, job[0], job[1], kind="-noise") for job in jobs}
    if engine is not None:
        render_views([RenderRequest(scene, 0, res, spp, None, sd) for spp, sd in jobs],
                     [folders[job] for job in jobs], engine=engine, progress=progress)
    elif any(groundtruth.load_cached(scene, 0, res, spp, None, sd, folders[(spp, sd)]) is None
           for spp, sd in jobs):
        # a throw-away render first, so no timed render pays the scene build and kernel set-up
        groundtruth.render(scene, 0, res, 2, None, seed, progress=False)
    renders = {}
    for spp, sd in _bar(jobs, progress, desc="GT noise vs spp"):
        renders[(spp, sd)] = groundtruth.render_cached(scene, 0, res, spp, None, sd,
                                                       folders[(spp, sd)], progress=False)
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


# ---------------------------------------------------------------------------------- frame time
def frame_buffers(effects: Any, target: Any, gbuffer: Any, width: int, height: int):
    """The (z, normals, mask) one timed frame reads: a rendered view upsampled to the frame."""
    import jax.numpy as jnp

    z = gbuffer.msaa if effects.msaa else target.z
    z = jnp.asarray(upsample_nearest(np.asarray(z, np.float32), height, width))
    n = m = None
    if effects.normals:
        n = jnp.asarray(upsample_nearest(np.asarray(target.normals), height, width))
    if effects.mask:
        m = jnp.asarray(upsample_nearest(np.asarray(target.mask), height, width))
    return z, n, m


def frame_fn(effects: Any, quality: int, temperature: float | None) -> Callable:
    """The jitted frame: MSAA resolve (when declared) then HDAO with the sample's defaults; the
    buffers are arguments, so nothing is folded in as a constant."""
    import jax

    import hdao_diff.jax as hdj

    def f(z, normals, mask):
        if effects.msaa:
            z = hdj.resolve_msaa(z, "min")
        kw: dict[str, Any] = {}
        if effects.normals:
            kw["normals"] = normals
        if effects.mask:
            kw["mask"] = mask
        return hdj.hdao(z, quality=quality, temperature=temperature, **kw)

    return jax.jit(f)


def call_seconds(fn: Callable, args: Sequence[Any]) -> float:
    """Wall seconds of one call, until its result is ready."""
    t0 = time.perf_counter()
    fn(*args).block_until_ready()
    return time.perf_counter() - t0


def frame_times(cfg, samples: Mapping[str, tuple[Any, Any, Any]], progress) -> list[dict]:
    """Hard and soft forward time per frame, per effect combination and quality level.

    Every case is compiled and warmed up first; then ``repeats`` rounds run each case once, so a
    burst of load from other processes falls on every case alike rather than on a few."""
    w, h = cfg["time_resolution"]
    cases = []
    for key in sorted(samples):
        effects, target, gb = samples[key]
        args = frame_buffers(effects, target, gb, w, h)
        for q in cfg["qualities"]:
            for mode, temp in (("hard", None), ("soft", cfg["temperature"])):
                cases.append({"effect": key, "quality": q, "mode": mode, "args": args,
                              "fn": frame_fn(effects, q, temp), "runs": []})
    for c in _bar(cases, progress, desc=f"frame time {w}x{h}: compile"):
        c["first"] = call_seconds(c["fn"], c["args"])
    for _ in _bar(range(cfg["repeats"]), progress, desc=f"frame time {w}x{h}: rounds"):
        for c in cases:
            c["runs"].append(call_seconds(c["fn"], c["args"]))
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    for c in cases:
        row = rows.setdefault((c["effect"], c["quality"]),
                              {"effect": c["effect"], "quality": c["quality"]})
        m = c["mode"]
        row[f"{m}_ms"] = median_ms(c["runs"])
        row[f"{m}_min_ms"] = 1000.0 * min(c["runs"])
        row[f"{m}_runs_ms"] = [1000.0 * r for r in c["runs"]]
        row[f"{m}_first_call_s"] = c["first"]
    return list(rows.values())


# ------------------------------------------------------------------------------------- fits
def fit_variants(name: str, targets: Sequence[Any]) -> list[tuple[str, bool, list[Any]]]:
    """(label, normals used, targets): the scene as declared, plus a normals-off copy when the
    scene declares normals (its effects with normals=False and no normals array)."""
    from fit.objective import Target

    out = [(name, bool(targets[0].effects.normals), list(targets))]
    if targets[0].effects.normals:
        off = [
            Target(z=t.z, ao=t.ao, weight=t.weight, normals=None, mask=t.mask,
                   effects=dataclasses.replace(t.effects, normals=False))
            for t in targets
        ]
        out.append((f"{name} (no normals)", False, off))
    return out


def _fit_point(cfg, scene_data, quality):
    """One study point as a Ray task: one scene at one quality level (its fit variants)."""
    return run_fits({**cfg, "qualities": [quality]}, scene_data, False)


def run_fits(cfg, scene_data, progress, engine: Any = None) -> list[dict[str, Any]]:
    if engine is not None:  # one task per scene x quality level; rows in the in-process order
        import contextlib

        points = [(name, q) for name in scene_data for q in cfg["qualities"]]
        done: dict[tuple[str, int], list[dict[str, Any]]] = {}
        tasks = engine.run(_fit_point, [(cfg, {n: scene_data[n]}, q) for n, q in points],
                           desc="fits (Ray)", progress=progress)
        with contextlib.closing(tasks):
            for k, rows in tasks:
                done[points[k]] = rows
        return [done[(name, q)][v] for name in scene_data
                for v in range(len(done[(name, cfg["qualities"][0])])) for q in cfg["qualities"]]
    from fit.baseline import grid_search
    from fit.objective import param_names
    from fit.report import evaluate
    from fit.solve import fit, kernel_scale_candidates
    from hdao_diff import DEFAULTS

    jobs = []
    for name, (targets, radii, gbs) in scene_data.items():
        for label, normals, ts in fit_variants(name, targets):
            for q in cfg["qualities"]:
                jobs.append((name, label, normals, ts, radii, gbs, q))
    rows = []
    bar = _bar(jobs, progress, desc="fits")
    for name, label, normals, ts, radii, gbs, q in bar:
        names = [g.meta["view_name"] for g in gbs]
        bar.set_postfix_str(f"{label} q{q}")
        width = ts[0].shape[1]
        candidates = kernel_scale_candidates(float(np.median(radii)), q, width,
                                             cfg["scale_factors"])
        res = fit(ts, candidates, quality=q, solver=cfg["solver"], progress=False)
        ks = res.kernel_scale
        default = {n: DEFAULTS[n] for n in param_names(ts)}
        _, m_d = evaluate(ts, default, ks, q)
        _, m_f = evaluate(ts, res.params, ks, q)
        # the grid at the fit's kernel scale: a level where both dip is the operator's, one
        # where only the fit does is the optimiser's
        g = grid_search(ts, ks, quality=q, progress=False)
        _, m_g = evaluate(ts, g.params, ks, q)
        counted_var = [float(np.mean(g.ao_var[np.asarray(t.counted)], dtype=np.float64))
                       for t, g in zip(ts, gbs, strict=True)]
        rows.append({
            "scene": name,
            "label": label,
            "normals": normals,
            "effect": effect_key(ts[0].effects),
            "quality": q,
            "views": names,
            "kernel_scale": list(ks),
            "kernel_scale_candidates": [list(c) for c in candidates],
            "params": res.params,
            "mse_default": m_d["mse"],
            "mse_fitted": m_f["mse"],
            "mse_grid": m_g["mse"],
            "fit_over_grid": m_f["mse"] / m_g["mse"] if m_g["mse"] > 0 else None,
            "params_grid": g.params,
            "evaluations_grid": g.evaluations,
            "grid_seconds": g.seconds,
            "psnr_fitted": _finite_or_none(m_f["psnr"]),
            "ssim_default": m_d["ssim"],
            "ssim_fitted": m_f["ssim"],
            # the part of any MSE that is the ground truth's own Monte-Carlo noise
            "gt_mean_var": float(np.mean(counted_var)),
            "fit_seconds": res.seconds,
            "steps": res.steps,
            "evaluations": res.evaluations,
            "solver_result": res.solver_result,
            "ok": bool(res.ok),
        })
    return rows


# ----------------------------------------------------------------------------------- summary
def attach_times(rows: list[dict], times: Sequence[Mapping[str, Any]]) -> None:
    """Give each fit row the frame time of its own effects and quality."""
    by = {(t["effect"], t["quality"]): t for t in times}
    for r in rows:
        t = by[(r["effect"], r["quality"])]
        r["hard_ms"], r["soft_ms"] = t["hard_ms"], t["soft_ms"]


def summarise(rows: Sequence[Mapping[str, Any]], qualities: Sequence[int]) -> dict[str, Any]:
    """Per quality level, over every fitted line (scene variant): mean fitted MSE and SSIM, mean
    hard and soft frame time, and the share of the error reduction from the lowest to the
    highest level that this level reaches, next to its share of the highest level's time."""
    per = []
    for q in qualities:
        rs = [r for r in rows if r["quality"] == q]
        per.append({
            "quality": q,
            "lines": len(rs),
            "mse_fitted_mean": float(np.mean([r["mse_fitted"] for r in rs])),
            "mse_grid_mean": float(np.mean([r["mse_grid"] for r in rs])),
            "mse_default_mean": float(np.mean([r["mse_default"] for r in rs])),
            "ssim_fitted_mean": float(np.mean([r["ssim_fitted"] for r in rs])),
            "hard_ms_mean": float(np.mean([r["hard_ms"] for r in rs])),
            "soft_ms_mean": float(np.mean([r["soft_ms"] for r in rs])),
        })
    lo, hi = per[0], per[-1]
    span = lo["mse_fitted_mean"] - hi["mse_fitted_mean"]
    for p in per:
        p["gain_share"] = (
            (lo["mse_fitted_mean"] - p["mse_fitted_mean"]) / span if len(per) > 1 and span else None
        )
        p["hard_time_share"] = p["hard_ms_mean"] / hi["hard_ms_mean"]
    return {"per_quality": per, "sentence": tradeoff_sentence(per)}


def tradeoff_sentence(per: Sequence[Mapping[str, Any]]) -> str:
    """The trade-off in one sentence, from the numbers: the lowest level that reaches 75% of
    the error reduction from the lowest to the highest level (below the highest when it can)."""
    lo, hi = per[0], per[-1]
    if len(per) < 2:
        return f"Only quality {lo['quality']} was measured."
    if lo["mse_fitted_mean"] <= hi["mse_fitted_mean"]:
        return (
            f"Raising the quality from {lo['quality']} to {hi['quality']} does not lower the mean "
            f"fitted MSE here ({lo['mse_fitted_mean']:.4g} -> {hi['mse_fitted_mean']:.4g}) but "
            f"costs {hi['hard_ms_mean'] / lo['hard_ms_mean']:.2f}x the hard-mode frame time."
        )
    if len(per) == 2:
        return (
            f"Going from quality {lo['quality']} to {hi['quality']} lowers the mean fitted "
            f"hard-mode MSE from {lo['mse_fitted_mean']:.4g} to {hi['mse_fitted_mean']:.4g} for "
            f"{hi['hard_ms_mean'] / lo['hard_ms_mean']:.2f}x the hard-mode frame time "
            f"({lo['hard_ms_mean']:.3g} ms -> {hi['hard_ms_mean']:.3g} ms per frame)."
        )
    inner = [p for p in per[1:-1] if p["gain_share"] >= 0.75]
    pick = inner[0] if inner else per[-2]
    reach = "reaches" if pick["gain_share"] >= 0.75 else "reaches only"
    return (
        f"Quality {pick['quality']} {reach} {100 * pick['gain_share']:.0f}% of the fitted-error "
        f"reduction from quality {lo['quality']} to {hi['quality']} (mean hard-mode MSE "
        f"{lo['mse_fitted_mean']:.4g} at {lo['quality']}, {pick['mse_fitted_mean']:.4g} at "
        f"{pick['quality']}, {hi['mse_fitted_mean']:.4g} at {hi['quality']}) for "
        f"{100 * pick['hard_time_share']:.0f}% of quality {hi['quality']}'s hard-mode frame time "
        f"({pick['hard_ms_mean']:.3g} ms vs {hi['hard_ms_mean']:.3g} ms per frame)."
    )


# ------------------------------------------------------------------------------------ outputs
def fmt(x: Any) -> str:
    """Every number in the Markdown tables: 4 significant digits (parsed back by the tests)."""
    if x is None:
        return "-"
    if isinstance(x, bool) or isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.4g}"


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return lines


def markdown(data: Mapping[str, Any]) -> str:
    cfg, timing, gt = data["config"], data["timing"], data["groundtruth"]
    w, h = cfg["resolution"]
    tw, th = timing["resolution"]
    rt = data["runtime_seconds"]
    lines = [
        "# Accuracy against time",
        "",
        f"Generated by `python -m benchmarks.study{' --tiny' if cfg['tiny'] else ''}` "
        f"({rt['total']:.0f} s on {data['machine']['cpu_count']} CPU cores; numbers in "
        "`accuracy_vs_time.json`, plot `accuracy_vs_time.png`). Timings are medians of "
        f"{timing['repeats']} runs on a shared machine, so they are noisy.",
        "",
        data["summary"]["sentence"],
        "",
        "## Fitted error and frame time, per scene and quality level",
        "",
        f"Fits at {w}x{h} against {cfg['spp']}-spp Mitsuba AO ({cfg['views']} view(s) per scene, "
        f"solver {cfg['solver']}); error in hard mode over valid, unmasked pixels; MSE default is "
        "the sample's parameters at the fitted kernel scale; MSE grid is the grid baseline's at "
        "the same kernel scale (a level where both rise is the operator's, one where only the "
        "fit rises is the optimiser's). GT var is the ground truth's mean "
        "AO variance, the part of any MSE that is Monte-Carlo noise. ms: JAX jit forward per "
        f"{tw}x{th} frame ({timing['backend']}) with the row's effects.",
        "",
    ]
    head = ["scene", "normals", "effects", "quality", "kernel scale", "MSE default",
            "MSE fitted", "MSE grid", "fit/grid", "SSIM default", "SSIM fitted", "GT var",
            "hard ms", "soft ms", "fit s", "grid s"]
    rows = [
        [r["label"], "yes" if r["normals"] else "no", r["effect"], fmt(r["quality"]),
         fmt(r["kernel_scale"][0]), fmt(r["mse_default"]), fmt(r["mse_fitted"]),
         fmt(r["mse_grid"]), fmt(r["fit_over_grid"]), fmt(r["ssim_default"]),
         fmt(r["ssim_fitted"]), fmt(r["gt_mean_var"]),
         fmt(r["hard_ms"]), fmt(r["soft_ms"]), fmt(r["fit_seconds"]), fmt(r["grid_seconds"])]
        for r in data["fits"]
    ]
    lines += _table(head, rows)
    lines += [
        "",
        "## Mean over scenes, per quality level",
        "",
        "Gain share: the part of the mean fitted-MSE reduction from the lowest to the highest "
        "level that this level reaches. Time share: its hard-mode time over the highest level's.",
        "",
    ]
    head = ["quality", "lines", "MSE default", "MSE fitted", "MSE grid", "SSIM fitted",
            "gain share", "hard ms", "soft ms", "time share"]
    rows = [
        [fmt(p["quality"]), fmt(p["lines"]), fmt(p["mse_default_mean"]),
         fmt(p["mse_fitted_mean"]), fmt(p["mse_grid_mean"]), fmt(p["ssim_fitted_mean"]),
         fmt(p["gain_share"]),
         fmt(p["hard_ms_mean"]), fmt(p["soft_ms_mean"]), fmt(p["hard_time_share"])]
        for p in data["summary"]["per_quality"]
    ]
    lines += _table(head, rows)
    lines += [
        "",
        f"## Frame time per {tw}x{th} frame, per effects and quality level",
        "",
        f"Median of {timing['repeats']} runs after a first (compiling) call, in rounds that run "
        "every case once (so load from other processes falls on all alike); soft mode at "
        f"temperature {timing['temperature']:g}; the sample's default parameters and kernel "
        "scale; buffers are the study's renders upsampled (nearest).",
        "",
    ]
    head = ["effects", "quality", "hard ms", "soft ms", "first call hard s", "first call soft s"]
    rows = [
        [t["effect"], fmt(t["quality"]), fmt(t["hard_ms"]), fmt(t["soft_ms"]),
         fmt(t["hard_first_call_s"]), fmt(t["soft_first_call_s"])]
        for t in timing["entries"]
    ]
    lines += _table(head, rows)
    gw, gh = gt["resolution"]
    ref = gt["reference"]
    lines += [
        "",
        "## Ground truth: noise and render time against spp",
        "",
        f"Scene {gt['scene']} view {gt['view']} at {gw}x{gh} ({gt['valid_pixels']} valid pixels). "
        f"RMS against a {ref['spp']}-spp reference rendered with another seed (its own "
        f"sqrt(mean var) is {ref['sqrt_mean_var']:.4g}, render {ref['render_seconds']:.4g} s); "
        "expected RMS combines both estimates' standard errors. Render seconds include "
        "Mitsuba's scene set-up and are the ones recorded when each render was made.",
        "",
    ]
    head = ["spp", "RMS vs reference", "expected RMS", "sqrt(mean var)", "render s"]
    rows = [
        [fmt(e["spp"]), fmt(e["rms_vs_reference"]), fmt(e["rms_expected"]),
         fmt(e["sqrt_mean_var"]), fmt(e["render_seconds"])]
        for e in gt["entries"]
    ]
    lines += _table(head, rows)
    return "\n".join(lines) + "\n"


def plot(data: Mapping[str, Any], path: str) -> dict[str, dict[str, dict[str, list[float]]]]:
    """Write the two-panel PNG; returns what each panel draws, read back from its axes:
    {"error_vs_ms": {line label: {"x": [...], "y": [...]}}, "groundtruth_vs_spp": {...}}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fit.report import atomic_savefig

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.2))
    tw, th = data["timing"]["resolution"]
    labels = list(dict.fromkeys(r["label"] for r in data["fits"]))
    for label in labels:
        rs = sorted((r for r in data["fits"] if r["label"] == label), key=lambda r: r["quality"])
        x, y = [r["hard_ms"] for r in rs], [r["mse_fitted"] for r in rs]
        (ln,) = ax1.plot(x, y, "o-", label=label)
        ax1.plot(x, [r["mse_grid"] for r in rs], "x:", color=ln.get_color(),
                 label=f"{label} (grid)")
        for r in rs:
            ax1.annotate(f"q{r['quality']}", (r["hard_ms"], r["mse_fitted"]), fontsize=7,
                         xytext=(3, 3), textcoords="offset points", color=ln.get_color())
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel(f"hard-mode forward ms per {tw}x{th} frame (JAX jit, CPU)")
    ax1.set_ylabel("hard-mode MSE vs ray-traced AO (fit: solid, grid: dotted)")
    w, h = data["config"]["resolution"]
    ax1.set_title(f"Error against time: one point per quality level (fits at {w}x{h})",
                  fontsize=10)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)

    gt = data["groundtruth"]
    spp = [e["spp"] for e in gt["entries"]]
    ax2.plot(spp, [e["rms_vs_reference"] for e in gt["entries"]], "o-", color="C0",
             label=f"RMS vs {gt['reference']['spp']}-spp reference")
    ax2.plot(spp, [e["sqrt_mean_var"] for e in gt["entries"]], "s--", color="C1",
             label="sqrt(mean AO.var)")
    ax2.set_xscale("log", base=2)
    ax2.set_yscale("log")
    ax2.set_xlabel("samples per pixel")
    ax2.set_ylabel("ground-truth AO noise")
    ax3 = ax2.twinx()
    ax3.plot(spp, [e["render_seconds"] for e in gt["entries"]], "^:", color="C3",
             label="render seconds")
    ax3.set_yscale("log")
    ax3.set_ylabel("render seconds (Mitsuba, CPU)")
    gw, gh = gt["resolution"]
    ax2.set_title(f"Ground truth: {gt['scene']} at {gw}x{gh}", fontsize=10)
    ax2.grid(True, which="both", alpha=0.3)
    h1, l1 = ax2.get_legend_handles_labels()
    h3, l3 = ax3.get_legend_handles_labels()
    ax2.legend(h1 + h3, l1 + l3, fontsize=8, loc="upper center")
    fig.tight_layout()

    def drawn(*axes):
        return {
            ln.get_label(): {"x": [float(v) for v in ln.get_xdata()],
                             "y": [float(v) for v in ln.get_ydata()]}
            for ax in axes for ln in ax.get_lines()
        }

    shown = {"error_vs_ms": drawn(ax1), "groundtruth_vs_spp": drawn(ax2, ax3)}
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return shown


def write_outputs(data: Mapping[str, Any], out: str) -> dict[str, Any]:
    """JSON, Markdown and PNG into ``out``, each atomically; returns what the plot draws."""
    from fit.exr import atomic_path, write_json

    json_name, md_name, png_name = OUT_NAMES
    shown = plot(data, os.path.join(out, png_name))
    with atomic_path(os.path.join(out, md_name), ".md") as tmp, open(tmp, "w") as f:
        f.write(markdown(data))
    write_json(os.path.join(out, json_name), data)
    return shown


# ---------------------------------------------------------------------------------- the study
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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.study",
        description="Accuracy against time: fit HDAO per scene and quality level against "
        "ray-traced AO, time the 1920x1080 forward, and measure the ground truth's noise and "
        "cost against spp. Writes accuracy_vs_time.{json,md,png} into --out. Every option "
        "defaults to the full study (or to --tiny's configuration with --tiny).",
    )
    p.add_argument("--tiny", action="store_true",
                   help="a seconds-scale configuration: crevices, qualities 1 2, 32x32, 32 spp, "
                   "one kernel scale, frame time at 64x36 (what the test suite runs)")
    p.add_argument("--scenes", nargs="+", metavar="NAME",
                   help="built-in scenes or Mitsuba XML files (default: every built-in scene)")
    p.add_argument("--resolution", metavar="N|WxH", help="fit resolution (default 128)")
    p.add_argument("--qualities", nargs="+", type=int, metavar="Q",
                   help="quality levels to fit and time (default 1 2 3 4)")
    p.add_argument("--spp", type=int, help="ground-truth spp of the fits (default 1024)")
    p.add_argument("--views", type=int, help="views per scene fitted together (default 1)")
    p.add_argument("--scale-factors", nargs="+", type=float, metavar="F",
                   help="kernel-scale candidates as multiples of the projected-radius scale "
                   "(default: fit.solve.SCALE_FACTORS)")
    p.add_argument("--noise-scene", metavar="NAME",
                   help="scene of the ground-truth noise curve (default: the first scene)")
    p.add_argument("--noise-resolution", metavar="N|WxH",
                   help="resolution of the noise curve (default 64)")
    p.add_argument("--noise-spp", nargs="+", type=int, metavar="SPP",
                   help="spp list of the noise curve (default 64 256 1024 4096); the reference "
                   "is rendered at 4x the largest with another seed")
    p.add_argument("--time-resolution", metavar="WxH",
                   help="frame size of the forward timing (default 1920x1080)")
    p.add_argument("--repeats", type=int, help="timed rounds over every configuration (default 7)")
    p.add_argument("--temperature", type=float, help="soft-mode temperature timed (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="ground-truth random stream (default 0)")
    p.add_argument("--cache", default="out/cache",
                   help="ground-truth cache root (default out/cache; the study uses "
                   "study-* folders in it)")
    p.add_argument("--out", default="docs", help="output folder (default docs)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bars")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run the renders and the study points (scene x quality) as Ray tasks: "
                   "local, auto, HOST:PORT or ray://HOST:PORT (default: in this process)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from fit.cluster import ClusterError, parse_address

    try:
        cfg = resolve_config(vars(args))
        if args.ray is not None:
            parse_address(args.ray, "--ray")
    except ValueError as exc:  # SceneError is a ValueError
        print(f"benchmarks.study: error: {exc}", file=sys.stderr)
        return 2
    try:
        run_study(cfg, out=args.out, cache=args.cache,
                  progress=False if args.no_progress else None, ray=args.ray)
    except ClusterError as exc:
        print(f"benchmarks.study: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
