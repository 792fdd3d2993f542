"""The gradient fit: a hard-mode scan picks the kernel scale and the starts, optimistix solves
every start together under `jax.vmap` through a temperature continuation, a hard-mode 1-D
search polishes the result, and Gauss-Newton gives each parameter's standard error."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from tqdm import tqdm  # plain: tqdm.auto warns in kernels without ipywidgets

from hdao_diff import DEFAULTS, PARAM_NAMES, QUALITIES, ParameterError, to_unconstrained
from hdao_diff.pattern import RINGS

from . import polish as _polish
from ._options import SOLVERS
from .baseline import CHUNK, PROFILE_POINTS, coarse_scan, hard_scorer
from .objective import (
    Target,
    check_loss,
    depth_noise,
    hard_mse,
    param_names,
    residuals,
    stack_targets,
    stackable,
    unpack,
)
from .sensitivity import standard_errors

#: Temperatures of the continuation, relative to each radius (see hdao_diff soft mode).
TEMPERATURES = (0.3, 0.05)
#: Extent in texels of the outermost ring at kernel scale 1, per quality: its farthest gather
#: offset (Chebyshev) plus half a texel, to the middle of the gather's 2x2 quad.
RING_EXTENT = {q: max(max(abs(x), abs(y)) for x, y in RINGS[q - 1]) + 0.5 for q in QUALITIES}
#: Multipliers of the projected-radius scale that the scan tries.
SCALE_FACTORS = (0.6, 1.0, 1.6)
#: Starts solved together: the best points of the coarse scan, one per reject radius.
STARTS = 3
#: Solver steps per continuation stage.
MAX_STEPS = 4
#: Further polish passes on problems with the normal path's parameters.
EXTRA_PASSES = 4
#: Accept radii, in depth-noise deviations, that the polish always scores.
NOISE_ANCHORS = (0.1, 10.0)
#: The optimistix results a stage reports by name (any other as "failed").
_RESULT_NAMES = ("successful", "nonlinear_max_steps_reached", "nonlinear_divergence",
                 "singular", "breakdown", "stagnation", "max_steps_reached")


def peak_bytes(pixels: Sequence[Sequence[int]]) -> int:
    """About the peak memory of a fit of problems whose views score `pixels` pixels each (per
    view, per problem): the larger of the profiled hard scorer on the largest problem (`CHUNK`
    rows at once, each holding `PROFILE_POINTS` candidate AO images beside its op output and
    error, float32) and the solve (every start of every problem holds its residuals and their
    Jacobian, one column per parameter, and as much again in the solver's work)."""
    total = [sum(views) for views in pixels]
    scorer = 4 * max(total) * CHUNK * (PROFILE_POINTS + 2)
    solve = 4 * sum(total) * STARTS * (len(PARAM_NAMES) + 1) * 2
    return max(scorer, solve)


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
    """One continuation stage of one start: its soft loss at `temperature` and the hard error
    at its radii (with their best intensity)."""

    temperature: float
    steps: int
    loss: float
    hard_mse: float
    result: str

    def record(self) -> dict[str, Any]:
        """run.json's entry: a diverged stage's losses are null (JSON has no NaN)."""
        return {k: None if isinstance(v, float) and not math.isfinite(v) else v
                for k, v in vars(self).items()}


@dataclass
class FitResult:
    """One problem's fit: parameters, errors in the fit's loss, counts and the record.
    `stages`: the continuation of the start whose point won (the first start's when a scan
    point won); `searched`: every kernel scale's best scan error and every start's end."""

    params: dict[str, float]
    kernel_scale: tuple[float, float]
    quality: int
    solver: str
    loss: str
    mse_default: float
    mse_fitted: float
    mse_views: list[float]
    steps: int
    evaluations: int
    seconds: float
    solver_result: str
    ok: bool
    stderr: dict[str, float | None] = field(default_factory=dict)
    undetermined: dict[str, _polish.Undetermined] = field(default_factory=dict)
    stages: list[Stage] = field(default_factory=list)
    searched: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class _Start:
    """One start's path through the continuation."""

    y: np.ndarray  # current unconstrained point
    stages: list[Stage] = field(default_factory=list)
    points: list[dict[str, float]] = field(default_factory=list)  # after each finite stage
    steps: int = 0
    last: str = "successful"


@dataclass
class _SolveState:
    """One problem's state: its scan per kernel scale, chosen scale, starts and counts."""

    targets: list[Target]
    noise: float
    default_error: float = math.nan
    scales: list[tuple[float, float]] = field(default_factory=list)
    scans: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    choice: int = 0
    starts: list[_Start] = field(default_factory=list)
    evaluations: int = 0


def start_params(names: Sequence[str], start: Mapping[str, float] | None = None) -> dict:
    return {n: float((start or {}).get(n, DEFAULTS[n])) for n in names}


def _result_names(result) -> np.ndarray:
    """Per element of a (batched) optimistix result: its name, through the public API."""
    out = None
    for name in _RESULT_NAMES:
        if not hasattr(optx.RESULTS, name):
            continue
        hit = np.asarray(result == getattr(optx.RESULTS, name))
        out = np.full(hit.shape, "failed", dtype=object) if out is None else out
        out[hit] = name
    return out


class _Solve:
    """One compiled solve per kernel scale, vmapped over problems (their targets stacked) and
    over starts (sharing their problem's targets). Targets, temperature and depth noise are
    traced arguments, so every stage and every problem of the same shapes reuse one compile."""

    def __init__(self, names, kernel_scale, quality, solver, max_steps, loss):
        self.kernel_scale = tuple(kernel_scale)
        slv = make_solver(solver)
        bfgs = solver == "bfgs"
        ks = self.kernel_scale

        def fn(y, args):
            targets, temperature, noise = args
            r = residuals(y, targets, names, ks, quality, temperature, loss, noise)
            return jnp.sum(r * r) if bfgs else r

        def one(targets, y, temperature, noise):
            go = optx.minimise if bfgs else optx.least_squares
            args = (targets, temperature, noise)
            sol = go(fn, slv, y, args=args, max_steps=max_steps, throw=False)
            r = fn(sol.value, args)
            return sol.value, sol.result, sol.stats["num_steps"], r if bfgs else jnp.sum(r * r)

        starts = eqx.filter_vmap(one, in_axes=(None, 0, None, None))
        self.run = eqx.filter_jit(eqx.filter_vmap(starts, in_axes=(0, 0, None, 0)))


@functools.lru_cache(maxsize=16)
def _solve(names, kernel_scale, quality, solver, max_steps, loss) -> _Solve:
    """One `_Solve` per configuration, so repeated fits in a process reuse its compiles."""
    return _Solve(names, kernel_scale, quality, solver, max_steps, loss)


def _pick_starts(rows: np.ndarray, errs: np.ndarray, names, n: int) -> list[np.ndarray]:
    """The `n` best scan rows, at most one per reject radius (distinct basins), unconstrained."""
    order = np.argsort(np.where(np.isfinite(errs), errs, np.inf), kind="stable")
    ri = names.index("reject_radius")
    picked, seen = [], set()
    for j in order:
        key = round(float(rows[j, ri]), 9)
        if key in seen:
            continue
        seen.add(key)
        u = to_unconstrained(dict(zip(names, map(float, rows[j]), strict=True)))
        picked.append(np.asarray([u[m] for m in names], np.float32))
        if len(picked) == n:
            break
    while len(picked) < n:  # fewer distinct rows than starts: repeat the best
        picked.append(picked[0].copy())
    return picked


def _params_of(y: np.ndarray, names) -> dict[str, float]:
    return {n: float(v) for n, v in unpack(jnp.asarray(y), names).items()}


def _continue(group: list[_SolveState], sv: _Solve, names, temperatures, quality, loss, progress):
    """Every stage on every start of every problem in `group` at once."""
    data = stack_targets([p.targets for p in group])
    noise = jnp.asarray([p.noise for p in group], jnp.float32)
    y = np.stack([np.stack([s.y for s in p.starts]) for p in group])  # (P, S, k)
    # one scorer per problem for every stage (making one checks its targets)
    scorers = [hard_scorer(p.targets, names, sv.kernel_scale, quality, loss, profile=True)
               for p in group]
    bar = tqdm(temperatures, desc=f"fit scale {sv.kernel_scale[0]:g}",
               disable=progress is False, leave=False)
    for temp in bar:
        y_new, res, n, lossv = sv.run(data, jnp.asarray(y), jnp.float32(temp), noise)
        y_new, n, lossv = np.asarray(y_new), np.asarray(n), np.asarray(lossv)
        names_res = _result_names(res).reshape(n.shape)
        for i, (p, score) in enumerate(zip(group, scorers, strict=True)):
            live = [j for j, s in enumerate(p.starts) if s.last != "non_finite"]
            ok = [j for j in live if np.all(np.isfinite(y_new[i, j])) and np.isfinite(lossv[i, j])]
            rows = [_params_of(y_new[i, j], names) for j in ok]
            errs, scored = score(np.asarray([[r[m] for m in names] for r in rows])) if rows \
                else ([], [])
            p.evaluations += len(rows)
            by = {j: (e, dict(zip(names, map(float, row), strict=True)))
                  for j, e, row in zip(ok, errs, scored, strict=True)}
            for j in live:
                s = p.starts[j]
                s.steps += int(n[i, j])
                if j not in by:
                    s.stages.append(Stage(float(temp), int(n[i, j]), math.nan, math.nan,
                                          "non_finite"))
                    s.last = "non_finite"
                    continue
                s.stages.append(Stage(float(temp), int(n[i, j]), float(lossv[i, j]),
                                      float(by[j][0]), str(names_res[i, j])))
                s.points.append(by[j][1])
                s.last = str(names_res[i, j])
                y[i, j] = y_new[i, j]  # warm start of the next stage
        bar.set_postfix(T=temp)
    bar.close()


def fit_many(
    problems: Sequence[Sequence[Target]],
    kernel_scales: Sequence[tuple[float, float]],
    *,
    quality: int = 4,
    solver: str = "lm",
    temperatures: Sequence[float] = TEMPERATURES,
    starts: int = STARTS,
    max_steps: int = MAX_STEPS,
    start: Mapping[str, float] | None = None,
    coarse: bool = True,
    polish: int = 2,
    loss: str = "linear",
    progress: bool | None = None,
) -> list[FitResult]:
    """Fit one parameter set per problem (a problem = the views that share a set).

    1. A hard-mode scan (`fit.baseline.coarse_scan`) around `start` (default: the sample's
       constants) at every kernel-scale candidate; each problem takes the scale whose scan
       scores best. Without `coarse`, the one start is `start` and the first scale is taken.
    2. The `starts` best scan points (one per reject radius) run the temperature continuation
       together under `jax.vmap`, as do problems whose views agree in shapes and effects.
    3. The best point seen in hard mode (scan points and every stage of every start) is
       polished by 1-D hard-mode searches (`fit.polish`), its radii probed for the side on which
       the data stops pinning them, and the Gauss-Newton standard errors taken there.

    Every error is hard mode (the exact shader) in `loss` ("linear" or "srgb"). Evaluations
    count a forward as 1 and a linearisation over k parameters as k + 1: every solver step of
    every start (rejected steps included), every hard-mode score, and the final Jacobian.
    """
    if not kernel_scales:
        raise ParameterError("kernel_scales: expected at least one (sx, sy) candidate")
    if starts < 1:
        raise ParameterError(f"starts: expected >= 1, got {starts}")
    loss = check_loss(loss)
    problems = [list(p) for p in problems]
    if len(problems) > 1 and not stackable(problems):
        out: list[FitResult] = []
        for p in problems:
            out += fit_many([p], kernel_scales, quality=quality, solver=solver,
                            temperatures=temperatures, starts=starts, max_steps=max_steps,
                            start=start, coarse=coarse, polish=polish, loss=loss,
                            progress=progress)
        return out
    names = list(param_names(problems[0]))
    base = start_params(names, start)
    t0 = time.perf_counter()
    state = [_SolveState(p, depth_noise(p)) for p in problems]
    scales = [tuple(float(v) for v in ks) for ks in kernel_scales]
    base_row = np.asarray([[base[n] for n in names]], np.float64)
    for st in state:
        for ks in scales if coarse else []:
            rows, errs = coarse_scan(st.targets, names, ks, quality, base, loss, st.noise)
            st.scales.append(ks)
            st.scans.append((rows, errs))
            st.evaluations += len(rows)
        if st.scans:
            st.choice = int(np.argmin([np.nanmin(e) if np.isfinite(e).any() else np.inf
                                       for _, e in st.scans]))
        else:
            st.scales = scales[:1]
        st.default_error = float(hard_scorer(st.targets, names, st.scales[st.choice], quality,
                                             loss)(base_row)[0])
        st.evaluations += 1
        if not st.scans:
            st.scans = [(base_row, np.asarray([st.default_error]))]
        rows, errs = st.scans[st.choice]
        n_starts = starts if coarse else 1
        st.starts = [_Start(y) for y in _pick_starts(rows, errs, names, n_starts)]
    for j, ks in enumerate(scales):
        group = [st for st in state if st.choice == j]
        if group:
            sv = _solve(tuple(names), ks, quality, solver, max_steps, loss)
            _continue(group, sv, names, temperatures, quality, loss, progress)
    results = [_finish(st, names, st.scales[st.choice], quality, solver, loss, temperatures[-1],
                       polish) for st in state]
    seconds = (time.perf_counter() - t0) / len(state)
    for r in results:
        r.seconds = seconds
    return results


def _finish(st: _SolveState, names, ks, quality, solver, loss, last_temp, polish) -> FitResult:
    """Best hard-mode point, polish, undetermined sides, standard errors, the record. Hard
    errors are taken at each point's best intensity (the profiled score), so the winner's
    intensity is the one that scored."""
    k = len(names)
    score = hard_scorer(st.targets, names, ks, quality, loss, profile=True)
    plain = hard_scorer(st.targets, names, ks, quality, loss)
    rows, errs = st.scans[st.choice]
    # candidates: every scan point and every stage of every start, by hard error
    cands = [(float(e), dict(zip(names, map(float, r), strict=True)), None)
             for r, e in zip(rows, errs, strict=True) if np.isfinite(e)]
    for si, s in enumerate(st.starts):
        for stg, y in zip([g for g in s.stages if g.result != "non_finite"], s.points,
                          strict=True):
            cands.append((stg.hard_mse, y, si))
    if not cands:
        raise RuntimeError("every scan point and every start of the fit was non-finite")
    cands.sort(key=lambda c: c[0])
    und: dict[str, _polish.Undetermined] = {}
    err, params, win = cands[0]
    if polish:
        # the best few distinct basins (by reject radius) each get a polish; the best wins
        picked, seen = [], []
        for c in cands:
            r = c[1]["reject_radius"]
            if all(abs(math.log10(r / q)) > 0.15 for q in seen):
                picked.append(c)
                seen.append(r)
            if len(picked) == (polish if k <= 3 else 2 * polish):
                break
        best = None
        # accepts on both sides of the depth's rounding noise: below it, the hard accept test
        # passes pairs that differ by noise alone, which a soft basin never shows
        anchors = {"accept_radius": [f * st.noise for f in NOISE_ANCHORS if st.noise > 0]}
        for e0, p0, si in picked:
            p1, e1, n = _polish.polish(score, names, p0, e0, anchors=anchors)
            st.evaluations += n
            if best is None or e1 < best[0]:
                best = (e1, p1, si)
        err, params, win = best
        # the normal path's two extra parameters couple with the radii, which one pass of 1-D
        # searches leaves: repeat while it still gains (its budget is a 5-D grid's)
        for _ in range(EXTRA_PASSES if k > 3 else 0):
            p1, e1, n = _polish.polish(score, names, params, err)
            st.evaluations += n
            if not e1 < err * (1.0 - _polish.FLAT):
                break
            params, err = p1, e1
        # probed at the fitted intensity: a flat side is then one the shipped constants share
        und, n = _polish.undetermined(lambda P: (plain(P), P), names, params, err)
        st.evaluations += n
    stderr, n = standard_errors(st.targets, names, params, ks, quality, last_temp, err,
                                loss=loss,
                                noise=st.noise, exclude=tuple(und))
    st.evaluations += n
    steps = sum(s.steps for s in st.starts)
    # the start whose point won, else (a scan point won) the first that stayed finite: a start
    # that diverged does not fail a fit whose best point came from the scan or another start
    finite = [s for s in st.starts if s.last != "non_finite"]
    winner = st.starts[win] if win is not None else (finite or st.starts)[0]
    ok = math.isfinite(err) and all(math.isfinite(v) for v in params.values())
    views = hard_mse(st.targets, params, ks, quality, loss)
    return FitResult(
        params=params,
        kernel_scale=ks,
        quality=quality,
        solver=solver,
        loss=loss,
        mse_default=st.default_error,
        mse_fitted=float(np.mean(views)),
        mse_views=views,
        steps=steps,
        evaluations=steps * (k + 1) + st.evaluations,
        seconds=0.0,
        # running out of steps inside a stage is expected (the next stage continues)
        solver_result=winner.last,
        ok=ok,
        stderr=stderr,
        undetermined=und,
        stages=winner.stages,
        searched=[
            {"kernel_scale": list(sc),
             "mse_scan_best": float(np.nanmin(e)) if np.isfinite(e).any() else None}
            for sc, (_, e) in zip(st.scales, st.scans, strict=True)
        ] + [
            {"start": i, "steps": s.steps, "result": s.last,
             "mse_final": s.stages[-1].hard_mse
             if s.stages and math.isfinite(s.stages[-1].hard_mse) else None}
            for i, s in enumerate(st.starts)
        ],
    )


def fit(targets: Sequence[Target], kernel_scales: Sequence[tuple[float, float]], **kwargs):
    """One shared parameter set over `targets` (all views of all scenes); see `fit_many`."""
    return fit_many([targets], kernel_scales, **kwargs)[0]
