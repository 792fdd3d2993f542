"""The study's summary: per quality level, the mean fitted error and frame time, the share of the
error reduction each level reaches, and the trade-off in one sentence."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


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
