"""The study's plot: fitted error against frame time, and the ground truth's noise and render
time against spp."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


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
