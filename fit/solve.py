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
from tqdm import tqdm  # plain: tqdm.auto warns in kernels without ipywidgets

from hdao_diff import DEFAULTS, ParameterError, to_unconstrained

from .objective import (
    Target,
    hard_mse,
    param_names,
    residuals,
    stack_targets,
    stackable,
    unpack,
    view_ao,
)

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


def start_params(names: Sequence[str], start: Mapping[str, float] | None = None) -> dict:
    return {n: float((start or {}).get(n, DEFAULTS[n])) for n in names}


class _Solve:
    """One compiled solve per kernel scale. The targets and the temperature are traced
    arguments, so every stage of the continuation (and every problem of the same shapes)
    reuses one compilation; `batched` vmaps it over a leading problem axis."""

    def __init__(self, names, kernel_scale, quality, solver, max_steps, batched=False):
        self.names, self.kernel_scale = names, tuple(kernel_scale)
        self.quality = quality
        slv = make_solver(solver)
        bfgs = solver == "bfgs"
        ks = self.kernel_scale

        def fn(y, args):
            targets, temperature = args
            r = residuals(y, targets, names, ks, quality, temperature)
            return jnp.sum(r * r) if bfgs else r

        def one(targets, y, temperature):
            go = optx.minimise if bfgs else optx.least_squares
            args = (targets, temperature)
            sol = go(fn, slv, y, args=args, max_steps=max_steps, throw=False)
            r = fn(sol.value, args)
            return sol.value, sol.result._value, sol.stats["num_steps"], (
                r if bfgs else jnp.sum(r * r)
            )

        self.run = eqx.filter_jit(eqx.filter_vmap(one, in_axes=(0, 0, None)) if batched else one)

    def hard(self, targets: Sequence[Target], y) -> float:
        p = {n: float(v) for n, v in unpack(y, self.names).items()}
        return float(np.mean(hard_mse(targets, p, self.kernel_scale, self.quality)))


def _result_from_value(value: int) -> str:
    for name in optx.RESULTS._name_to_item:
        if int(getattr(optx.RESULTS, name)._value) == int(value):
            return name
    return "unknown"


def _continue(problems, y, temperatures, sv: _Solve, progress, log):
    """Run stages on every problem at once (vmapped when several); appends to log[i]."""
    batched = len(problems) > 1
    data = stack_targets(problems) if batched else list(problems[0])
    y = np.array(y, np.float32).reshape(len(problems), -1)  # each problem's current point
    bar = tqdm(temperatures, desc=f"fit scale {sv.kernel_scale[0]:g}",
               disable=progress is False, leave=False)
    for temp in bar:
        y_new, res, n, loss = sv.run(data, jnp.asarray(y if batched else y[0]),
                                     jnp.float32(temp))
        y_new, res, n, loss = (np.atleast_1d(np.asarray(a)) for a in (y_new, res, n, loss))
        y_new = y_new.reshape(len(problems), -1)
        for i, targets in enumerate(problems):
            if log[i]["last"] == "non_finite":
                continue
            name = _result_from_value(res[i])
            log[i]["steps"] += int(n[i])
            if not (np.all(np.isfinite(y_new[i])) and np.isfinite(loss[i])):
                log[i]["stages"].append(Stage(temp, int(n[i]), math.nan, math.nan, "non_finite"))
                log[i]["last"] = "non_finite"
                continue
            mse = sv.hard(targets, y_new[i])
            log[i]["stages"].append(Stage(temp, int(n[i]), float(loss[i]), mse, name))
            log[i]["ys"].append(y_new[i])
            log[i]["last"] = name
            y[i] = y_new[i]  # warm start of the next stage
        bar.set_postfix(T=temp)
    bar.close()


def fit_many(
    problems: Sequence[Sequence[Target]],
    kernel_scales: Sequence[tuple[float, float]],
    *,
    quality: int = 4,
    solver: str = "lm",
    temperatures: Sequence[float] = TEMPERATURES,
    screen: int = 2,
    max_steps: int = 10,
    start: Mapping[str, float] | None = None,
    coarse: bool = True,
    progress: bool | None = None,
) -> list[FitResult]:
    """Fit one parameter set per problem (a problem = the views that share a set).

    Each solve starts from `start` (default: the sample's constants) or, with `coarse`, from
    the best point of a 21-evaluation hard-mode scan over reject radius and intensity
    (`coarse_start`) when that beats it.

    Temperature continuation with an outer kernel-scale search: every candidate scale runs the
    first `screen` stages; each problem's best scale then runs the remaining stages, each
    warm-started from the last. Problems whose views agree in shapes and effects are solved
    together under `jax.vmap`, otherwise one after another. The reported error is always hard
    mode (the exact shader), and the parameters returned are those of the stage with the lowest
    hard MSE (the start included), so a solver that wanders off (Gauss-Newton from a poor start
    can report success while diverging) never ships something worse than its input.
    """
    if not kernel_scales:
        raise ParameterError("kernel_scales: expected at least one (sx, sy) candidate")
    problems = [list(p) for p in problems]
    if len(problems) > 1 and not stackable(problems):
        out: list[FitResult] = []
        for p in problems:
            out += fit_many([p], kernel_scales, quality=quality, solver=solver,
                            temperatures=temperatures, screen=screen, max_steps=max_steps,
                            start=start, coarse=coarse, progress=progress)
        return out
    names = param_names(problems[0])
    k, n_prob = len(names), len(problems)
    u0 = to_unconstrained(start_params(names, start))
    y0 = np.asarray([[u0[n] for n in names]] * n_prob, np.float32)
    t0 = time.perf_counter()
    screen = max(1, min(screen, len(temperatures)))
    batched = n_prob > 1
    runs = []  # per scale: solver and per-problem logs
    for ks in kernel_scales:
        sv = _Solve(names, ks, quality, solver, max_steps, batched)
        log = [dict(mse0=sv.hard(p, y0[i]), stages=[], steps=0, last="successful", ys=[],
                    extra_evals=0, starts=[]) for i, p in enumerate(problems)]
        y_start = y0.copy()
        if coarse:
            base = start_params(names, start)
            for i, p in enumerate(problems):
                cp, cmse, n_eval = coarse_start(p, names, ks, quality, base)
                log[i]["extra_evals"] += n_eval
                if cmse < log[i]["mse0"]:
                    u = to_unconstrained(cp)
                    y_start[i] = [u[n] for n in names]
                    log[i]["starts"].append((cmse, y_start[i].copy()))
        _continue(problems, y_start, temperatures[:screen], sv, progress, log)
        runs.append((sv, log))

    def screened(lg):
        return lg["stages"][-1].hard_mse if lg["ys"] and lg["last"] != "non_finite" else math.inf

    choice = [min(range(len(runs)), key=lambda j: screened(runs[j][1][i])) for i in range(n_prob)]
    for _, log in runs:  # before the chosen scale's log grows with the remaining stages
        for lg in log:
            lg["screened"] = screened(lg)
    for j, (sv, log) in enumerate(runs):
        idx = [i for i in range(n_prob) if choice[i] == j and screened(log[i]) < math.inf]
        if idx and len(temperatures) > screen:
            sub_log = [log[i] for i in idx]
            y = np.stack([log[i]["ys"][-1] for i in idx])
            sv_sub = sv if (len(idx) > 1) == batched else _Solve(
                names, sv.kernel_scale, quality, solver, max_steps, len(idx) > 1)
            _continue([problems[i] for i in idx], y, temperatures[screen:], sv_sub, progress,
                      sub_log)
    seconds = time.perf_counter() - t0
    results = []
    for i, targets in enumerate(problems):
        sv, log = runs[choice[i]]
        lg = log[i]
        cands = [(lg["mse0"], y0[i]), *lg["starts"]] + [
            (st.hard_mse, y) for st, y in zip(
                [st for st in lg["stages"] if st.result != "non_finite"], lg["ys"], strict=True)
        ]
        _, y_best = min(cands, key=lambda c: c[0])
        params = {n: float(v) for n, v in unpack(jnp.asarray(y_best), names).items()}
        mse_views = hard_mse(targets, params, sv.kernel_scale, quality)
        steps = sum(r[1][i]["steps"] for r in runs)
        extra = sum(r[1][i]["extra_evals"] for r in runs)
        n_stages = sum(len(r[1][i]["stages"]) for r in runs)
        ok = lg["last"] in ("successful", "nonlinear_max_steps_reached") and all(
            math.isfinite(v) for v in params.values())
        results.append(FitResult(
            params=params,
            kernel_scale=sv.kernel_scale,
            quality=quality,
            solver=solver,
            mse_default=lg["mse0"],
            mse_fitted=float(np.mean(mse_views)),
            mse_views=mse_views,
            steps=steps,
            # a forward counts 1 and a Jacobian over k parameters k + 1: one linearisation
            # per step, plus one hard evaluation per stage, per candidate's start and per
            # point of the coarse scans
            evaluations=steps * (k + 1) + n_stages + len(runs) + extra,
            seconds=seconds / n_prob,
            # running out of steps inside a stage is expected (the next stage continues)
            solver_result=lg["last"],
            ok=ok,
            stages=lg["stages"],
            searched=[
                {"kernel_scale": list(r[0].kernel_scale), "mse_default": r[1][i]["mse0"],
                 "mse_screened": r[1][i]["screened"] if r[1][i]["screened"] < math.inf
                 else None,
                 "steps": r[1][i]["steps"]}
                for r in runs
            ],
        ))
    return results


def fit(targets: Sequence[Target], kernel_scales: Sequence[tuple[float, float]], **kwargs):
    """One shared parameter set over `targets` (all views of all scenes); see `fit_many`."""
    return fit_many([targets], kernel_scales, **kwargs)[0]


# ------------------------------------------------------------------------ grid baseline
@dataclass
class GridResult:
    params: dict[str, float]
    mse: float
    evaluations: int
    seconds: float


def _to_param(name: str, x: np.ndarray) -> np.ndarray:
    return 1.0 - 10.0**x if name == "accept_angle" else 10.0**x


def hard_scorer(targets, names, kernel_scale, quality):
    """(N, k) parameter rows -> N hard-mode MSEs (mean over views), vmapped in fixed chunks so
    that one compile serves any N."""

    def score(p):
        errs = []
        for t in targets:
            ao = view_ao(t, p, kernel_scale, quality, None)
            e = jnp.where(t.counted, ao - t.ao, 0.0)
            errs.append(jnp.sum(e * e) / jnp.sum(t.counted))
        return jnp.mean(jnp.stack(errs))

    batched = jax.jit(jax.vmap(lambda P: score({n: P[i] for i, n in enumerate(names)})))

    def run(P: np.ndarray, chunk: int = 50) -> np.ndarray:
        pad = (-len(P)) % chunk
        Pp = np.concatenate([P, np.repeat(P[-1:], pad, 0)]).astype(np.float32)
        out = [np.asarray(batched(Pp[i : i + chunk])) for i in range(0, len(Pp), chunk)]
        return np.concatenate(out)[: len(P)]

    return run


#: The coarse hard-mode scan that picks each solve's start: a few log-spaced values of reject
#: radius and intensity. The soft objective is flat in the reject radius far from the data's
#: depth steps, so LM from a poor reject can settle in a worse basin. (Accept is left at the
#: start's value: starting from a tiny accept puts LM where the soft test is flat in log
#: accept, since its temperature shrinks with it; measured worse on the default scene.)
START_REJECT = np.logspace(-2.0, 1.0, 7)
START_ACCEPT = (None,)
START_INTENSITY = (0.7, 1.4, 2.8)


def coarse_start(targets, names, kernel_scale, quality, base: Mapping[str, float]):
    """The best of a 7 x 3 hard-mode scan over (reject, intensity); accept and the normal
    parameters at `base`. Returns (params, hard MSE, evaluations)."""
    rows = []
    for r in START_REJECT:
        for a in START_ACCEPT:
            for i in START_INTENSITY:
                p = {**base, "reject_radius": float(r), "intensity": float(i)}
                a = p["accept_radius"] if a is None else a
                p["accept_radius"] = min(a, 0.5 * p["reject_radius"])
                rows.append([p[n] for n in names])
    P = np.asarray(rows)
    mses = hard_scorer(targets, names, kernel_scale, quality)(P, chunk=len(P))
    j = int(np.nanargmin(mses))
    return dict(zip(names, map(float, P[j]), strict=True)), float(mses[j]), len(P)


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
    batched = hard_scorer(targets, names, kernel_scale, quality)
    lo = np.array([GRID_RANGES[n][0] for n in names])
    hi = np.array([GRID_RANGES[n][1] for n in names])
    t0 = time.perf_counter()
    evals = 0
    best_x, best_mse = None, math.inf
    for _ in tqdm(range(passes + 1), desc="grid", disable=progress is False, leave=False):
        axes = [np.linspace(lo[i], hi[i], counts[i]) for i in range(len(names))]
        X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(names))
        P = np.stack([_to_param(n, X[:, i]) for i, n in enumerate(names)], -1)
        mses = batched(P, chunk)
        evals += len(P)
        j = int(np.nanargmin(mses))
        if mses[j] < best_mse:
            best_mse, best_x = float(mses[j]), X[j]
        half = (hi - lo) / 4.0  # halve the range around the best point
        lo, hi = best_x - half, best_x + half
    params = {n: float(_to_param(n, best_x[i])) for i, n in enumerate(names)}
    return GridResult(params, best_mse, evals, time.perf_counter() - t0)
