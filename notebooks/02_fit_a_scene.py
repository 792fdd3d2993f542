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
# # Fit HDAO to a scene's ray-traced AO
#
# HDAO's three constants (reject radius, accept radius, intensity) are tuned by hand in engines.
# Here they are fitted: Mitsuba 3 traces the scene's true ambient occlusion; a coarse hard-mode
# scan picks the kernel scale and a few starting points; optimistix's Levenberg-Marquardt
# minimises the squared difference between *soft* HDAO and that ground truth from every start at
# once (`jax.vmap`), lowering the soft test's temperature stage by stage until it is nearly the
# exact shader; a 1-D hard-mode search then polishes the radii. Every reported error is measured
# in hard mode, i.e. on what the shader would ship.
#
# `fit.app.fit_problems` is what the `hdao-fit` command runs; it writes `params.json`,
# `hdao_constants.hlsl`, `report.png` and `run.json`. (Its report switches matplotlib to the Agg
# backend, so this notebook displays its figures as saved PNGs rather than with `plt.show()`.)

# %% tags=["parameters"]
SCENE = "crevices"
VIEWS = 1  # views of the scene fitted together (one shared parameter set)
RESOLUTION = (64, 64)
SPP = 128  # ray-traced AO samples per pixel of the ground truth
QUALITY = 4
SEARCH_KERNEL_SCALE = True  # False: one kernel scale, from the projected AO radius
GRID = True  # also run the derivative-free grid baseline that engines use
LOSS = "linear"  # or "srgb": the error after the sRGB transfer of AO
CACHE = "out/cache/notebooks"  # relative to the repo root
OUT = "out/notebooks/02_fit_a_scene"

# %%
import json
import time

import matplotlib.pyplot as plt
import numpy as np
import torch

import hdao_diff
import hdao_diff.torch as hdt
from fit.app import fit_problems, scene_problem
from fit.notebook import notebook_setup
from fit.objective import param_names
from fit.report import evaluate
from fit.solve import kernel_scale_candidates

# the shared set-up: root, output folder, show(); this notebook renders through scene_problem
# below (every view of the scene, as hdao-fit does)
nb = notebook_setup(OUT)
out_dir = nb.out_dir

# %% [markdown]
# ## Ground truth
#
# `scene_problem` renders (or reuses from the cache) every view of the scene: camera Z for
# HDAO's input, and cosine-weighted ray-traced AO within the scene's AO radius as the target.
# Sky pixels are not counted.

# %%
problem = scene_problem(SCENE, resolution=RESOLUTION, spp=SPP, views=VIEWS,
                        cache=str(nb.path(CACHE)), progress=False)
for name, t, r in zip(problem.view_names, problem.targets, problem.radii_px, strict=True):
    print(f"{name}: {t.shape[1]}x{t.shape[0]}, {int(np.asarray(t.counted).sum())} counted pixels, "
          f"AO radius about {r:.1f} px")

# %% [markdown]
# ## Kernel scale
#
# The kernel scale is not differentiable (it rounds gather offsets to whole texels), so the fit
# searches it outside the solver: a coarse hard-mode scan runs at each candidate, and the best
# one is solved. The candidates make the outermost ring span the projected AO radius.

# %%
width = problem.targets[0].shape[1]
median_radius = float(np.median(problem.radii_px))
candidates = kernel_scale_candidates(median_radius, QUALITY, width)
kernel_scale = None if SEARCH_KERNEL_SCALE else kernel_scale_candidates(
    median_radius, QUALITY, width, factors=(1.0,))[0]
print("candidates:", candidates)
print("searched" if kernel_scale is None else f"fixed at {kernel_scale}")

# %% [markdown]
# ## Fit

# %%
t0 = time.perf_counter()
(fitted,) = fit_problems([problem], quality=QUALITY, kernel_scale=kernel_scale, grid=GRID,
                         loss=LOSS, out=str(out_dir), progress=False, echo=print)
fit_seconds = time.perf_counter() - t0
run = json.loads((out_dir / "run.json").read_text())
ks = tuple(fitted["kernel_scale"])
names = param_names(problem.targets)  # the three radii/intensity, plus the normals' two if used
default = {n: hdao_diff.DEFAULTS[n] for n in names}
params = {n: fitted[n] for n in names}
print(f"\nfit and report took {fit_seconds:.1f} s; files: "
      f"{sorted(p.name for p in out_dir.iterdir())}")

# %% [markdown]
# ## Default, fitted and ground truth side by side
#
# Both HDAO images use the fitted kernel scale, so the comparison isolates the three constants.
# The error maps share one colour scale per view.

# %%
img_d, m_d = evaluate(problem.targets, default, ks, QUALITY)
img_f, m_f = evaluate(problem.targets, params, ks, QUALITY)
rows = len(problem.targets)
fig, axes = plt.subplots(rows, 5, figsize=(16, 3.3 * rows), squeeze=False)
for i, t in enumerate(problem.targets):
    counted, gt = np.asarray(t.counted), np.asarray(t.ao)
    err_d = np.where(counted, np.abs(img_d[i] - gt), np.nan)
    err_f = np.where(counted, np.abs(img_f[i] - gt), np.nan)
    vmax = float(np.nanmax([np.nanmax(err_d), np.nanmax(err_f), 1e-6]))
    panels = [
        (img_d[i], "HDAO, sample defaults", "gray", 1.0),
        (img_f[i], "HDAO, fitted", "gray", 1.0),
        (gt, f"ray-traced AO ({SPP} spp)", "gray", 1.0),
        (err_d, f"|default - truth|, MSE {np.nanmean(err_d ** 2):.4f}", "magma", vmax),
        (err_f, f"|fitted - truth|, MSE {np.nanmean(err_f ** 2):.4f}", "magma", vmax),
    ]
    for ax, (img, title, cmap, vm) in zip(axes[i], panels, strict=True):
        im = ax.imshow(img, cmap=cmap, vmin=0, vmax=vm, interpolation="nearest")
        ax.set_title(f"{problem.view_names[i]}: {title}", fontsize=8)
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.046)
fig.suptitle(f"{SCENE}, quality {QUALITY}, kernel scale {ks[0]:g}")
fig.tight_layout()
nb.show(fig, "comparison.png")
print(f"hard MSE {m_d['mse']:.5f} -> {m_f['mse']:.5f}, SSIM {m_d['ssim']:.3f} -> "
      f"{m_f['ssim']:.3f}")
if GRID:  # the grid scored at the same kernel scale, with the same loss
    print(f"fitted / grid: {fitted['mse_fitted'] / fitted['mse_grid']:.4f} with "
          f"{fitted['evaluations']} evaluations against the grid's {fitted['evaluations_grid']}")
    assert fitted["mse_fitted"] <= 1.005 * fitted["mse_grid"], "the fit lost to the grid"
print("standard errors:", {n: fitted["stderr"][n] for n in names})
for n, u in fitted["undetermined"].items():
    print(f"{n} is not pinned by the data: any value {'>=' if u['side'] == 'above' else '<='} "
          f"{u['bound']:.3g} gives the same error")

# %% [markdown]
# ## The loss per temperature stage
#
# `run.json` keeps one record per stage of the continuation of the winning start: the
# temperature, the solver steps it took, its final soft loss (the objective it minimised, at
# that temperature) and the hard MSE of its radii (at their best intensity). The soft loss of a
# high temperature is a smoothed problem, so it is not comparable across stages; the hard MSE
# is. `searched` lists every kernel-scale candidate's best scan error (right panel) and every
# start's final hard error.

# %%
stages = run["stages"]
temps = [s["temperature"] for s in stages]
steps = np.cumsum([s["steps"] for s in stages])
fig, ax = plt.subplots(1, 2, figsize=(11, 3.6))
ax[0].plot([0, *steps], [fitted["mse_default"], *[s["hard_mse"] for s in stages]], "o-",
           label="hard MSE (what ships)")
ax[0].plot(steps, [s["loss"] for s in stages], "s--", label="soft loss at the stage's T")
for x, s in zip(steps, stages, strict=True):
    ax[0].annotate(f"T={s['temperature']:g}", (x, s["hard_mse"]), textcoords="offset points",
                   xytext=(0, 6), fontsize=7, ha="center")
ax[0].set_xlabel("cumulative solver steps (0: sample defaults)")
ax[0].set_ylabel("mean squared error")
ax[0].set_yscale("log")
ax[0].legend(fontsize=8)
ax[0].set_title("continuation stages")
searched = [c for c in run["searched"] if "kernel_scale" in c]
bars = ax[1].bar([f"{c['kernel_scale'][0]:g}" for c in searched],
                 [c["mse_scan_best"] if c["mse_scan_best"] is not None else np.nan
                  for c in searched])
for bar, c in zip(bars, searched, strict=True):
    if tuple(c["kernel_scale"]) == ks:
        ax[1].annotate("chosen", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                       textcoords="offset points", xytext=(0, 3), ha="center", fontsize=7)
ax[1].set_xlabel("kernel scale candidate")
ax[1].set_ylabel("best hard MSE of the scan (run.json `searched`)")
ax[1].set_title("kernel-scale search")
fig.tight_layout()
nb.show(fig, "stages.png")
for s in stages:
    print(f"T={s['temperature']:<5g} steps {s['steps']:>3}  soft loss {s['loss']:.5f}  "
          f"hard MSE {s['hard_mse']:.5f}  ({s['result']})")

# %% [markdown]
# ## Hand-off: the fitted constants in an engine or a training pipeline
#
# `hdao_constants.hlsl` is ready to paste into the sample's shader; `params.json` loads into the
# `nn.Module` (and the equinox module), which rescales the kernel scale to the input size.
# Loaded at the fitted resolution it reproduces the fit's own image.

# %%
print((out_dir / "hdao_constants.hlsl").read_text())
module = hdt.HDAO.from_params(out_dir / "params.json")
print(module)
t0_view = problem.targets[0]
extra = {}
if t0_view.normals is not None:
    extra["normals"] = torch.from_numpy(np.asarray(t0_view.normals))[None]
if t0_view.mask is not None:
    extra["mask"] = torch.from_numpy(np.asarray(t0_view.mask))[None, None]
with torch.no_grad():
    ao_module = module(torch.from_numpy(np.asarray(t0_view.z))[None, None], **extra)[0, 0].numpy()
differs = np.abs(ao_module - img_f[0]) > 1e-4
print(f"torch module vs the fit's JAX image: {differs.mean():.2%} of pixels differ by > 1e-4")
assert differs.mean() < 0.01
print(f"notebook ran in {nb.elapsed():.1f} s")
