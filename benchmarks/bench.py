"""Time and memory of hdao-diff against the plain reference; writes docs/benchmarks.md.

    python -m benchmarks.bench            # the full table (about 20 minutes on 2 cores)
    python -m benchmarks.bench --quick    # small sizes, a few minutes

The native kernel, the compiled (framework) path and the plain reference, side by side. Every
case runs in a worker process (`--worker ...`) so that torch and JAX never share the CPU:
- torch times: one process; warm up (which compiles) first, then the median of timed calls,
  round-robin over the cases of one (size, quality), so ratios inside it see the same load;
- torch memory: one process per (implementation, size), with MALLOC_MMAP_THRESHOLD_ fixed so
  that glibc hands freed buffers back; before each measured call the high-water mark is reset
  (5 -> /proc/self/clear_refs) and the extra peak is VmHWM - VmRSS across that call. (The
  threshold slows allocation, which is why times come from the other process.)
- JAX: times, plus XLA's own account of the extra memory (`temp_size_in_bytes`) per compiled
  function, and Levenberg-Marquardt steps per second (optimistix) at 256x256 quality 4;
- first calls: one process per case at the reference size (the first call after the imports
  against the median of the next three), after the others, so torch.compile's on-disk cache is
  what a user's second process finds;
- a measured bound: torch.exp over the soft kernel's exponentials alone, timed with each group.
All cases use kernel_scale (1, 1) (the 1024x768 footprint at every size), float32, no normals.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REJECT, ACCEPT, INTENSITY, TEMPERATURE = 0.07, 0.00312, 2.14, 0.1
KS = (1.0, 1.0)
FULL = {
    "sizes": [(256, 256, 1), (256, 256, 4), (1024, 768, 1), (1024, 768, 2), (1024, 768, 3),
              (1024, 768, 4), (1920, 1080, 1), (1920, 1080, 4)],
    "ref": (1024, 768),
    "lm": (256, 256),
}
QUICK = {
    "sizes": [(128, 128, 1), (128, 128, 4), (256, 192, 1), (256, 192, 4)],
    "ref": (256, 192),
    "lm": (96, 96),
}
ROOT = Path(__file__).resolve().parent.parent


def scene(w: int, h: int):
    """Smooth random waves plus noise around Z = 2 (many valleys inside the default radii)."""
    import numpy as np

    rng = np.random.default_rng(0)
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.full((h, w), 2.0)
    for _ in range(4):
        kx, ky = rng.uniform(-0.8, 0.8, size=2)
        z += 0.15 / 4 * np.sin(kx * cols + ky * rows + rng.uniform(0, 2 * np.pi))
    z += 0.03 * rng.standard_normal((h, w))
    return z.astype(np.float32)


#: The library's kernels (`HDAO_KERNEL` values) and the benchmark's own plain reference.
KERNELS = ("native", "compiled")


def _cases(cfg):
    """(impl, mode, pass, w, h, q): the native and compiled kernels everywhere; the plain
    reference at the reference size and quality 4 only (its unrolled JAX backward alone takes
    minutes to compile)."""
    out = []
    for w, h, q in cfg["sizes"]:
        impls = (*KERNELS, "plain") if (w, h) == cfg["ref"] and q == 4 else KERNELS
        for impl in impls:
            for mode in ("hard", "soft"):
                for pas in ("forward", "forward+backward") if mode == "soft" else ("forward",):
                    out.append((impl, mode, pas, w, h, q))
    # torch only: the plain reference with subnormals flushed to zero, which shows how much of
    # the kernels' speed-up is their subnormal-free arithmetic (XLA flushes them itself)
    w, h = cfg["ref"]
    out += [("plain-ftz", "soft", pas, w, h, 4) for pas in ("forward", "forward+backward")]
    return out


def _groups(cfg):
    """The cases by (w, h, q): each group is timed round-robin, so that the ratios inside it
    (native vs compiled vs plain, backward vs forward, hard vs soft) see the same load on a
    shared machine."""
    groups: dict[tuple, list] = {}
    for case in _cases(cfg):
        groups.setdefault(case[3:], []).append(case)
    return groups


def _round_robin(fns, budget_s=8.0, rounds=5, per_case_s=0.3):
    """Median seconds per function over interleaved rounds (warm-up done by the caller). In
    each round a fast function runs several times (about per_case_s in all), so that its
    median does not rest on the two or three rounds that the slowest case leaves time for."""
    ts = {k: [] for k in fns}
    reps = dict.fromkeys(fns, 1)
    t_end = time.perf_counter() + budget_s
    for i in range(rounds):
        if i >= 2 and time.perf_counter() > t_end:
            break
        for k, fn in fns.items():
            for _ in range(reps[k]):
                t0 = time.perf_counter()
                fn()
                ts[k].append(time.perf_counter() - t0)
            reps[k] = max(1, min(20, int(per_case_s / max(ts[k][-1], 1e-6))))
    return {k: statistics.median(v) for k, v in ts.items()}


# --- torch -----------------------------------------------------------------------------------


def _torch_call(impl, mode, pas, w, h, q):
    """A no-argument function running one case, with its inputs allocated now."""
    import torch

    import hdao_diff.torch as hdt
    from hdao_diff.pattern import recipe

    from . import _plain

    if impl == "exp-bound":  # the soft kernel's exponentials alone: 16 per gather and pixel,
        # through the kernel's own vectorised exp on one thread, in chunks that stay in cache
        import numpy as np

        from hdao_diff import _native

        exp = _native.load().hdao_exp_f32
        n, chunk = 16 * recipe(q, KS).n_gathers * w * h, 1 << 16
        x = np.random.default_rng(0).uniform(-30.0, 0.0, chunk).astype(np.float32)
        y = np.empty_like(x)

        def bound():
            for _ in range(-(-n // chunk)):
                exp(x.ctypes.data, y.ctypes.data, chunk)
            return y

        return bound
    z = torch.from_numpy(scene(w, h))[None, None]
    grad = pas == "forward+backward"
    t = TEMPERATURE if mode == "soft" else None

    def run():
        return plain() if impl.startswith("plain") else kernel()

    def kernel():
        return call(lambda zz, ps: hdt.hdao(zz, *ps, quality=q, kernel_scale=KS, temperature=t,
                                            kernel=impl))

    def plain():
        return call(lambda zz, ps: _plain.torch_hdao(zz, *ps, q, KS, t))

    def call(fn):
        zz = z.clone().requires_grad_(grad)
        ps = [torch.tensor(v, requires_grad=grad) for v in (REJECT, ACCEPT, INTENSITY)]
        with torch.set_grad_enabled(grad):
            ao = fn(zz, ps)
            if grad:
                return torch.autograd.grad(ao.sum(), [zz, *ps])
            return ao

    return run


def worker_torch_time(cfg, ftz=False):
    """Times of the torch cases; with ftz, only the plain reference with subnormals flushed to
    zero, in a process of its own: torch.set_flush_denormal reaches the worker threads only
    when it is set before they start."""
    if ftz:
        import torch

        torch.set_flush_denormal(True)
    for cases in _groups(cfg).values():
        runs, first = {}, {}
        if not ftz:  # the measured bound, timed with the cases it bounds
            cases = [*cases, ("exp-bound", "soft", "forward", *cases[0][3:])]
        for case in (c for c in cases if (c[0] == "plain-ftz") == ftz):
            runs[case] = _torch_call(*case)
            t0 = time.perf_counter()
            runs[case]()  # warm-up: compiles (torch.compile), touches the allocator
            first[case] = time.perf_counter() - t0
        for case, s in _round_robin(runs).items():
            print(json.dumps({"case": case, "ms": 1e3 * s, "first_ms": 1e3 * first[case]}),
                  flush=True)


def _fresh_cases(cfg):
    """The cases timed in a fresh process each: the kernels at the reference size, quality 4."""
    w, h = cfg["ref"]
    out = [c for c in _cases(cfg) if c[0] in KERNELS and c[3:] == (w, h, 4)]
    return out + [(impl, "soft", "jacfwd (3 params)", w, h, 4) for impl in KERNELS]


def worker_first(backend, case):
    """One case in this fresh process: the first call after the imports (torch: including any
    torch.compile; JAX: tracing and compiling under jit) and the median of the next three."""
    impl, mode, pas, w, h, q = case
    if backend == "torch":
        run = _torch_call(*case)
    else:
        import jax

        fns, args = _jax_fns(impl, mode, q, w, h)
        f = jax.jit(fns[pas])

        def run():
            return jax.block_until_ready(f(*args))

    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    nxt = []
    for _ in range(3):
        t0 = time.perf_counter()
        run()
        nxt.append(time.perf_counter() - t0)
    print(json.dumps({"case": case, "first_ms": 1e3 * first,
                      "next_ms": 1e3 * statistics.median(nxt)}), flush=True)


def _status_kb(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def worker_torch_mem(cfg, impl, w, h):
    import gc

    for case in _cases(cfg):
        if case[0] != impl or case[3:5] != (w, h):
            continue
        run = _torch_call(*case)
        run()
        run()
        gc.collect()
        Path("/proc/self/clear_refs").write_text("5")
        rss = _status_kb("VmRSS")
        out = run()
        hwm = _status_kb("VmHWM")
        del out
        print(json.dumps({"case": case, "extra_bytes": 1024 * (hwm - rss)}), flush=True)


# --- JAX -------------------------------------------------------------------------------------


def _jax_fns(impl, mode, q, w, h):
    import jax
    import jax.numpy as jnp

    import hdao_diff.jax as hdj

    from . import _plain

    t = TEMPERATURE if mode == "soft" else None

    def f(z, p):
        if impl in KERNELS:
            return hdj.hdao(z, p[0], p[1], p[2], quality=q, kernel_scale=KS, temperature=t,
                            kernel=impl)
        return _plain.jax_hdao(z, p[0], p[1], p[2], q, KS, t)

    fns = {"forward": f}
    if mode == "soft":
        fns["forward+backward"] = jax.grad(lambda z, p: f(z, p).sum(), argnums=(0, 1))
        fns["jacfwd (3 params)"] = lambda z, p: jax.jacfwd(f, argnums=1)(z, p)
    z = jnp.asarray(scene(w, h))
    p = jnp.asarray([REJECT, ACCEPT, INTENSITY], dtype=jnp.float32)
    return fns, (z, p)


def worker_jax(cfg):
    import jax

    for cases in _groups(cfg).values():
        runs, info = {}, {}
        for impl, mode, _, w, h, q in cases:
            if _ == "forward+backward" or impl == "plain-ftz":
                continue  # one entry per (impl, mode): all its passes below; ftz: torch only
            fns, args = _jax_fns(impl, mode, q, w, h)
            for pas, fn in fns.items():
                t0 = time.perf_counter()
                compiled = jax.jit(fn).lower(*args).compile()
                case = (impl, mode, pas, w, h, q)
                info[case] = {"first_ms": 1e3 * (time.perf_counter() - t0),
                              "extra_bytes": compiled.memory_analysis().temp_size_in_bytes}
                runs[case] = lambda c=compiled, a=args: jax.block_until_ready(c(*a))
                runs[case]()  # warm-up
        for case, s in _round_robin(runs).items():
            print(json.dumps({"case": case, "ms": 1e3 * s, **info[case]}), flush=True)
    print(json.dumps({"lm": lm_rate(*cfg["lm"])}), flush=True)


def lm_rate(w, h, steps=10):
    """Levenberg-Marquardt steps per second: residual = soft hdao(z; exp(u)) - target."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    import hdao_diff.jax as hdj

    z = jnp.asarray(scene(w, h))

    def ao(u):
        return hdj.hdao(z, *jnp.exp(u), quality=4, kernel_scale=KS, temperature=TEMPERATURE)

    target = ao(jnp.log(jnp.asarray([REJECT, ACCEPT, INTENSITY])))
    y0 = jnp.log(jnp.asarray([0.05, 0.005, 1.5]))

    @jax.jit
    def solve(y0):
        sol = optx.least_squares(lambda u, _: ao(u) - target,
                                 optx.LevenbergMarquardt(rtol=1e-9, atol=1e-9), y0,
                                 max_steps=steps, throw=False)
        return sol.value, sol.stats["num_steps"]

    jax.block_until_ready(solve(y0))
    t0 = time.perf_counter()
    _, n = jax.block_until_ready(solve(y0))
    dt = time.perf_counter() - t0
    return {"size": [w, h], "steps": int(n), "s": dt, "steps_per_s": int(n) / dt}


# --- orchestration and the table -------------------------------------------------------------


def _worker(args, env=None):
    cmd = [sys.executable, "-m", "benchmarks.bench", *args]
    res = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **(env or {})},
                         capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"worker {' '.join(args)} failed ({res.returncode}):\n"
                           f"{res.stderr[-4000:]}")
    return [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]


def _machine():
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import jax
    import torch

    return (f"{cpu}, {os.cpu_count()} cores, Linux {platform.release()}; torch {torch.__version__}"
            f", jax {jax.__version__}; shared with other jobs (times are noisy, ratios come from "
            f"one run)")


def collect(cfg):
    cache = tempfile.mkdtemp(prefix="hdao-inductor-")  # cold compile times in the time worker
    env = {"TORCHINDUCTOR_CACHE_DIR": cache}
    rows: dict[tuple, dict] = {}
    t0 = time.perf_counter()
    quick = ["--quick"] if cfg is QUICK else []
    for extra in ([], ["--ftz"]):
        for r in _worker(["--worker", "torch-time", *extra, *quick], env):
            rows[("torch", *r["case"])] = {"ms": r["ms"], "first_ms": r["first_ms"]}
    print(f"torch times: {time.perf_counter() - t0:.0f} s", flush=True)
    groups = sorted({(c[0], c[3], c[4]) for c in _cases(cfg) if c[0] != "plain-ftz"})
    for impl, w, h in groups:
        args = ["--worker", "torch-mem", "--impl", impl, "--size", f"{w}x{h}"]
        mem_env = {**env, "MALLOC_MMAP_THRESHOLD_": "65536"}
        for r in _worker(args + (["--quick"] if cfg is QUICK else []), mem_env):
            rows[("torch", *r["case"])]["extra_bytes"] = r["extra_bytes"]
    print(f"torch memory: {time.perf_counter() - t0:.0f} s", flush=True)
    lm = None
    for r in _worker(["--worker", "jax"] + (["--quick"] if cfg is QUICK else [])):
        if "lm" in r:
            lm = r["lm"]
        else:
            rows[("jax", *r["case"])] = r
    print(f"jax: {time.perf_counter() - t0:.0f} s", flush=True)
    for case in _fresh_cases(cfg):
        for be in ("torch", "jax"):
            if be == "torch" and case[2].startswith("jacfwd"):
                continue
            for r in _worker(["--worker", "first", "--backend", be, "--case", json.dumps(case)],
                             env):
                rows.setdefault((be, *r["case"]), {}).update(
                    fresh_first_ms=r["first_ms"], fresh_next_ms=r["next_ms"])
    print(f"first calls in fresh processes: {time.perf_counter() - t0:.0f} s", flush=True)
    return rows, lm


def _fmt_mb(b):
    return "" if b is None else f"{b / 2**20:.0f}"


_ORDER = (*KERNELS, "plain", "plain-ftz", "exp-bound")


def render(rows, lm, cfg, wall_s):
    rw, rh = cfg["ref"]
    lines = [
        "# Benchmarks",
        "",
        f"Generated by `python -m benchmarks.bench{' --quick' if cfg is QUICK else ''}` "
        f"({wall_s / 60:.1f} min). Machine: {_machine()}.",
        "",
        "float32, kernel_scale (1, 1), no normals, soft temperature 0.1. `native`: the C++ "
        "kernel (`kernel='native'`, what CPU inputs run by default); `compiled`: the framework "
        "path (torch: the fused per-gather functions under inductor; JAX: the scan under XLA); "
        "`plain`: the benchmark's plain reference. `forward+backward`: gradients w.r.t. depth "
        "and the 3 parameters (JAX: `jax.grad`); `jacfwd`: the forward-mode Jacobian w.r.t. "
        "the 3 parameters. Hard mode's valley tests have no derivatives, so only its forward is "
        f"timed. `speed-up` = plain reference time / this time (plain runs at {rw}x{rh} only). "
        "`extra MB`: torch VmHWM - VmRSS across the call; JAX XLA's temp_size_in_bytes (the "
        "native kernel's own buffers are not XLA's). `warm-up ms`: the first call in the timing "
        "process (torch: includes torch.compile; JAX: lower+compile). `fresh first ms`: the "
        "first call after the imports in a process of its own (torch.compile's on-disk cache "
        "as a second process finds it; JAX: tracing and compiling under jit), and `first / "
        "next`: that over the median of the next three calls. `exp-bound`: the native kernel's "
        "own vectorised exp on one thread over as many values as the soft kernel's "
        "exponentials (16 per gather and pixel), in chunks that stay in cache, for scale. The "
        "plain JAX reference is the loop unrolled under jit: slower than a hand-written plain "
        "XLA version would be, so its JAX speed-ups flatter the kernels; compare the absolute "
        "ms. "
        "`plain-ftz` (torch only): the plain reference with subnormals flushed to zero "
        "(torch.set_flush_denormal(True), in its own process), for scale: part of the kernels' "
        "speed-up is that they never form a subnormal number.",
        "",
        "| backend | impl | mode | pass | size | quality | median ms | speed-up | extra MB "
        "| warm-up ms | fresh first ms | first / next |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted((k for k in rows if "ms" in rows[k]),
                      key=lambda k: (k[0], _ORDER.index(k[1]), k[2], k[3], k[4] * k[5], k[6])):
        be, impl, mode, pas, w, h, q = key
        r = rows[key]
        plain = rows.get((be, "plain", mode, pas, w, h, q))
        sp = f"{plain['ms'] / r['ms']:.1f}x" if plain and impl in KERNELS else ""
        fresh = ratio = ""
        if "fresh_first_ms" in r:
            fresh = f"{r['fresh_first_ms']:.0f}"
            ratio = f"{r['fresh_first_ms'] / r['fresh_next_ms']:.1f}"
        warm = f"{r['first_ms']:.0f}" if "first_ms" in r else ""
        lines.append(f"| {be} | {impl} | {mode} | {pas} | {w}x{h} | {q} | {r['ms']:.1f} | {sp} | "
                     f"{_fmt_mb(r.get('extra_bytes'))} | {warm} | {fresh} | {ratio} |")
    lines += ["", f"## Targets (at {rw}x{rh}, quality 4)", ""]
    lines += [f"- {t}" for t in targets(rows, lm, cfg)]
    return "\n".join(lines) + "\n"


def targets(rows, lm, cfg):
    w, h = cfg["ref"]
    budget = 50 * w * h * 4

    def row(be, impl, mode, pas):
        return rows.get((be, impl, mode, pas, w, h, 4), {})

    def ms(be, impl, mode, pas):
        return row(be, impl, mode, pas).get("ms", float("nan"))

    def mem(be, impl, mode, pas):
        return row(be, impl, mode, pas).get("extra_bytes", float("nan"))

    def line(what, value, ok, target):
        return f"{what}: {value} (target {target}) {'**met**' if ok else '**NOT met**'}"

    out = []
    bound = ms("torch", "exp-bound", "soft", "forward")
    for be in ("torch", "jax"):
        fwd = ms(be, "native", "soft", "forward")
        nc = fwd / ms(be, "compiled", "soft", "forward")
        out.append(line(f"{be} native / compiled soft forward", f"{nc:.2f}", nc <= 0.5,
                        "<= 0.5"))
        hd = ms(be, "native", "hard", "forward") / fwd
        out.append(line(f"{be} native hard / soft forward", f"{hd:.2f}", hd <= 0.2, "<= 0.2"))
        sp = ms(be, "plain", "soft", "forward") / fwd
        need = 4.0 if be == "torch" else 1.0
        out.append(line(f"{be} native soft forward speed-up over the plain reference",
                        f"{sp:.1f}x", sp >= need, f">= {need:g}x"))
        if be == "torch":
            ftz = ms(be, "plain-ftz", "soft", "forward") / fwd
            out.append(f"(for scale: over the plain reference with subnormals flushed to zero, "
                       f"torch.set_flush_denormal(True), timed in a process of its own: "
                       f"{ftz:.1f}x; the soft forward's exponentials alone, on one thread: "
                       f"{bound:.1f} ms, {bound / os.cpu_count():.1f} ms over the "
                       f"{os.cpu_count()} cores, against the native {fwd:.1f} ms)")
        for impl in KERNELS:
            f0 = ms(be, impl, "soft", "forward")
            fb = ms(be, impl, "soft", "forward+backward") / f0
            what = "jax.grad (depth and parameters)" if be == "jax" else "forward+backward"
            out.append(line(f"{be} {impl} {what} / forward", f"{fb:.2f}", fb <= 3, "<= 3"))
            if be == "jax":
                jf = ms(be, impl, "soft", "jacfwd (3 params)") / f0
                out.append(line(f"jax {impl} jacfwd (3 params) / forward", f"{jf:.2f}", jf <= 4,
                                "<= 4"))
        first = "forward+backward" if be == "torch" else "forward"
        for impl in KERNELS:
            r = row(be, impl, "soft", first)
            if "fresh_first_ms" in r:
                fr = r["fresh_first_ms"] / r["fresh_next_ms"]
                out.append(line(f"{be} {impl} soft {first}: first call in a fresh process / "
                                "median of the next three", f"{fr:.1f}", fr <= 3, "<= 3"))
        m = mem(be, "native", "soft", "forward+backward")
        mp = mem(be, "plain", "soft", "forward+backward")
        out.append(line(f"{be} native forward+backward extra peak memory",
                        f"{m / 2**20:.0f} MB (plain: {mp / 2**20:.0f} MB)", m <= budget,
                        f"<= 50*H*W*4 = {budget / 2**20:.0f} MB"))
    if lm:
        out.append(line(f"Levenberg-Marquardt steps/s at {lm['size'][0]}x{lm['size'][1]} q4 "
                        f"(jax, float32, {lm['steps']} steps)", f"{lm['steps_per_s']:.1f}",
                        lm["steps_per_s"] >= 5, ">= 5"))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    ap.add_argument("--worker", choices=["torch-time", "torch-mem", "jax", "first"],
                    help=argparse.SUPPRESS)
    ap.add_argument("--backend", help=argparse.SUPPRESS)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--impl", help=argparse.SUPPRESS)
    ap.add_argument("--size", help=argparse.SUPPRESS)
    ap.add_argument("--ftz", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    cfg = QUICK if a.quick else FULL
    if a.worker == "torch-time":
        return worker_torch_time(cfg, ftz=a.ftz)
    if a.worker == "torch-mem":
        w, h = (int(v) for v in a.size.split("x"))
        return worker_torch_mem(cfg, a.impl, w, h)
    if a.worker == "jax":
        return worker_jax(cfg)
    if a.worker == "first":
        return worker_first(a.backend, tuple(json.loads(a.case)))
    t0 = time.perf_counter()
    rows, lm = collect(cfg)
    text = render(rows, lm, cfg, time.perf_counter() - t0)
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
