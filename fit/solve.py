"""Solvers: optimistix with temperature continuation, the kernel-scale search, a grid baseline."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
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


def make_solver(name: str, rtol: float = 1e-3, atol: float = 1e-6):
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
    return {n: float((start or {}).get(n, DEFAULTS[n])) for n in names}


class _Solve:
    """One compiled solve per kernel scale; the temperature is a traced argument, so every
    stage of the continuation reuses the same compilation."""

    def __init__(self, targets, names, kernel_scale, quality, solver, max_steps):
        self.targets, self.names = targets, names
        self.kernel_scale, self.quality, self.solver = tuple(kernel_scale), quality, solver
        slv = make_solver(solver)
        bfgs = solver == "bfgs"

        def fn(y, temperature):
            r = residuals(y, targets, names, self.kernel_scale, quality, temperature)
            return jnp.sum(r * r) if bfgs else r

        @eqx.filter_jit
        def run(y, temperature):
            go = optx.minimise if bfgs else optx.least_squares
            sol = go(fn, slv, y, args=temperature, max_steps=max_steps, throw=False)
            r = fn(sol.value, temperature)
            return sol.value, sol.result, sol.stats["num_steps"], r if bfgs else jnp.sum(r * r)

        self.run = run

    def hard(self, y) -> float:
        p = {n: float(v) for n, v in unpack(y, self.names).items()}
        return float(np.mean(hard_mse(self.targets, p, self.kernel_scale, self.quality)))

    def stages(self, y, temperatures, progress=None):
        """Run the continuation from `y`; returns (stages, steps, last result, ys per stage)."""
        out, ys, steps, last = [], [], 0, "successful"
        bar = tqdm(temperatures, desc=f"fit scale {self.kernel_scale[0]:g}",
                   disable=progress is False, leave=False)
        for temp in bar:
            y_new, result, n, loss = self.run(y, jnp.float32(temp))
            n = int(n)
            steps += n
            last = _result_name(result)
            if not (bool(jnp.all(jnp.isfinite(y_new))) and bool(jnp.isfinite(loss))):
                out.append(Stage(temp, n, float("nan"), float("nan"), "non_finite"))
                last = "non_finite"
                break
            y = y_new
            mse = self.hard(y)
            out.append(Stage(temp, n, float(loss), mse, last))
            ys.append(y)
            bar.set_postfix(T=temp, hard_mse=f"{mse:.5f}")
        bar.close()
        return out, steps, last, ys


def fit(
    targets: Sequence[Target],
    kernel_scales: Sequence[tuple[float, float]],
    *,
    quality: int = 4,
    solver: str = "lm",
    temperatures: Sequence[float] = TEMPERATURES,
    screen: int = 2,
    max_steps: int = 10,
    start: Mapping[str, float] | None = None,
    progress: bool | None = None,
) -> FitResult:
    """Temperature continuation with an outer kernel-scale search.

    Every candidate scale runs the first `screen` stages of the continuation; the scale with
    the lowest hard MSE then runs the remaining stages, each warm-started from the last. The
    reported error is always hard mode (the exact shader), and the parameters returned are
    those of the stage with the lowest hard MSE (the start included), so a solver that wanders
    off (Gauss-Newton from a poor start can report success while diverging) never ships
    something worse than its input.
    """
    if not kernel_scales:
        raise ParameterError("kernel_scales: expected at least one (sx, sy) candidate")
    names = param_names(targets)
    k = len(names)
    p0 = start_params(names, start)
    u0 = to_unconstrained(p0)
    y0 = jnp.asarray([u0[n] for n in names], jnp.float32)
    t0 = time.perf_counter()
    screen = max(1, min(screen, len(temperatures)))
    runs = []
    for ks in kernel_scales:
        sv = _Solve(targets, names, ks, quality, solver, max_steps)
        mse0 = sv.hard(y0)
        st, steps, last, ys = sv.stages(y0, temperatures[:screen], progress)
        runs.append(dict(sv=sv, mse0=mse0, stages=st, steps=steps, last=last, ys=ys))
    finite = [r for r in runs if r["ys"] and r["last"] != "non_finite"] or runs
    best = min(finite, key=lambda r: r["stages"][-1].hard_mse if r["ys"] else math.inf)
    if best["ys"] and best["last"] != "non_finite" and len(temperatures) > screen:
        st, steps, last, ys = best["sv"].stages(best["ys"][-1], temperatures[screen:], progress)
        best["stages"] += st
        best["steps"] += steps
        best["last"] = last
        best["ys"] += ys
    candidates = [(best["mse0"], y0)] + [
        (s.hard_mse, y) for s, y in zip(best["stages"], best["ys"], strict=False)
    ]
    _, y_best = min(candidates, key=lambda c: c[0])
    params = {n: float(v) for n, v in unpack(y_best, names).items()}
    sv = best["sv"]
    mse_views = hard_mse(targets, params, sv.kernel_scale, quality)
    steps = sum(r["steps"] for r in runs)
    n_stages = sum(len(r["stages"]) for r in runs)
    ok = best["last"] in ("successful", "nonlinear_max_steps_reached") and all(
        math.isfinite(v) for v in params.values()
    )
    return FitResult(
        params=params,
        kernel_scale=sv.kernel_scale,
        quality=quality,
        solver=solver,
        mse_default=best["mse0"],
        mse_fitted=float(np.mean(mse_views)),
        mse_views=mse_views,
        steps=steps,
        # a forward counts 1 and a Jacobian over k parameters k + 1: one linearisation per
        # step, plus one hard evaluation per stage and per candidate's start
        evaluations=steps * (k + 1) + n_stages + len(runs),
        seconds=time.perf_counter() - t0,
        # running out of steps inside a stage is expected (the next stage continues)
        solver_result=best["last"],
        ok=ok,
        stages=best["stages"],
        searched=[
            {"kernel_scale": list(r["sv"].kernel_scale), "mse_default": r["mse0"],
             "mse_screened": r["stages"][-1].hard_mse if r["stages"] else None,
             "steps": r["steps"]}
            for r in runs
        ],
    )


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
