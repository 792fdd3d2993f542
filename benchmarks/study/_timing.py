"""Frame time: the JAX ``jit`` forward of one frame per quality level and effect combination,
hard and soft, on the study's rendered buffers upsampled (nearest) to the frame size."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ._progress import bar


def upsample_nearest(a: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of the last two axes (keeps +inf sky and exact normals)."""
    h, w = a.shape[-2:]
    rows = (np.arange(height) * h) // height
    cols = (np.arange(width) * w) // width
    return np.ascontiguousarray(a[..., rows[:, None], cols[None, :]])


def median_ms(runs: Sequence[float]) -> float:
    return 1000.0 * statistics.median(runs)


def frame_buffers(effects: Any, target: Any, gbuffer: Any, width: int, height: int):
    """The (z, normals, mask) one timed frame reads: a rendered view upsampled to the frame."""
    import jax.numpy as jnp

    z = gbuffer.msaa if effects.msaa else target.z
    z = jnp.asarray(upsample_nearest(np.asarray(z, np.float32), height, width))
    n = m = None
    if effects.normals:
        n = jnp.asarray(upsample_nearest(np.asarray(target.normals), height, width))
    if effects.mask:
        m = jnp.asarray(upsample_nearest(np.asarray(target.mask), height, width))
    return z, n, m


def frame_fn(effects: Any, quality: int, temperature: float | None) -> Callable:
    """The jitted frame: MSAA resolve (when declared) then HDAO with the sample's defaults; the
    buffers are arguments, so nothing is folded in as a constant."""
    import jax

    import hdao_diff.jax as hdj

    def f(z, normals, mask):
        if effects.msaa:
            z = hdj.resolve_msaa(z, "min")
        kw: dict[str, Any] = {}
        if effects.normals:
            kw["normals"] = normals
        if effects.mask:
            kw["mask"] = mask
        return hdj.hdao(z, quality=quality, temperature=temperature, **kw)

    return jax.jit(f)


def call_seconds(fn: Callable, args: Sequence[Any]) -> float:
    """Wall seconds of one call, until its result is ready."""
    t0 = time.perf_counter()
    fn(*args).block_until_ready()
    return time.perf_counter() - t0


def frame_times(cfg, samples: Mapping[str, tuple[Any, Any, Any]], progress) -> list[dict]:
    """Hard and soft forward time per frame, per effect combination and quality level.

    Every case is compiled and warmed up first; then ``repeats`` rounds run each case once, so a
    burst of load from other processes falls on every case alike rather than on a few."""
    w, h = cfg["time_resolution"]
    cases = []
    for key in sorted(samples):
        effects, target, gb = samples[key]
        args = frame_buffers(effects, target, gb, w, h)
        for q in cfg["qualities"]:
            for mode, temp in (("hard", None), ("soft", cfg["temperature"])):
                cases.append({"effect": key, "quality": q, "mode": mode, "args": args,
                              "fn": frame_fn(effects, q, temp), "runs": []})
    for c in bar(cases, progress, desc=f"frame time {w}x{h}: compile"):
        c["first"] = call_seconds(c["fn"], c["args"])
    for _ in bar(range(cfg["repeats"]), progress, desc=f"frame time {w}x{h}: rounds"):
        for c in cases:
            c["runs"].append(call_seconds(c["fn"], c["args"]))
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    for c in cases:
        row = rows.setdefault((c["effect"], c["quality"]),
                              {"effect": c["effect"], "quality": c["quality"]})
        m = c["mode"]
        row[f"{m}_ms"] = median_ms(c["runs"])
        row[f"{m}_min_ms"] = 1000.0 * min(c["runs"])
        row[f"{m}_runs_ms"] = [1000.0 * r for r in c["runs"]]
        row[f"{m}_first_call_s"] = c["first"]
    return list(rows.values())
