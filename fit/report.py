"""Reports: a fit's error metrics, printed comparison table and report.png; a render's preview."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdao_diff import PARAM_NAMES

from .objective import Target, srgb, view_ao

#: The longest side, in pixels, of a report panel: larger views are area-averaged down to it
#: (by a whole factor), and their SSIM is taken at that size.
PANEL_SIDE = 512
#: SSIM's window (kornia's and the paper's): 11 taps of a Gaussian of sigma 1.5, and its
#: constants for data in [0, 1], (0.01)^2 and (0.03)^2, with kornia's denominator epsilon.
SSIM_TAPS, SSIM_SIGMA, SSIM_C1, SSIM_C2, SSIM_EPS = 11, 1.5, 1e-4, 9e-4, 1e-12


def panel_factor(shape: Sequence[int]) -> int:
    """The whole factor that brings an (H, W) view's longest side to at most `PANEL_SIDE`
    (1: the view is shown, and its SSIM taken, as it is)."""
    return max(1, math.ceil(max(shape) / PANEL_SIDE))


def panel_shape(shape: Sequence[int]) -> tuple[int, int]:
    """(H, W) of the view's report panel."""
    f = panel_factor(shape)
    return (math.ceil(shape[0] / f), math.ceil(shape[1] / f))


def _block_sum(x: np.ndarray, factor: int) -> np.ndarray:
    """Sums over `factor` x `factor` blocks, the bottom and right edges zero-padded."""
    h, w = x.shape
    ph, pw = (-h) % factor, (-w) % factor
    if ph or pw:
        x = np.pad(x, ((0, ph), (0, pw)))
    rows = x.reshape(h + ph, (w + pw) // factor, factor).sum(-1)
    return rows.reshape((h + ph) // factor, factor, (w + pw) // factor).sum(1)


def _block_count(ok: np.ndarray, factor: int) -> np.ndarray:
    """How many pixels of each block `ok` holds."""
    if ok.all():  # the common case, without a pass over the mask: the blocks' own sizes
        h, w = ok.shape
        edge = lambda n: np.minimum(factor, n - factor * np.arange(math.ceil(n / factor)))
        return np.outer(edge(h), edge(w))
    return _block_sum(ok.astype(np.int32), factor)


def _block_mean(a: np.ndarray, factor: int, ok: np.ndarray, count: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = _block_sum(np.where(ok, a, np.float32(0.0)), factor) / count
    return np.where(count > 0, mean, np.nan).astype(np.float32)


def downsample(img: Any, factor: int, where: Any = None) -> np.ndarray:
    """The area average of `img` (H, W) over `factor` x `factor` blocks, of its finite pixels
    (and only those in `where`, a bool (H, W), when given); a block at the bottom or right edge
    averages what it holds, and a block with no such pixel is NaN. Factor 1 keeps the image
    (as float32, NaN outside those pixels)."""
    a = np.asarray(img, np.float32)
    ok = np.isfinite(a) if where is None else np.isfinite(a) & np.asarray(where, bool)
    if factor == 1:
        return np.where(ok, a, np.float32(np.nan))
    return _block_mean(a, factor, ok, _block_count(ok, factor))


def _gaussian_blur(x: np.ndarray) -> np.ndarray:
    """SSIM's separable Gaussian window, borders reflected (torch's and kornia's 'reflect')."""
    n = np.arange(SSIM_TAPS) - SSIM_TAPS // 2
    k = np.exp(-(n**2) / (2.0 * SSIM_SIGMA**2))
    k /= k.sum()
    h, w = x.shape
    p = np.pad(x, SSIM_TAPS // 2, mode="reflect")
    cols = sum(k[i] * p[i : i + h] for i in range(SSIM_TAPS))
    return sum(k[i] * cols[:, i : i + w] for i in range(SSIM_TAPS))


def ssim_map(a: Any, b: Any) -> np.ndarray:
    """The SSIM map of two (H, W) images in [0, 1], float64: kornia.metrics.ssim's (window
    `SSIM_TAPS`, max_val 1, padding 'same'), without its torch import."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    mu_a, mu_b = _gaussian_blur(a), _gaussian_blur(b)
    var_a = _gaussian_blur(a * a) - mu_a**2
    var_b = _gaussian_blur(b * b) - mu_b**2
    cov = _gaussian_blur(a * b) - mu_a * mu_b
    num = (2.0 * mu_a * mu_b + SSIM_C1) * (2.0 * cov + SSIM_C2)
    return num / ((mu_a**2 + mu_b**2 + SSIM_C1) * (var_a + var_b + SSIM_C2) + SSIM_EPS)


@dataclass
class Panel:
    """One HDAO image as report.png shows it, area-averaged by `factor` (`panel_factor`; 1:
    the image itself): `ao`, `err` (|AO - reference| on the counted pixels that have a
    reference, NaN elsewhere) and `mse`, the mean squared error over those pixels of the full
    image."""

    ao: np.ndarray
    err: np.ndarray
    mse: float
    factor: int


class _Reference:
    """What every evaluation of one view shares: the reference at the counted pixels (float64,
    linear and sRGB-encoded), at the report panel's size, and the panel's block counts."""

    def __init__(self, t: Target, scored: bool):
        self.gt = np.asarray(t.ao, np.float32)
        self.counted = np.asarray(t.counted)
        self.factor = f = panel_factor(self.gt.shape)
        self.shown = self.counted & np.isfinite(self.gt)  # where an error map has a value
        self.shown_count = _block_count(self.shown, f)
        if scored:
            self.enc = srgb(self.gt[self.counted].astype(np.float64), np)
            self.small_gt = downsample(self.gt, f)
            # SSIM's pixels at the panel's size: those whose block is mostly counted
            self.small_counted = (self.counted if f == 1
                                  else downsample(self.counted, f) >= 0.5)

    def metrics(self, ao: np.ndarray, small_ao: np.ndarray) -> dict[str, float]:
        """`metrics` of the view's hard AO image `ao`, `small_ao` at the panel's size."""
        diff = (ao - self.gt)[self.counted]
        mse = float(np.mean(diff.astype(np.float64) ** 2))
        enc = srgb(np.asarray(ao, np.float64)[self.counted], np)
        ssim = ssim_map(small_ao, self.small_gt)[self.small_counted]
        return {
            "mse": mse,
            "mse_srgb": float(np.mean((enc - self.enc) ** 2)),
            "psnr": 10.0 * math.log10(1.0 / mse) if mse > 0 else math.inf,
            "ssim": float(ssim.mean()) if ssim.size else math.nan,
        }

    def panel(self, ao: np.ndarray, small_ao: np.ndarray) -> Panel:
        err = np.abs(ao - self.gt)
        shown = err[self.shown].astype(np.float64)
        mse = float(np.mean(shown**2)) if shown.size else math.nan
        small_err = (np.where(self.shown, err, np.float32(np.nan)) if self.factor == 1 else
                     _block_mean(err, self.factor, self.shown, self.shown_count))
        return Panel(small_ao, small_err, mse, self.factor)


def metrics(t: Target, ao: np.ndarray) -> dict[str, float]:
    """Hard-mode MSE (of AO and of its sRGB transfer) and PSNR over the counted pixels of the
    full image; SSIM (`ssim_map`) over the counted pixels at the report panel's size
    (`panel_shape`: the image itself up to `PANEL_SIDE`, else both images area-averaged, and
    the pixels whose block is mostly counted)."""
    ref = _Reference(t, scored=True)
    ao = np.asarray(ao, np.float32)
    return ref.metrics(ao, downsample(ao, ref.factor))


def evaluate_sets(
    targets: Sequence[Target], param_sets: Sequence[Mapping[str, float]], kernel_scale,
    quality: int, *, panels: bool = False, scored: bool = True,
) -> tuple[list[list[Any]], list[dict[str, float]]]:
    """Per parameter set, the hard AO images per view and the `metrics` averaged over views;
    view by view, so that each view's reference is prepared once and only one full image is
    held at a time where `panels` keeps each image as its report `Panel`. Without `scored` (a
    reference that lacks pixels) no metrics ({})."""
    images: list[list[Any]] = [[] for _ in param_sets]
    per: list[list[dict[str, float]]] = [[] for _ in param_sets]
    for t in targets:
        ref = _Reference(t, scored)
        for k, params in enumerate(param_sets):
            ao = np.asarray(view_ao(t, params, kernel_scale, quality), np.float32)
            small = downsample(ao, ref.factor) if scored or panels else None
            if scored:
                per[k].append(ref.metrics(ao, small))
            images[k].append(ref.panel(ao, small) if panels else ao)
    means = [{key: float(np.mean([m[key] for m in ms])) for key in ms[0]} if ms else {}
             for ms in per]
    return images, means


def evaluate(
    targets: Sequence[Target], params: Mapping[str, float], kernel_scale, quality: int, *,
    panels: bool = False, scored: bool = True,
) -> tuple[list[Any], dict[str, float]]:
    """Hard AO images per view and the metrics averaged over views: `evaluate_sets` of one
    parameter set."""
    images, means = evaluate_sets(targets, [params], kernel_scale, quality, panels=panels,
                                  scored=scored)
    return images[0], means[0]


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


def panel_sizes(targets: Sequence[Target]) -> str:
    """The area-averaged views' panel sizes, as report.png's title and the printed report say
    them ("480x270 of 1920x1080 in 4x4 blocks"); empty where every view is shown whole."""
    sizes = sorted({(tuple(t.shape), panel_factor(t.shape)) for t in targets
                    if panel_factor(t.shape) > 1})
    return ", ".join(f"{panel_shape(s)[1]}x{panel_shape(s)[0]} of {s[1]}x{s[0]} in {f}x{f} blocks"
                     for s, f in sizes)


#: report.png's layout, in inches: each of the five columns, the image in it (the error maps'
#: colour bars beside it), the space of a panel's title, and of each line of the figure's.
_COLUMN, _IMAGE, _BAR, _TITLE, _HEADING = 3.1, 2.55, 0.12, 0.4, 0.3


def save_report_png(
    path: str | os.PathLike[str],
    targets: Sequence[Target],
    default: Sequence[Panel],
    fitted: Sequence[Panel],
    names: Sequence[str],
    title: str = "",
) -> None:
    """Ground truth, HDAO default, HDAO fitted and both error maps (`Panel`s of `evaluate`):
    one row per view, large views area-averaged (`panel_factor`, said in the title)."""
    # A bare Figure on the Agg canvas: no pyplot, so the caller's backend (a notebook's inline
    # one, say) is left alone. Axes placed by hand: a layout engine would lay out every
    # panel's text once more before the figure is drawn.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sizes = panel_sizes(targets)
    note = (f"panels area-averaged to at most {PANEL_SIDE} px a side ({sizes}); SSIM at that "
            "size" if sizes else "")
    heading = [x for x in (title, note) if x]
    tall = _IMAGE * max(t.shape[0] / t.shape[1] for t in targets)
    row = tall + _TITLE
    width, height = 5 * _COLUMN + 0.2, len(targets) * row + _HEADING * (len(heading) + 0.5)
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    for i, t in enumerate(targets):
        d, f = default[i], fitted[i]
        vmax = float(np.nanmax([np.nanmax(d.err), np.nanmax(f.err), 1e-6]))
        panels = [
            (downsample(t.ao, d.factor), f"{names[i]}: ground truth", "gray", 1.0),
            (d.ao, "HDAO default", "gray", 1.0),
            (f.ao, "HDAO fitted", "gray", 1.0),
            (d.err, f"|error| default (MSE {d.mse:.4f})", "magma", vmax),
            (f.err, f"|error| fitted (MSE {f.mse:.4f})", "magma", vmax),
        ]
        bottom = (len(targets) - 1 - i) * row + 0.1
        for j, (img, label, cmap, vm) in enumerate(panels):
            left = 0.1 + j * _COLUMN
            ax = fig.add_axes((left / width, bottom / height, _IMAGE / width, tall / height))
            im = ax.imshow(img, cmap=cmap, vmin=0.0, vmax=vm, interpolation="nearest")
            ax.set_title(label, fontsize=9)
            ax.axis("off")
            if cmap == "magma":
                bar = fig.add_axes(((left + _IMAGE + 0.05) / width, bottom / height,
                                    _BAR / width, tall / height))
                fig.colorbar(im, cax=bar)
    if heading:
        fig.suptitle("\n".join(heading), y=1.0 - 0.1 / height, va="top")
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
