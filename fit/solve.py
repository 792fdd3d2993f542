"""Solvers: optimistix with temperature continuation, the kernel-scale search, a grid baseline."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from tqdm.auto import tqdm

from hdao_diff import DEFAULTS, ParameterError, to_unconstrained

from .objective import Target, hard_mse, param_names, residuals, unpack, view_ao

SOLVERS = ("lm", "gn", "dogleg", "bfgs")
#: Temperatures of the continuation, relative to each radius (see hdao_diff soft mode).
TEMPERATURES = (1.0, 0.5, 0.25, 0.1, 0.05)
#: Extent in texels of the outermost ring at kernel scale 1, per quality (ring offsets 1,3,5,7).
RING_EXTENT = {1: 1.5, 2: 3.5, 3: 5.5, 4: 7.5}
#: Multipliers of the projected-radius scale that the outer search tries (each is a compile).
SCALE_FACTORS = (0.6, 1.0, 1.6)
#: Fixed log10 ranges of the grid baseline; accept_angle is searched as log10(1 - angle).
GRID_RANGES = {
    "reject_radius": (-3.0, 1.0),
    "accept_radius": (-5.0, -0.5),
    "intensity": (-1.0, 1.5),
    "normal_scale": (-3.0, 0.5),
    "accept_angle": (-3.0, -0.3),
}


def make_solver(name: str, rtol: float = 1e-4, atol: float = 1e-6):
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gn":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    if name == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    raise ParameterError(f"solver: expected one of {', '.join(SOLVERS)}, got {name!r}")


def kernel_scale_candidates(
    radius_px: float | None, quality: int, width: int, factors: Sequence[float] = SCALE_FACTORS
) -> list[tuple[float, float]]:
    """Isotropic scales whose outermost ring spans about the AO radius in pixels.

    Without a projected radius (own buffers), a geometric spread around the shader's W/1024
    footprint at 4x-16x that size, since fitting resolutions are far below the sample's.
    """
    if radius_px is None or not math.isfinite(radius_px) or radius_px <= 0:
        base = [width / 1024 * m for m in (4.0, 8.0, 16.0)]
    else:
        s0 = radius_px / RING_EXTENT[quality]
        base = [s0 * f for f in factors]
    return [(round(s, 4), round(s, 4)) for s in base]


@dataclass
class Stage:
    temperature: float
    steps: int
    loss: float
    hard_mse: float
    result: str


@dataclass
class FitResult:
    """One solve at one kernel scale (or the best of the search)."""

    params: dict[str, float]
    kernel_scale: tuple[float, float]
    quality: int
    solver: str
    mse_default: float
    mse_fitted: float
    mse_views: list[float]
    steps: int
    evaluations: int
    seconds: float
    solver_result: str
    ok: bool
    stages: list[Stage] = field(default_factory=list)
    searched: list[dict[str, Any]] = field(default_factory=list)


def _result_name(result: Any) -> str:
    """The optimistix result code's name (e.g. successful, nonlinear_max_steps_reached)."""
    for name in optx.RESULTS._name_to_item:
        if bool(result == getattr(optx.RESULTS, name)):
            return name
    return "unknown"


def start_params(names: Sequence[str], start: Mapping[str, float] | None = None) -> dict:
    p = {n: float((start or {}).get(n, DEFAULTS[n])) for n in names}
    return p


def fit_at_scale(
    targets: Sequence[Target],
    kernel_scale: tuple[float, float],
    *,
    quality: int = 4,
    solver: str = "lm",
    temperatures: Sequence[float] = TEMPERATURES,
    max_steps: int = 40,
    start: Mapping[str, float] | None = None,
    progress: bool | None = None,
) -> FitResult:
    """Temperature continuation at one kernel scale: each stage warm-starts from the last.

    The reported error is always hard mode (the exact shader). The final parameters are those
    of the stage with the lowest hard MSE, so a solver that wanders off (Gauss-Newton from a
    poor start can report success while diverging) never ships something worse than its input.
    """
    names = param_names(targets)
    k = len(names)
    p0 = start_params(names, start)
    u0 = to_unconstrained(p0)
    y0 = jnp.asarray([u0[n] for n in names], jnp.float32)
    slv = make_solver(solver)

    def fn(y, temperature):
        r = residuals(y, targets, names, kernel_scale, quality, temperature)
        return jnp.sum(r * r) if solver == "bfgs" else r

    @eqx.filter_jit
    def solve(y, temperature):
        run = optx.minimise if solver == "bfgs" else optx.least_squares
        sol = run(fn, slv, y, args=temperature, max_steps=max_steps, throw=False)
        r = fn(sol.value, temperature)
        loss = r if solver == "bfgs" else jnp.sum(r * r)
        return sol.value, sol.result, sol.stats["num_steps"], loss

    t0 = time.perf_counter()
    mse_default = float(np.mean(hard_mse(targets, p0, kernel_scale, quality)))
    best = (mse_default, y0, -1)
    stages: list[Stage] = []
    steps = 0
    y = y0
    last_result = "successful"
    bar = tqdm(temperatures, desc=f"fit scale {kernel_scale[0]:g}", disable=progress is False,
               leave=False)
    for i, temp in enumerate(bar):
        y_new, result, n, loss = solve(y, jnp.float32(temp))
        n = int(n)
        steps += n
        last_result = _result_name(result)
        finite = bool(jnp.all(jnp.isfinite(y_new))) and bool(jnp.isfinite(loss))
        if not finite:
            stages.append(Stage(temp, n, float("nan"), float("nan"), "non_finite"))
            last_result = "non_finite"
            break
        y = y_new
        p = {n_: float(v) for n_, v in unpack(y, names).items()}
        mse = float(np.mean(hard_mse(targets, p, kernel_scale, quality)))
        stages.append(Stage(temp, n, float(loss), mse, last_result))
        bar.set_postfix(T=temp, hard_mse=f"{mse:.5f}")
        if mse < best[0]:
            best = (mse, y, i)
    bar.close()
    seconds = time.perf_counter() - t0
    params = {n_: float(v) for n_, v in unpack(best[1], names).items()}
    mse_views = hard_mse(targets, params, kernel_scale, quality)
    # Running out of steps in a stage is expected (the next stage continues); only a
    # non-finite or broken solve is a failure.
    ok = last_result in ("successful", "nonlinear_max_steps_reached") and all(
        math.isfinite(v) for v in params.values()
    )
    return FitResult(
        params=params,
        kernel_scale=tuple(kernel_scale),
        quality=quality,
        solver=solver,
        mse_default=mse_default,
        mse_fitted=float(np.mean(mse_views)),
        mse_views=mse_views,
        steps=steps,
        # a forward counts 1, a Jacobian over k parameters k + 1: one linearisation per step,
        # plus the hard-mode check after each stage and the default's score
        evaluations=steps * (k + 1) + len(stages) + 1,
        seconds=seconds,
        solver_result=last_result,
        ok=ok,
        stages=stages,
    )


def fit(
    targets: Sequence[Target],
    kernel_scales: Sequence[tuple[float, float]],
    **kwargs: Any,
) -> FitResult:
    """Fit at each candidate kernel scale; keep the one with the lowest hard MSE."""
    if not kernel_scales:
        raise ParameterError("kernel_scales: expected at least one (sx, sy) candidate")
    results = [fit_at_scale(targets, tuple(s), **kwargs) for s in kernel_scales]
    good = [r for r in results if r.ok] or results
    best = min(good, key=lambda r: r.mse_fitted)
    best.searched = [
        {"kernel_scale": list(r.kernel_scale), "mse_default": r.mse_default,
         "mse_fitted": r.mse_fitted, "ok": r.ok, "steps": r.steps}
        for r in results
    ]
    best.evaluations = sum(r.evaluations for r in results)
    best.seconds = sum(r.seconds for r in results)
    best.steps = sum(r.steps for r in results)
    return best


# ------------------------------------------------------------------------ grid baseline
@dataclass
class GridResult:
    params: dict[str, float]
    mse: float
    evaluations: int
    seconds: float


def _to_param(name: str, x: np.ndarray) -> np.ndarray:
    return 1.0 - 10.0**x if name == "accept_angle" else 10.0**x


def grid_search(
    targets: Sequence[Target],
    kernel_scale: tuple[float, float],
    *,
    quality: int = 4,
    points: int = 10,
    normal_points: int = 5,
    passes: int = 5,
    chunk: int = 50,
    progress: bool | None = None,
) -> GridResult:
    """The derivative-free tuning engines use: a full grid on fixed log ranges, then `passes`
    narrowing passes around the best point, halving each range; scored in hard mode.

    Normal scale and accept angle get `normal_points` values each (10^5 hard evaluations per
    pass would take minutes here); every other parameter gets `points`.
    """
    names = param_names(targets)
    counts = [normal_points if n in ("normal_scale", "accept_angle") else points for n in names]

    def score(p):
        errs = []
        for t in targets:
            ao = view_ao(t, p, kernel_scale, quality, None)
            e = jnp.where(t.counted, ao - t.ao, 0.0)
            errs.append(jnp.sum(e * e) / t.counted.sum())
        return jnp.mean(jnp.stack(errs))

    batched = jax.jit(jax.vmap(lambda P: score({n: P[i] for i, n in enumerate(names)})))
    lo = np.array([GRID_RANGES[n][0] for n in names])
    hi = np.array([GRID_RANGES[n][1] for n in names])
    t0 = time.perf_counter()
    evals = 0
    best_x, best_mse = None, math.inf
    for _ in tqdm(range(passes + 1), desc="grid", disable=progress is False, leave=False):
        axes = [np.linspace(lo[i], hi[i], counts[i]) for i in range(len(names))]
        X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(names))
        P = np.stack([_to_param(n, X[:, i]) for i, n in enumerate(names)], -1)
        pad = (-len(P)) % chunk
        Pp = np.concatenate([P, np.repeat(P[-1:], pad, 0)]).astype(np.float32)
        mses = np.concatenate(
            [np.asarray(batched(Pp[i : i + chunk])) for i in range(0, len(Pp), chunk)]
        )[: len(P)]
        evals += len(P)
        j = int(np.nanargmin(mses))
        if mses[j] < best_mse:
            best_mse, best_x = float(mses[j]), X[j]
        half = (hi - lo) / 4.0  # halve the range around the best point
        lo, hi = best_x - half, best_x + half
    params = {n: float(_to_param(n, best_x[i])) for i, n in enumerate(names)}
    return GridResult(params, best_mse, evals, time.perf_counter() - t0)
