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
# # Quickstart: HDAO in PyTorch and in JAX
#
# HDAO (AMD's "High Definition Ambient Occlusion") darkens a pixel when pairs of depth samples
# mirrored through it both lie in front of it by more than `accept_radius` and less than
# `reject_radius`: the pixel sits in a *valley*. `hdao_diff` implements the shader exactly
# (hard mode) and with a soft, differentiable valley test (`temperature=...`).
#
# This notebook
#
# 1. renders a small depth buffer of the built-in `crevices` scene with Mitsuba 3,
# 2. runs HDAO on it with `hdao_diff.torch.hdao` and `hdao_diff.jax.hdao` and checks that they
#    agree,
# 3. shows which twin pairs were valleys, ring by ring,
# 4. shows the effect of each parameter as small multiples.
#
# Sizes are set in the next cell (the test suite replaces them with smaller ones).

# %% tags=["parameters"]
SCENE = "crevices"
VIEW = 0
RESOLUTION = (96, 96)  # (width, height) of the render
SPP = 64  # ray-traced AO samples per pixel (only the depth is used here, AO is for reference)
QUALITY = 4  # rings of the sample pattern, one of hdao_diff.QUALITIES
CACHE = "out/cache/notebooks"  # Mitsuba renders are cached here (relative to the repo root)
OUT = "out/notebooks/01_quickstart"  # figures are written here too

# %% [markdown]
# ## A depth buffer from Mitsuba
#
# `fit.notebook.notebook_setup` (the set-up every notebook here shares) renders the view with
# `fit.groundtruth.render_cached`: a G-buffer (camera-space Z, ray-traced AO and its variance, a
# validity mask), cached as EXR next to a JSON sidecar. Camera Z is `+inf` on sky pixels; HDAO
# gives them AO = 1. Reach Mitsuba through `fit` only: `fit` points Dr.Jit at a usable libLLVM
# before the first Mitsuba import, so do not `import mitsuba` ahead of it.

# %%
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import torch

import hdao_diff
import hdao_diff.jax as hdj
import hdao_diff.torch as hdt
from fit.notebook import notebook_setup
from hdao_diff import pattern

nb = notebook_setup(OUT, scene=SCENE, view=VIEW, resolution=RESOLUTION, spp=SPP,
                    quality=QUALITY, cache=CACHE)
scene, gb = nb.scene_view.scene, nb.scene_view.gbuffer
z_np = gb.z  # (H, W) float32, +inf on sky
H, W = z_np.shape
print(f"{scene.name} view {VIEW}: {W}x{H}, cached={gb.meta['cached']}, "
      f"Z in [{np.min(z_np):.2f}, {np.max(z_np[np.isfinite(z_np)]):.2f}], "
      f"sky pixels {int((~np.isfinite(z_np)).sum())}")

# %% [markdown]
# ## Kernel scale: the footprint in pixels
#
# The shader scales its ring offsets by `(W / 1024, H / 768)`, tuned for a 1024x768 target. At
# a few dozen pixels that rounds every offset to 0 (every sample would be the centre pixel), so
# at small sizes pass an explicit `kernel_scale`. Here it is the scale whose outermost ring spans
# the scene's AO radius projected to pixels, as the fitting app chooses it (the set-up computed
# it: `fit.solve.kernel_scale_candidates` of `fit.app.projected_radius_px`).

# %%
radius_px, KS = nb.scene_view.radius_px, nb.scene_view.kernel_scale
print(f"shader default kernel scale at {W}x{H}: {hdao_diff.default_kernel_scale(W, H)}")
print(f"AO radius {gb.meta['radius']} world units is about {radius_px:.1f} px: kernel scale {KS}")
rec = pattern.recipe(QUALITY, KS)
print(f"quality {QUALITY}: {rec.n_gathers} gathers, {4 * rec.n_gathers} twin pairs, "
      f"rounded gather offsets {rec.gathers}")

# %% [markdown]
# ## The same pass in PyTorch and in JAX
#
# `hdao_diff.torch.hdao` takes batched `(B, 1, H, W)` tensors (like kornia);
# `hdao_diff.jax.hdao` takes an unbatched `(H, W)` array (batch it with `jax.vmap`).
#
# Their defaults are the sample's GUI values (reject 0.070, accept 0.00312, intensity 2.14), in
# camera-Z units of the sample's own scene. This scene's Z spans metres, so with those radii
# almost no pair is a valley. As a scene-scaled starting point the rest of the notebook uses the
# ray-traced AO radius as reject radius (camera Z is in world units here); notebook 02 fits all
# three parameters instead.

# %%
defaults = {n: hdao_diff.DEFAULTS[n] for n in ("reject_radius", "accept_radius", "intensity")}
params = {**defaults, "reject_radius": float(gb.meta["radius"])}
print("sample defaults:", defaults)
print("used here:      ", params)
z_t = torch.from_numpy(z_np)[None, None]  # (1, 1, H, W)
ao_default = hdt.hdao(z_t, **defaults, quality=QUALITY, kernel_scale=KS)[0, 0].numpy()
ao_torch = hdt.hdao(z_t, **params, quality=QUALITY, kernel_scale=KS)[0, 0].numpy()
ao_jax = np.asarray(hdj.hdao(jnp.asarray(z_np), **params, quality=QUALITY, kernel_scale=KS))

soft_torch = hdt.hdao(z_t, **params, quality=QUALITY, kernel_scale=KS, temperature=0.1)
soft_jax = hdj.hdao(jnp.asarray(z_np), **params, quality=QUALITY, kernel_scale=KS,
                    temperature=0.1)
hard_diff = float(np.max(np.abs(ao_torch - ao_jax)))
soft_diff = float(np.max(np.abs(soft_torch[0, 0].numpy() - np.asarray(soft_jax))))
print(f"max |torch - jax|: hard {hard_diff:.3g}, soft (T=0.1) {soft_diff:.3g}")
assert hard_diff <= 1e-6 and soft_diff <= 1e-5, "torch and JAX disagree"
assert np.all(ao_torch[~np.isfinite(z_np)] == 1.0), "sky must get AO = 1"

# %%
fig, axes = plt.subplots(1, 5, figsize=(16, 3.4))
finite = np.isfinite(z_np)
panels = [
    (np.where(finite, z_np, np.nan), "camera Z (sky blank)", "viridis", None),
    (ao_default, "HDAO, sample defaults (torch)", "gray", (0, 1)),
    (ao_torch, f"HDAO, reject {params['reject_radius']:g} (torch)", "gray", (0, 1)),
    (np.asarray(soft_jax), "HDAO, soft T=0.1 (JAX)", "gray", (0, 1)),
    (gb.ao, f"ray-traced AO ({SPP} spp)", "gray", (0, 1)),
]
for ax, (img, title, cmap, lim) in zip(axes, panels, strict=True):
    im = ax.imshow(img, cmap=cmap, vmin=None if lim is None else lim[0],
                   vmax=None if lim is None else lim[1], interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
fig.suptitle("HDAO before any fitting, next to the ray-traced AO it should approach")
fig.tight_layout()
nb.show(fig, "ao.png")

# %% [markdown]
# ## The valleys it found
#
# Without normals, `occlusion = intensity * S / (2 * total_weight)`, where `S` is the summed lane
# weight of the twin pairs that are valleys and `total_weight` the quality's total
# (`pattern.TOTAL_WEIGHTS`). With `intensity = 2`, `occlusion = S / total_weight` can never
# exceed 1, so nothing is clamped and `1 - AO` is exactly the weighted share of pairs that are
# valleys. Running the public op at each quality level and differencing `S` gives each ring's
# own valleys: ring q's share is `S_q - S_{q-1}` over ring q's weight.

# %%
def valley_sum(quality):
    """S: the summed weight of the valley pairs of rings 1..quality (intensity 2: no clamp)."""
    ao = hdj.hdao(jnp.asarray(z_np), params["reject_radius"], params["accept_radius"], 2.0,
                  quality=quality, kernel_scale=KS)
    return (1.0 - np.asarray(ao, np.float64)) * pattern.TOTAL_WEIGHTS[quality - 1]


sums = [np.zeros_like(z_np, np.float64)] + [valley_sum(q) for q in range(1, QUALITY + 1)]
totals = (0.0, *pattern.TOTAL_WEIGHTS)
fig, axes = plt.subplots(1, QUALITY + 1, figsize=(3.2 * (QUALITY + 1), 3.2))
share = sums[QUALITY] / totals[QUALITY]
im = axes[0].imshow(share, cmap="magma", vmin=0, vmax=max(float(share.max()), 1e-6),
                    interpolation="nearest")
axes[0].set_title(f"weighted valley share, rings 1..{QUALITY}", fontsize=9)
fig.colorbar(im, ax=axes[0], fraction=0.046)
for q in range(1, QUALITY + 1):
    ring = (sums[q] - sums[q - 1]) / (totals[q] - totals[q - 1])
    im = axes[q].imshow(ring, cmap="magma", vmin=0, vmax=1, interpolation="nearest")
    axes[q].set_title(f"ring {q} alone ({len(pattern.RINGS[q - 1])} gathers)", fontsize=9)
    fig.colorbar(im, ax=axes[q], fraction=0.046)
for ax in axes:
    ax.axis("off")
fig.tight_layout()
nb.show(fig, "valleys.png")
ring_shares = [float(((sums[q] - sums[q - 1]) / (totals[q] - totals[q - 1]))[finite].mean())
               for q in range(1, QUALITY + 1)]
print("mean weighted valley share per ring (valid pixels):",
      ", ".join(f"ring {q}: {s:.3f}" for q, s in enumerate(ring_shares, 1)))
assert all(-1e-5 <= s <= 1 + 1e-5 for s in ring_shares)

# %% [markdown]
# ## The effect of each parameter
#
# One row per parameter, the others as above. `reject_radius` cuts off samples far in
# front (halos around silhouettes), `accept_radius` ignores near-coplanar samples, `intensity`
# scales the occlusion before the clamp, `quality` adds rings and `kernel_scale` spreads them.
# The radii are in camera-Z units of the scene.

# %%
sweeps = {
    "reject_radius": [params["reject_radius"] * f for f in (0.14, 0.5, 1.0, 2.0)],
    "accept_radius": [0.0, 0.00312, 0.03, 0.1],
    "intensity": [0.5, 1.0, 2.14, 5.0],
    "quality": list(hdao_diff.QUALITIES),
    "kernel_scale": [KS[0] * f for f in (0.5, 1.0, 1.5, 2.0)],
}


def run(**change):
    kw = {**params, "quality": QUALITY, "kernel_scale": KS, **change}
    if not isinstance(kw["kernel_scale"], tuple):
        kw["kernel_scale"] = (kw["kernel_scale"], kw["kernel_scale"])
    return hdt.hdao(z_t, **kw)[0, 0].numpy()


ncol = max(len(v) for v in sweeps.values())
fig, axes = plt.subplots(len(sweeps), ncol, figsize=(2.6 * ncol, 2.7 * len(sweeps)))
mean_ao = {}
for i, (name, values) in enumerate(sweeps.items()):
    mean_ao[name] = []
    for j, v in enumerate(values):
        img = run(**{name: v})
        mean_ao[name].append(float(img[finite].mean()))
        axes[i, j].imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        label = f"{v:.3g}" if isinstance(v, float) else str(v)
        axes[i, j].set_title(f"{name} = {label}\nmean AO {mean_ao[name][-1]:.3f}", fontsize=8)
        axes[i, j].axis("off")
fig.tight_layout()
nb.show(fig, "parameters.png")

# %% [markdown]
# The mean AO over valid pixels moves the way the text above says: more intensity and a larger
# reject radius darken, a larger accept radius lightens. With `accept_radius = 0` the flat floor
# speckles: its tessellation and depth rounding put samples a hair in front of the centre, which
# is what the accept radius exists to ignore. The first reject radius is the sample's 0.07.

# %%
for name, values in mean_ao.items():
    print(f"{name:>14}: " + "  ".join(f"{m:.3f}" for m in values))
assert all(np.diff(mean_ao["intensity"]) <= 1e-6), "more intensity must not brighten"
assert all(np.diff(mean_ao["reject_radius"]) <= 1e-6), "a larger reject radius must not brighten"
assert all(np.diff(mean_ao["accept_radius"]) >= -1e-6), "a larger accept radius must not darken"
print(f"notebook ran in {nb.elapsed():.1f} s")
