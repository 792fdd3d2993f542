"""The study's fits: every scene variant x quality level fitted as ``hdao-fit`` does, scored in
hard mode beside the sample's defaults and the grid baseline at the same kernel scale."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._progress import bar


def effect_key(effects: Any) -> str:
    """'depth' for the bare op, else the effects joined: 'normals', 'mask', 'msaa4', ..."""
    names = effects.names()
    return "+".join(names) if names else "depth"


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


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
    jobs_bar = bar(jobs, progress, desc="fits")
    for name, label, normals, ts, radii, gbs, q in jobs_bar:
        names = [g.meta["view_name"] for g in gbs]
        jobs_bar.set_postfix_str(f"{label} q{q}")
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
