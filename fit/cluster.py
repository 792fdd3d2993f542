"""Independent work across machines on Ray: ground-truth renders, per-scene fits, study points.

``--ray ADDRESS`` on ``hdao-render``, ``hdao-fit`` and the study (``ray=`` on the Python entry
points) selects the engine: ``local`` starts a Ray instance on this machine, ``auto`` joins the
cluster this process was started in (``ray job submit``, ``RAY_ADDRESS``), ``HOST:PORT`` a
cluster's GCS and ``ray://HOST:PORT`` a Ray Client server. Without it, everything runs in this
process and Ray is never imported. An address that does not answer fails fast with
:class:`ClusterError` (a TCP probe comes before ``ray.init``, which would otherwise retry for
minutes).

The cache stays in the driver: a render task returns the EXR bytes and the sidecar, and the
driver writes them crash-safely (``fit._cache.store``) as each task finishes, so a task retried
after a fault never leaves a partial file and a rerun after an interrupted driver reuses every
render that had finished. A pixel budget (:func:`render_samples`) runs the in-process round in
two waves of tasks: the G-buffers (no AO), which the driver stores as sparse stores and draws
each view's sample from, then AO at each sample's pixels that the cache lacks, which the driver
adds to the stores (``fit._cache.store_sparse``), as ``fit.groundtruth.render_sample`` does.
Workers trace with the driver's Mitsuba variant or fail naming their node; each task caps
Dr.Jit's and XLA's threads to the CPUs Ray gave it. Ctrl-C cancels the tasks in flight. See
``docs/cluster.md`` for the cluster set-up (runtime_env or shared image).
"""

from __future__ import annotations

import contextlib
import os
import socket
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _signals
from ._cache import RenderKey

if TYPE_CHECKING:
    from ._gbuffer import GBuffer
    from .groundtruth import PixelBudget
    from .pixel_sample import PixelSample

__all__ = [
    "ClusterError",
    "Engine",
    "RenderKey",
    "connect",
    "parse_address",
    "render_samples",
    "render_views",
]

#: Seconds the TCP probe of a ``HOST:PORT`` address waits for an answer.
PROBE_TIMEOUT_S = 5.0

#: Retries of a task whose worker process died (Ray's own fault tolerance; results are seeded).
MAX_RETRIES = 3


class ClusterError(RuntimeError):
    """A Ray cluster that cannot be reached or used (the message is one line)."""


def parse_address(text: str, name: str | None = "ray") -> str:
    """``local``, ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``; else ``ValueError`` naming
    the argument ``name``."""
    value = str(text).strip()
    if value in ("local", "auto"):
        return value
    rest = value[len("ray://"):] if value.startswith("ray://") else value
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{name + ': ' if name else ''}expected local, auto, HOST:PORT or "
                         f"ray://HOST:PORT, got {text!r}")
    return value


def _probe(address: str) -> None:
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, _, port = rest.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_TIMEOUT_S):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ClusterError(f"no Ray cluster answers at {address} ({reason})") from None


def _is_loopback(address: str) -> bool:
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host = rest.rpartition(":")[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def _assigned_cpus() -> int:
    import ray

    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1.0)
    return max(1, int(cpus))


def _xla_env(cpus: int) -> dict[str, str]:
    """Worker environment that caps XLA's CPU threads; it must be in place before JAX loads."""
    flags = "--xla_cpu_multi_thread_eigen=false" if cpus == 1 else ""
    extra = os.environ.get("XLA_FLAGS", "")
    return {
        "XLA_FLAGS": " ".join(f for f in (extra, flags, f"intra_op_parallelism_threads={cpus}")
                              if f),
        "OMP_NUM_THREADS": str(cpus),
    }


class Engine:
    """A connected Ray session: submits tasks and yields their results as they finish."""

    def __init__(self, address: str, node: str) -> None:
        import ray

        self.ray = ray
        self.address = address
        self.driver_node = node

    def run(
        self,
        fn: Callable[..., Any],
        calls: Sequence[tuple[Any, ...]],
        *,
        desc: str,
        progress: bool | None = None,
        cpus: int = 1,
    ) -> Iterator[tuple[int, Any]]:
        """Run ``fn(*args)`` for each ``args`` in ``calls`` as tasks of ``cpus`` CPUs; yield
        ``(index, result)`` in finishing order, under a tqdm bar over finished tasks. Each task's
        environment caps XLA's threads to ``cpus`` (JAX reads it when it loads). A task's own
        exception is re-raised as a one-line :class:`ClusterError`; Ctrl-C (or any error, or
        closing the iterator) cancels the tasks still in flight."""
        from tqdm import tqdm

        ray = self.ray
        remote = ray.remote(fn).options(
            num_cpus=cpus, max_retries=MAX_RETRIES, runtime_env={"env_vars": _xla_env(cpus)},
            name=getattr(fn, "__name__", "task"),
        )
        refs = [remote.remote(*args) for args in calls]
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        # an interrupted command ends its process without unwinding to the finally below
        forget = _signals.on_interrupt(lambda: self._cancel(pending))
        _signals.stage("ray-submit")
        bar = tqdm(total=len(refs), desc=desc, unit="task", disable=progress is False)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause if exc.cause is not None else exc
                        text = str(cause).strip().splitlines()
                        raise ClusterError(text[-1] if text else type(cause).__name__) from None
                    bar.update(1)
                    yield index[ref], result
        finally:
            forget()
            self._cancel(pending)
            bar.close()

    def _cancel(self, refs: Sequence[Any]) -> None:
        for ref in list(refs):
            # not force=True: killing a worker whose reply is already on its way trips a
            # consistency check in Ray's driver; a running task gets KeyboardInterrupt
            with contextlib.suppress(Exception):
                self.ray.cancel(ref)


@contextlib.contextmanager
def connect(address: str | None) -> Iterator[Engine | None]:
    """The engine for ``address`` (``None``: in-process, yields ``None``). A Ray session that
    this process already opened (``ray.init`` with its own ``runtime_env``, say) is reused and
    left open; one opened here is shut down on exit."""
    if address is None:
        yield None
        return
    address = parse_address(address)
    if address not in ("local", "auto"):
        _probe(address)
        if _is_loopback(address):
            # Ray swaps a loopback address for this machine's outward IP, where a cluster bound
            # to 127.0.0.1 does not listen; this switch (read when ray loads) keeps loopback
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise ClusterError(
            "--ray needs the cluster extra: pip install 'hdao-diff[cluster]'"
        ) from None
    opened = not ray.is_initialized()
    if opened:
        kwargs: dict[str, Any] = dict(logging_level="error", log_to_driver=False)
        try:
            with warnings.catch_warnings():
                # Ray starts its processes with fork + exec, which JAX's fork warning cannot
                # tell from a bare fork
                warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called",
                                        category=RuntimeWarning)
                if address == "local":
                    ray.init(include_dashboard=False, **kwargs)
                else:
                    ray.init(address=address, **kwargs)
        except Exception as exc:  # ConnectionError, RuntimeError, grpc errors
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise ClusterError(f"cannot join the Ray cluster at {address}: {first}") from None
        _signals.reinstall()  # in case ray.init replaced a command's Ctrl-C handler
    try:
        yield Engine(address, ray.get_runtime_context().get_node_id())
    finally:
        # an interrupted command ends without Ray's teardown (`fit._signals.leave`): shutting
        # down while cancelled tasks report back can abort in Ray's C++ driver
        if opened and not _signals.interrupted():
            ray.shutdown()


# ------------------------------------------------------------------------------- renders
_NO_PIXELS = np.array([], np.int64)


def _worker(variant: str) -> str:
    """This worker's node id, once its Mitsuba variant is the driver's and Dr.Jit's threads are
    capped to the CPUs Ray gave the task."""
    import ray

    from . import _mitsuba

    node = ray.get_runtime_context().get_node_id()
    have = _mitsuba.variant()  # before drjit loads: it picks the libLLVM
    if have != variant:
        raise ClusterError(
            f"node {node}: Mitsuba variant {have} differs from the driver's {variant} (install "
            "libllvm19 there or set DRJIT_LIBLLVM_PATH)"
        )
    import drjit as dr

    dr.set_thread_count(_assigned_cpus())
    return node


def _render_task(key: RenderKey, variant: str) -> tuple[bytes, dict[str, Any]]:
    """A worker's full render: (EXR bytes, sidecar) with the node it ran on; the driver stores
    it."""
    from ._cache import encode_exr
    from ._render import render

    node = _worker(variant)
    gb = render(key, progress=False)
    gb.meta["node"] = node
    return encode_exr(gb), gb.meta


def _gbuffer_task(key: RenderKey, variant: str) -> GBuffer:
    """A worker's G-buffer without AO (AO NaN at every valid pixel), with the node it ran on;
    the driver keeps it as the view's sparse store."""
    from ._render import render

    node = _worker(variant)
    gb = render(key, progress=False, pixels=_NO_PIXELS)
    gb.meta["node"] = node
    return gb


def _trace_task(key: RenderKey, variant: str, pixels: np.ndarray) -> tuple[Any, str, float]:
    """A worker's AO at ``pixels`` (``fit._render.trace_ao``'s triple), its node and seconds."""
    import time

    from ._render import trace_ao

    node = _worker(variant)
    t0 = time.perf_counter()
    traced = trace_ao(key, pixels, progress=False)
    return traced, node, round(time.perf_counter() - t0, 3)


def run_record(meta: dict[str, Any]) -> dict[str, Any]:
    """What run.json records of one render: scene, view, node, seconds, whether reused, and
    how many pixels' AO it traced (where the render says)."""
    record = {"scene": meta["scene"], "view": meta["view"], "node": meta.get("node", "local"),
              "seconds": meta.get("render_seconds"), "cached": bool(meta.get("cached"))}
    if "ao_traced" in meta:
        record["ao_traced"] = int(meta["ao_traced"])
    return record


def _dirs(cache_dir: Any, n: int) -> list[Any]:
    """``cache_dir`` (one folder, or one per request) as one folder per request."""
    return [cache_dir] * n if isinstance(cache_dir, (str, os.PathLike)) else list(cache_dir)


def _results(engine: Engine, fn: Callable[..., Any], todo: Sequence[int],
             calls: Sequence[tuple[Any, ...]], desc: str,
             progress: bool | None) -> Iterator[tuple[int, Any]]:
    """``(todo[k], result)`` of each call's task as it finishes (the tasks still in flight are
    cancelled when this is closed or fails)."""
    if not calls:
        return
    tasks = engine.run(fn, calls, desc=desc, progress=progress)
    with contextlib.closing(tasks):
        for k, result in tasks:
            yield todo[k], result
            _signals.stage("ray-result")


def render_views(
    requests: Sequence[RenderKey],
    cache_dir: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    engine: Engine | None = None,
    force: bool = False,
    progress: bool | None = None,
) -> list[GBuffer]:
    """Every request through the cache, in order: reused when the cache holds it, else
    rendered here (``engine=None``) or as one Ray task each, stored as each one finishes. A
    view with a sparse store (a pixel budget's) is completed: only its pixels without AO are
    traced. ``cache_dir`` is one folder, or one per request. Returns the G-buffers; each
    ``meta`` has ``cached`` and ``node``."""
    from . import _mitsuba, groundtruth
    from ._gbuffer import GBuffer
    from .exr import read_exr

    dirs = _dirs(cache_dir, len(requests))
    out: list[Any] = [None] * len(requests)
    todo = []
    for i, (r, d) in enumerate(zip(requests, dirs, strict=True)):
        hit = None if force else groundtruth.load_cached(r, d)
        if hit is not None:
            hit.meta["cached"] = True
            out[i] = hit
        else:
            todo.append(i)
    if not todo:
        return out
    if engine is None:
        _signals.stage("render")
        for i in todo:
            out[i] = groundtruth.render_cached(requests[i], dirs[i], force=force,
                                               progress=progress)
        return out
    variant = _mitsuba.variant()
    for i in [] if force else todo:
        out[i] = groundtruth.load_sparse(requests[i], dirs[i])
    whole = [i for i in todo if out[i] is None]
    for i, (exr, meta) in _results(engine, _render_task, whole,
                                   [(requests[i], variant) for i in whole],
                                   "ground truth (Ray)", progress):
        r, d = requests[i], dirs[i]
        side = groundtruth.store(exr, meta, r.scene, r.view, d)
        exr_path, _ = groundtruth.cache_paths(r.scene, r.view, d)
        out[i] = GBuffer.from_channels(read_exr(exr_path), {**side, "cached": False})
    grow = [i for i in todo if i not in whole]
    _trace_missing(engine, variant, requests, dirs, out,
                   {i: groundtruth.missing_ao(out[i]) for i in grow}, (), progress)
    return out


def _trace_missing(engine: Engine, variant: str, requests: Sequence[RenderKey],
                   dirs: Sequence[Any], gbs: list[Any], missing: dict[int, np.ndarray],
                   rendered: Sequence[int], progress: bool | None) -> None:
    """AO at ``missing[i]`` for each G-buffer ``gbs[i]`` as one Ray task each, added to the
    view's store as each finishes (``fit.groundtruth.keep_traced``); ``rendered``: the views
    whose G-buffer this run rendered (their seconds add up)."""
    from . import groundtruth

    todo = [i for i, m in missing.items() if len(m)]
    for i, (traced, node, seconds) in _results(engine, _trace_task, todo,
                                               [(requests[i], variant, missing[i])
                                                for i in todo], "AO (Ray)", progress):
        gb = gbs[i]
        before = gb.meta["render_seconds"] if i in rendered else 0.0
        gb.meta.update(node=node, render_seconds=round(before + seconds, 3))
        groundtruth.keep_traced(gb, requests[i], dirs[i], fresh=False, traced=traced)
    for i in missing:
        if i not in todo:  # nothing to trace: the view is what the cache held
            gbs[i].meta.setdefault("ao_traced", 0)
            gbs[i].meta.setdefault("cached", True)


def render_samples(
    requests: Sequence[RenderKey],
    cache_dir: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    budget: PixelBudget,
    *,
    engine: Engine | None = None,
    force: bool = False,
    progress: bool | None = None,
) -> list[tuple[GBuffer, PixelSample]]:
    """Every request under a pixel ``budget`` (``fit.groundtruth.PixelBudget``) through the
    cache, in order: ``fit.groundtruth.render_sample`` of each, here (``engine=None``) or with
    its renders as Ray tasks: one per view whose G-buffer the cache lacks, then one per view
    whose sample has pixels without AO (those pixels alone). The driver stores each result as
    it finishes, so the caches, samples and AO are the ones the in-process round gives.
    Returns ``(G-buffer, sample)`` per request; each ``meta`` has ``cached``, ``node`` and
    ``ao_traced``."""
    from . import _mitsuba, groundtruth

    dirs = _dirs(cache_dir, len(requests))
    pairs = list(zip(requests, dirs, strict=True))
    if engine is None:
        _signals.stage("render")
        return [groundtruth.render_sample(r, d, budget, force=force, progress=progress)
                for r, d in pairs]
    variant = _mitsuba.variant()
    gbs = [None if force else groundtruth.load_render(r, d) for r, d in pairs]
    rendered = [i for i, gb in enumerate(gbs) if gb is None]
    for i, gb in _results(engine, _gbuffer_task, rendered,
                          [(requests[i], variant) for i in rendered], "G-buffers (Ray)",
                          progress):
        gbs[i] = groundtruth.keep_traced(gb, requests[i], dirs[i], fresh=True)
    samples = [budget.draw(r, gb) for r, gb in zip(requests, gbs, strict=True)]
    missing = {i: groundtruth.missing_ao(gb, s)
               for i, (gb, s) in enumerate(zip(gbs, samples, strict=True))}
    _trace_missing(engine, variant, requests, dirs, gbs, missing, rendered, progress)
    return list(zip(gbs, samples, strict=True))


# ----------------------------------------------------------------------------------- fits
def _fit_task(group: list[list[Any]], kernel_scales: list[Any], kwargs: dict[str, Any]):
    from .solve import fit_many

    return fit_many(group, kernel_scales, **kwargs)


def fit_groups(problems: Sequence[Sequence[Any]]) -> list[list[int]]:
    """The problem indices solved together, as ``fit.solve.fit_many`` groups them in process:
    all under one vmap when their shapes and effects agree, otherwise one by one."""
    from .objective import stackable

    if len(problems) > 1 and not stackable(problems):
        return [[i] for i in range(len(problems))]
    return [list(range(len(problems)))]


def fit_many_on(engine: Engine) -> Callable[..., list[Any]]:
    """``fit.solve.fit_many`` with one Ray task per vmapped group (the same groups, so the same
    numbers as in process)."""

    def solve(problems, kernel_scales, *, progress=None, **kwargs):
        problems = [list(p) for p in problems]
        groups = fit_groups(problems)
        calls = [([problems[i] for i in g], list(kernel_scales), {**kwargs, "progress": False})
                 for g in groups]
        out: list[Any] = [None] * len(problems)
        tasks = engine.run(_fit_task, calls, desc="fits (Ray)", progress=progress)
        with contextlib.closing(tasks):
            for k, results in tasks:
                for i, r in zip(groups[k], results, strict=True):
                    out[i] = r
        return out

    return solve
