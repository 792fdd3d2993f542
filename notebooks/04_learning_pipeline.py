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
# # HDAO as a layer: learning its parameters by gradient descent
#
# `hdao_diff.torch.HDAO` is an `nn.Module` and `hdao_diff.jax.HDAO` an equinox module. With a
# `temperature` they run the soft valley test, which is differentiable in the radii, so the
# parameters can be trained like any other layer's: here against a ray-traced AO target, with
# `torch.optim.Adam` in PyTorch and `optax.adam` in JAX, from the same start and with the same
# learning rate.
#
# The learnable parameters (by default reject radius, accept radius and intensity) are stored
# unconstrained (`exp`, `tanh` and a coupled `accept + exp(u)` for the reject radius), so no
# optimiser step can make them invalid; read the current values with `module.values()`.

# %% tags=["parameters"]
SCENE = "crevices"
VIEW = 0
RESOLUTION = (64, 64)
SPP = 64
QUALITY = 4
TEMPERATURE = 0.25  # soft mode, dimensionless: relative to each radius
STEPS = 120
LEARNING_RATE = 0.1  # Adam, on the unconstrained parameters
CACHE = "out/cache/notebooks"  # relative to the repo root
OUT = "out/notebooks/04_learning_pipeline"

# %% [markdown]
# ## Data: camera Z in, ray-traced AO as the target
#
# `fit.notebook.notebook_setup` renders the view (or loads it from the cache). The kernel scale
# is a fixed option, not a parameter (it picks whole texels): the one whose outermost ring spans
# the scene's projected AO radius.

# %%
import time

import equinox as eqx
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import optax
import torch

import hdao_diff.jax as hdj
import hdao_diff.torch as hdt
from fit.notebook import notebook_setup

nb = notebook_setup(OUT, scene=SCENE, view=VIEW, resolution=RESOLUTION, spp=SPP,
                    quality=QUALITY, cache=CACHE)
scene, gb, target = nb.scene_view.scene, nb.scene_view.gbuffer, nb.scene_view.target
KS = nb.scene_view.kernel_scale
H, W = gb.z.shape
counted = np.asarray(target.counted)  # valid (not sky) pixels
print(f"{scene.name} view {VIEW}: {W}x{H}, {int(counted.sum())} counted pixels, kernel scale {KS}")

# %% [markdown]
# ## PyTorch: `nn.Module` + `torch.optim.Adam`
#
# A plain training loop. The loss is the mean squared error over the counted pixels; the module
# runs in soft mode at `TEMPERATURE`. Afterwards the learned values are scored in hard mode
# (the exact shader, `temperature=None`), which is what an engine would ship.

# %%
z_t = torch.from_numpy(gb.z)[None, None]
gt_t = torch.from_numpy(gb.ao)[None, None]
counted_t = torch.from_numpy(counted)[None, None]

model = hdt.HDAO(quality=QUALITY, kernel_scale=KS, temperature=TEMPERATURE)
print(model)
print("trainable:", [name for name, _ in model.named_parameters()])
optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)


def detached(values):
    return {k: float(v.detach()) for k, v in values.items()}


torch_loss, torch_values = [], [detached(model.values())]
t0 = time.perf_counter()
for _ in range(STEPS):
    optimizer.zero_grad()
    ao = model(z_t)
    loss = ((ao - gt_t)[counted_t] ** 2).mean()
    loss.backward()
    optimizer.step()
    torch_loss.append(float(loss.detach()))
    torch_values.append(detached(model.values()))
torch_seconds = time.perf_counter() - t0
print(f"{STEPS} steps in {torch_seconds:.1f} s; soft loss {torch_loss[0]:.5f} -> "
      f"{torch_loss[-1]:.5f}")


def hard_mse_torch(values):
    ao = hdt.hdao(z_t, **values, quality=QUALITY, kernel_scale=KS)  # temperature None: exact
    return float(((ao - gt_t)[counted_t] ** 2).mean())


torch_hard = (hard_mse_torch(torch_values[0]), hard_mse_torch(torch_values[-1]))
print(f"hard-mode MSE: start {torch_hard[0]:.5f} -> learned {torch_hard[1]:.5f}")
# at the size KS was chosen at
model.save_params(nb.out_dir / "learned_params.json", resolution=(W, H))

# %% [markdown]
# ## JAX: equinox module + optax
#
# The equinox module's only array leaves are its unconstrained parameters (`module.u`), so
# `eqx.filter_value_and_grad` differentiates exactly them and `eqx.apply_updates` writes the
# optax update back. The step is `eqx.filter_jit`-compiled once and reused.

# %%
z_j, gt_j, counted_j = jnp.asarray(gb.z), jnp.asarray(gb.ao), jnp.asarray(counted)
jmodel = hdj.HDAO(quality=QUALITY, kernel_scale=KS, temperature=TEMPERATURE)
optim = optax.adam(LEARNING_RATE)
opt_state = optim.init(eqx.filter(jmodel, eqx.is_array))


def loss_fn(m):
    err = jnp.where(counted_j, m(z_j) - gt_j, 0.0)
    return jnp.sum(err * err) / jnp.sum(counted_j)


@eqx.filter_jit
def train_step(m, state):
    loss, grads = eqx.filter_value_and_grad(loss_fn)(m)
    updates, state = optim.update(grads, state, eqx.filter(m, eqx.is_array))
    return eqx.apply_updates(m, updates), state, loss


jax_loss, jax_values = [], [{k: float(v) for k, v in jmodel.values().items()}]
t0 = time.perf_counter()
for _ in range(STEPS):
    jmodel, opt_state, loss = train_step(jmodel, opt_state)
    jax_loss.append(float(loss))
    jax_values.append({k: float(v) for k, v in jmodel.values().items()})
jax_seconds = time.perf_counter() - t0
print(f"{STEPS} steps in {jax_seconds:.1f} s (first step compiles); soft loss "
      f"{jax_loss[0]:.5f} -> {jax_loss[-1]:.5f}")

# %% [markdown]
# ## Loss curves and learned values
#
# Same start, same optimiser, same loss: the two frameworks follow the same trajectory up to
# float32 rounding.

# %%
learned = ("reject_radius", "accept_radius", "intensity")
fig, axes = plt.subplots(1, 1 + len(learned), figsize=(4 * (1 + len(learned)), 3.4))
axes[0].plot(range(1, STEPS + 1), torch_loss, label="torch + Adam")
axes[0].plot(range(1, STEPS + 1), jax_loss, "--", label="JAX + optax.adam")
axes[0].set_yscale("log")
axes[0].set_xlabel("step")
axes[0].set_ylabel(f"soft MSE (T = {TEMPERATURE:g})")
axes[0].legend(fontsize=8)
axes[0].set_title("training loss")
for ax, name in zip(axes[1:], learned, strict=True):
    ax.plot([v[name] for v in torch_values], label="torch")
    ax.plot([v[name] for v in jax_values], "--", label="JAX")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title(name)
    ax.legend(fontsize=8)
fig.tight_layout()
nb.show(fig, "training.png")

print(f"{'':>14}  {'start':>9}  {'torch':>9}  {'JAX':>9}")
for name in learned:
    print(f"{name:>14}  {torch_values[0][name]:9.5g}  {torch_values[-1][name]:9.5g}  "
          f"{jax_values[-1][name]:9.5g}")
assert torch_loss[-1] < torch_loss[0] and jax_loss[-1] < jax_loss[0], "the loss must decrease"
assert torch_hard[1] < torch_hard[0], "the learned values must beat the start in hard mode"
for name in learned:
    np.testing.assert_allclose(jax_values[-1][name], torch_values[-1][name], rtol=1e-2,
                               err_msg=f"torch and JAX learned different {name}")

# %% [markdown]
# ## Before and after, in hard mode
#
# The learned parameters were saved with `model.save_params(...)`; loading that file into the
# *equinox* module (`hdao_diff.jax.HDAO.from_params`) and running it exactly (hard mode) gives
# the image an engine would show.

# %%
jax_hard = hdj.HDAO.from_params(nb.out_dir / "learned_params.json")  # temperature None: exact
start = np.asarray(hdj.HDAO(quality=QUALITY, kernel_scale=KS)(z_j))
after = np.asarray(jax_hard(z_j))
fig, axes = plt.subplots(1, 3, figsize=(10, 3.4))
for ax, img, title in zip(axes, (start, after, gb.ao), (
        f"start (sample defaults), MSE {torch_hard[0]:.4f}",
        f"learned, MSE {np.mean((after - gb.ao)[counted] ** 2):.4f}",
        f"ray-traced AO ({SPP} spp)"), strict=True):
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.axis("off")
fig.tight_layout()
nb.show(fig, "before_after.png")
np.testing.assert_allclose(np.mean((after - gb.ao)[counted] ** 2), torch_hard[1], rtol=1e-3)
print(f"notebook ran in {nb.elapsed():.1f} s")
