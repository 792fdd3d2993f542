"""Reports: a fit's error metrics, printed comparison table and report.png; a render's preview."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hdao_diff import PARAM_NAMES

from .objective import Target, srgb, view_ao


def metrics(t: Target, ao: np.ndarray) -> dict[str, float]:
    """Hard-mode MSE (of AO and of its sRGB transfer), PSNR and SSIM (kornia, 11x11 Gaussian
    window) over counted pixels."""
    import kornia
    import torch

    counted, gt = np.asarray(t.counted), np.asarray(t.ao, np.float32)
    err = (ao - gt)[counted].astype(np.float64)
    mse = float(np.mean(err**2))
    err_srgb = (srgb(np.asarray(ao, np.float64), np) - srgb(gt.astype(np.float64), np))[counted]
    a = torch.from_numpy(np.array(ao, np.float32))[None, None]  # a writable copy
    b = torch.from_numpy(np.array(gt, np.float32))[None, None]
    ssim_map = kornia.metrics.ssim(a, b, window_size=11, max_val=1.0)[0, 0].numpy()
    return {
        "mse": mse,
        "mse_srgb": float(np.mean(err_srgb**2)),
        "psnr": 10.0 * math.log10(1.0 / mse) if mse > 0 else math.inf,
        "ssim": float(ssim_map[counted].mean()),
    }


def evaluate(
    targets: Sequence[Target], params: Mapping[str, float], kernel_scale, quality: int
) -> tuple[list[np.ndarray], dict[str, float]]:
    """Hard AO images per view and the metrics averaged over views."""
    images = [np.asarray(view_ao(t, params, kernel_scale, quality)) for t in targets]
    per = [metrics(t, im) for t, im in zip(targets, images, strict=True)]
    mean = {k: float(np.mean([m[k] for m in per])) for k in per[0]}
    return images, mean


def _cell(v: Any) -> str:
    return f"{v:.5g}" if isinstance(v, (int, float)) else str(v)


def _num(r: Mapping[str, Any], key: str, fmt: str) -> str:
    return format(r[key], fmt) if key in r else "-"


def table(rows: Sequence[Mapping[str, Any]]) -> str:
    """A fixed-width comparison table: one row per method (a row's params may hold text, such
    as a standard error's row saying a parameter is undetermined)."""
    names = [n for n in PARAM_NAMES if any(n in r["params"] for r in rows)]
    head = ["method", *names, "hard MSE", "sRGB MSE", "PSNR", "SSIM", "steps", "evals",
            "seconds"]
    lines = []
    for r in rows:
        vals = [r["method"], *[_cell(r["params"][n]) if n in r["params"] else "-" for n in names]]
        vals += [_num(r, "mse", ".6f"), _num(r, "mse_srgb", ".6f"), _num(r, "psnr", ".2f"),
                 _num(r, "ssim", ".4f")]
        vals += [str(r.get("steps", "-")), str(r.get("evaluations", "-"))]
        vals += [f"{r['seconds']:.1f}" if "seconds" in r else "-"]
        lines.append(vals)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines, strict=True)]
    fmt = lambda row: "  ".join(str(x).rjust(w) for x, w in zip(row, widths, strict=True))
    return "\n".join([fmt(head), fmt(["-" * w for w in widths]), *map(fmt, lines)])


def save_report_png(
    path: str | os.PathLike[str],
    targets: Sequence[Target],
    default: Sequence[np.ndarray],
    fitted: Sequence[np.ndarray],
    names: Sequence[str],
    title: str = "",
) -> None:
    """Ground truth, HDAO default, HDAO fitted and both error maps: one row per view."""
    # A bare Figure on the Agg canvas: no pyplot, so the caller's backend (a notebook's inline
    # one, say) is left alone.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(targets)
    fig = Figure(figsize=(15, 3.2 * n))
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 5, squeeze=False)
    for i, t in enumerate(targets):
        counted, ao = np.asarray(t.counted), np.asarray(t.ao)
        err_d = np.where(counted, np.abs(default[i] - ao), np.nan)
        err_f = np.where(counted, np.abs(fitted[i] - ao), np.nan)
        vmax = float(np.nanmax([np.nanmax(err_d), np.nanmax(err_f), 1e-6]))
        panels = [
            (ao, "ground truth", "gray", 1.0),
            (default[i], "HDAO default", "gray", 1.0),
            (fitted[i], "HDAO fitted", "gray", 1.0),
            (err_d, f"|error| default (MSE {np.nanmean(err_d**2):.4f})", "magma", vmax),
            (err_f, f"|error| fitted (MSE {np.nanmean(err_f**2):.4f})", "magma", vmax),
        ]
        for ax, (img, label, cmap, vm) in zip(axes[i], panels, strict=True):
            im = ax.imshow(img, cmap=cmap, vmin=0.0, vmax=vm, interpolation="nearest")
            ax.set_title(f"{names[i]}: {label}" if label == "ground truth" else label, fontsize=9)
            ax.axis("off")
            if cmap == "magma":
                fig.colorbar(im, ax=ax, fraction=0.046)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    atomic_savefig(fig, path)


def atomic_savefig(fig: Any, path: str | os.PathLike[str], dpi: int = 100) -> None:
    """Write a figure through a temp file + rename, so a crash never leaves half a PNG."""
    from .exr import atomic_path

    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)


def save_preview(gbuffer, path: str | os.PathLike[str], title: str = "") -> None:
    """PNG with AO and camera Z side by side (plus normals / mask / MSAA spread if present)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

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
    atomic_savefig(fig, path)


def stderr_row(params: Mapping[str, float], stderr: Mapping[str, float | None],
               undetermined: Mapping[str, Any]) -> dict[str, Any]:
    """The table row under the fitted one: each parameter's standard error, or the side and
    bound beyond which the data does not pin it."""
    cells: dict[str, Any] = {}
    for n in params:
        if n in undetermined:
            u = undetermined[n]
            cells[n] = f"any {'>=' if u.side == 'above' else '<='} {u.bound:.3g}"
        elif stderr.get(n) is not None:
            cells[n] = f"+-{stderr[n]:.2g}"
        else:
            cells[n] = "n/a"
    return {"method": "  stderr", "params": cells}
