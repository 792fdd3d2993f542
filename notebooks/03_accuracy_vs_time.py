# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Accuracy against time: which quality level to pick
#
# HDAO's quality level is its number of sample rings (one of `hdao_diff.QUALITIES`; each ring adds
# more twin pairs per pixel). More rings cost more texture reads; whether they buy accuracy depends
# on the scene. The study `python -m benchmarks.study` (`make study`) measures both sides: each
# scene is fitted against ray-traced AO at every quality level (as `hdao-fit` does), the fitted
# error is scored in hard mode, and the JAX forward pass of a full frame is timed. It writes
# `docs/accuracy_vs_time.json`; this notebook loads it and reads the trade-off off the numbers.
#
# If that file is missing (a fresh checkout before `make study`), the notebook runs the study's
# seconds-scale `--tiny` configuration instead. Its numbers come from 32x32 images and a tiny
# frame, so they illustrate the method, not the answer.
#
# Nothing below is a hard-coded claim: every sentence is printed from the loaded numbers.

# %% tags=["parameters"]
STUDY_JSON = "docs/accuracy_vs_time.json"  # relative to the repo root
FALLBACK_OUT = "out/notebooks/03_accuracy_vs_time/study"  # where a --tiny study is written
CACHE = "out/cache"  # ground-truth cache of a --tiny study (it uses study-* folders in it)
OUT = "out/notebooks/03_accuracy_vs_time"

# %%
import json
import subprocess
import sys

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

from fit.notebook import notebook_setup

nb = notebook_setup(OUT)  # the shared set-up (root, output folder, show); nothing to render
ROOT = nb.root


# %%
path = ROOT / STUDY_JSON
if path.is_file():
    source = f"`{STUDY_JSON}`"
else:
    fallback = ROOT / FALLBACK_OUT
    print(f"{path} is missing: running the study's --tiny configuration into {fallback}")
    subprocess.run([sys.executable, "-m", "benchmarks.study", "--tiny", "--no-progress",
                    "--out", str(fallback), "--cache", str(ROOT / CACHE)], cwd=ROOT, check=True)
    path = fallback / "accuracy_vs_time.json"
    source = "a `--tiny` study run just now (illustrative sizes only)"
data = json.loads(path.read_text())
cfg, timing, summary = data["config"], data["timing"], data["summary"]
fits, gt = data["fits"], data["groundtruth"]
fw, fh = timing["resolution"]
display(Markdown(
    f"Loaded {source}: schema {data['schema']}, {len(fits)} fits over "
    f"{len({f['label'] for f in fits})} scene variant(s) ({', '.join(cfg['scenes'])}) at "
    f"{cfg['resolution'][0]}x{cfg['resolution'][1]} with {cfg['spp']}-spp ground truth; "
    f"quality levels {cfg['qualities']}. Frame times: {timing['backend']}, {fw}x{fh}, median of "
    f"{timing['repeats']} runs, on {data['machine']['cpu_count']} CPU(s) "
    f"({data['machine']['platform']})."
))

# %% [markdown]
# ## Error against frame time
#
# One line per fitted scene variant (scenes that declare normals are fitted with and without
# the normals path), one point per quality level: the fitted hard-mode MSE against the
# hard-mode frame time of that variant's effects. Hollow markers are the sample's default
# constants at the same kernel scale, to put the gain of more rings next to the gain of fitting.
# The dotted line of each colour is that variant's ground-truth noise: the mean per-pixel
# variance of the ray-traced AO, which every MSE against it contains.

# %%
labels = sorted({f["label"] for f in fits})
colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
fig, axes = plt.subplots(1, 2, figsize=(13, 4.4))
ax = axes[0]
for k, label in enumerate(labels):
    rows = sorted((f for f in fits if f["label"] == label), key=lambda f: f["quality"])
    c = colours[k % len(colours)]
    x = [f["hard_ms"] for f in rows]
    ax.plot(x, [f["mse_fitted"] for f in rows], "o-", color=c, label=f"{label} fitted")
    ax.plot(x, [f["mse_default"] for f in rows], "o", mfc="none", color=c)
    ax.axhline(np.mean([f["gt_mean_var"] for f in rows]), color=c, ls=":", lw=1)
    for f in rows:
        ax.annotate(f"q{f['quality']}", (f["hard_ms"], f["mse_fitted"]),
                    textcoords="offset points", xytext=(4, 4), fontsize=7, color=c)
ax.set_xscale("log")
ax.set_yscale("log")
ax.set_xlabel(f"hard-mode frame time, ms per {fw}x{fh} frame")
ax.set_ylabel("hard-mode MSE against ray-traced AO")
ax.set_title("fitted (filled) and sample defaults (hollow)")
ax.legend(fontsize=7)

ax = axes[1]
effects = sorted({t["effect"] for t in timing["entries"]})
for k, eff in enumerate(effects):
    rows = sorted((t for t in timing["entries"] if t["effect"] == eff), key=lambda t: t["quality"])
    c = colours[k % len(colours)]
    qs = [t["quality"] for t in rows]
    ax.plot(qs, [t["hard_ms"] for t in rows], "o-", color=c, label=f"{eff}: hard")
    ax.plot(qs, [t["soft_ms"] for t in rows], "s--", color=c,
            label=f"{eff}: soft T={timing['temperature']:g}")
ax.set_xticks(cfg["qualities"])
ax.set_xlabel("quality level (rings)")
ax.set_ylabel(f"ms per {fw}x{fh} frame")
ax.set_yscale("log")
ax.set_title("forward time per effect combination")
ax.legend(fontsize=7)
fig.tight_layout()
nb.show(fig, "tradeoff.png")

# %% [markdown]
# ## Which quality level for which budget
#
# Averaged over the fitted variants, per quality level (from the study's `summary`). A level
# belongs on the menu only if it is more accurate than every cheaper one (the Pareto front);
# within a budget, take the most accurate level on the front that fits in it.

# %%
per = sorted(summary["per_quality"], key=lambda p: p["hard_ms_mean"])
noise = {q: float(np.mean([f["gt_mean_var"] for f in fits if f["quality"] == q]))
         for q in cfg["qualities"]}
print(f"{'quality':>7}  {'hard ms':>9}  {'soft ms':>9}  {'MSE fitted':>10}  "
      f"{'MSE - GT var':>12}  {'MSE default':>11}  {'SSIM':>6}")
for p in sorted(per, key=lambda p: p["quality"]):
    q = p["quality"]
    print(f"{q:>7}  {p['hard_ms_mean']:9.4g}  {p['soft_ms_mean']:9.4g}  "
          f"{p['mse_fitted_mean']:10.4g}  {p['mse_fitted_mean'] - noise[q]:12.4g}  "
          f"{p['mse_default_mean']:11.4g}  {p['ssim_fitted_mean']:6.3f}")

def spread_note(qa, qb):
    """A note when the two levels' hard-mode timing runs overlap for some effect combination:
    there, their time difference is within this machine's run-to-run spread."""
    runs = {(t["effect"], t["quality"]): t["hard_runs_ms"] for t in timing["entries"]}
    both = [e for e in effects if (e, qa) in runs and (e, qb) in runs]
    k = sum(min(runs[(e, qa)]) <= max(runs[(e, qb)]) and min(runs[(e, qb)]) <= max(runs[(e, qa)])
            for e in both)
    return (f" (their timing runs overlap for {k} of {len(both)} effect combinations, "
            f"so part of that time difference is noise)") if k else ""


front = []
for p in per:
    if not front or p["mse_fitted_mean"] < front[-1]["mse_fitted_mean"]:
        front.append(p)
lines = []
for i, p in enumerate(front):
    nxt = front[i + 1] if i + 1 < len(front) else None
    span = (f"from {p['hard_ms_mean']:.3g} ms up to {nxt['hard_ms_mean']:.3g} ms" if nxt
            else f"{p['hard_ms_mean']:.3g} ms or more")
    line = (f"- **{span}** per {fw}x{fh} frame: quality {p['quality']} (mean fitted MSE "
            f"{p['mse_fitted_mean']:.4g}, SSIM {p['ssim_fitted_mean']:.3f})")
    if nxt:
        gain = p["mse_fitted_mean"] - nxt["mse_fitted_mean"]
        extra = nxt["hard_ms_mean"] - p["hard_ms_mean"]
        line += (f"; the step to quality {nxt['quality']} costs {extra:.3g} ms more and lowers "
                 f"the MSE by {gain:.3g} ({100 * gain / p['mse_fitted_mean']:.0f}%)")
        line += spread_note(p["quality"], nxt["quality"])
    lines.append(line)
for p in per:
    if p not in front:
        better = [f for f in front if f["hard_ms_mean"] <= p["hard_ms_mean"]][-1]
        lines.append(f"- quality {p['quality']} is not worth its time here: quality "
                     f"{better['quality']} is cheaper ({better['hard_ms_mean']:.3g} ms vs "
                     f"{p['hard_ms_mean']:.3g} ms) and at least as accurate"
                     + spread_note(p["quality"], better["quality"]))
fit_gain = np.mean([p["mse_default_mean"] / p["mse_fitted_mean"] for p in per])
q_lo, q_hi = min(per, key=lambda p: p["quality"]), max(per, key=lambda p: p["quality"])
quality_gain = q_lo["mse_fitted_mean"] / q_hi["mse_fitted_mean"]
lines.append(
    f"\nFitting the constants lowers the MSE {fit_gain:.2f}x on average over the sample's "
    f"defaults; going from quality {q_lo['quality']} to {q_hi['quality']} (fitted at both) "
    f"changes it {quality_gain:.2f}x. Of each fitted MSE, about "
    f"{np.mean(list(noise.values())):.3g} is the ground truth's own Monte-Carlo variance, which no "
    f"HDAO setting can remove.\n\nThe study's own summary: {summary['sentence']}"
)
display(Markdown("\n".join(lines)))
assert front and all(p["quality"] in cfg["qualities"] for p in front)

# %% [markdown]
# ## How good is the ground truth?
#
# The fitted errors are only meaningful above the ray-traced AO's own noise. The study renders
# one view at several spp and compares each to a 4x-spp reference with another seed: the RMS
# difference should follow the estimators' combined standard error, and the render time grows
# with the rays traced.

# %%
entries = gt["entries"]
spp = [e["spp"] for e in entries]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
axes[0].plot(spp, [e["rms_vs_reference"] for e in entries], "o-", label="RMS vs reference")
axes[0].plot(spp, [e["rms_expected"] for e in entries], "s--", label="expected (standard errors)")
axes[0].plot(spp, [e["sqrt_mean_var"] for e in entries], "^:", label="sqrt(mean AO.var)")
axes[0].set_xscale("log")
axes[0].set_yscale("log")
axes[0].set_xlabel("spp")
axes[0].set_ylabel("AO error")
axes[0].set_title(f"{gt['scene']} at {gt['resolution'][0]}x{gt['resolution'][1]}, reference "
                  f"{gt['reference']['spp']} spp")
axes[0].legend(fontsize=8)
axes[1].plot(spp, [e["render_seconds"] for e in entries], "o-")
axes[1].set_xscale("log")
axes[1].set_yscale("log")
axes[1].set_xlabel("spp")
axes[1].set_ylabel("Mitsuba render seconds")
axes[1].set_title("ground-truth cost")
fig.tight_layout()
nb.show(fig, "groundtruth.png")
halving = [
    (a["spp"], b["spp"], a["rms_vs_reference"] / b["rms_vs_reference"])
    for a, b in zip(entries, entries[1:], strict=False)
]
for a, b, r in halving:
    print(f"{a} -> {b} spp ({b / a:g}x the rays): RMS error {r:.2f}x lower "
          f"(1/sqrt(spp) predicts {np.sqrt(b / a):.2f}x)")
print(f"notebook ran in {nb.elapsed():.1f} s")
