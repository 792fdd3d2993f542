"""Which kernel runs a call: native (the C++ library), compiled (the framework's compiler) or plain.

Framework-free. The choice is the per-call `kernel=` argument, else `HDAO_KERNEL`, else "auto":
- "native": the library's CPU kernel (forward, JVP and VJP over raw pointers), no compiler;
- "compiled": the framework path (torch: the fused per-gather functions, inductor on large
  images; JAX: the scan with its hand-written JVP under XLA), also what runs on CUDA;
- "plain": the shared kernel's plain loop under the framework's autodiff (the definition);
- "auto": native for CPU inputs when the library loaded, else compiled.
`kernel_info()` says which runs and why.
"""

from __future__ import annotations

import os
from typing import Any

from . import _native
from ._errors import ParameterError
from ._native import NativeError

KERNELS: tuple[str, ...] = ("auto", "native", "compiled", "plain")
ENV = "HDAO_KERNEL"


class KernelUnavailableError(NativeError):
    """The native kernel was asked for but cannot run (library absent, or not a CPU input)."""


def requested(kernel: str | None = None) -> tuple[str, str]:
    """(the requested kernel, where the request came from)."""
    if kernel is not None:
        if kernel not in KERNELS:
            raise ParameterError(f"kernel: expected one of {', '.join(KERNELS)}; got {kernel!r}")
        return kernel, "the kernel= argument"
    env = os.environ.get(ENV, "").strip().lower()
    if not env:
        return "auto", "the default (HDAO_KERNEL unset)"
    if env not in KERNELS:
        raise ParameterError(f"{ENV}: expected one of {', '.join(KERNELS)}; got "
                             f"{os.environ[ENV]!r}")
    return env, f"{ENV}={env}"


_loaded: list = []  # [(library, None) or (None, why)]: loaded once, never built


def _load() -> tuple[Any, str | None]:
    """(the loaded library, None) or (None, why it did not load). A plain global rather than a
    functools cache, so that torch.compile traces the choice without a graph break."""
    if not _loaded:
        try:
            _loaded.append((_native.load(), None))
        except ParameterError:  # HDAO_NUM_THREADS / HDAO_ISA invalid: the user's to fix
            raise
        except Exception as exc:  # an absent or unloadable extension: the compiled path runs
            _loaded.append((None, f"{type(exc).__name__}: {exc}"))
    return _loaded[0]


def native_library(required: bool = False):
    """The native library (a ctypes.CDLL), or None when absent (required: raise instead)."""
    lib, why = _load()
    if lib is None and required:
        raise KernelUnavailableError(f"the native kernel is not available ({why}); reinstall "
                                     "with `pip install -e .` to build it, or choose "
                                     "kernel='compiled'")
    return lib


def choose(kernel: str | None, device: str) -> str:
    """The kernel ("native", "compiled" or "plain") for a call on `device` ("cpu", "cuda")."""
    want, source = requested(kernel)
    if want == "native":
        if device != "cpu":
            raise KernelUnavailableError(f"kernel 'native' ({source}) runs on CPU only; the "
                                         f"input is on {device}")
        native_library(required=True)
        return "native"
    if want == "auto":
        return "native" if device == "cpu" and native_library() is not None else "compiled"
    return want


def native_status() -> dict[str, Any]:
    """Whether the library loaded, from where, its SIMD code path and default thread count."""
    try:
        lib, why = _load()
    except ParameterError as exc:
        return {"loaded": False, "reason": f"ParameterError: {exc}", "invalid_environment": True}
    if lib is None:
        return {"loaded": False, "reason": why}
    return {
        "loaded": True,
        "path": getattr(lib, "_name", None),
        "isa": lib.hdao_isa().decode(),
        "threads": int(lib.hdao_default_threads()),
        "xla_ffi": hasattr(lib, "hdao_ffi_forward_f32"),  # the JAX binding's handlers
        "scratch_kept_bytes": int(lib.hdao_scratch_kept()),
        "threads_from": ("HDAO_NUM_THREADS" if os.environ.get("HDAO_NUM_THREADS")
                         else "the machine's cores (torch calls pass torch.get_num_threads())"),
    }


def release_native_scratch() -> None:
    """Free the scratch memory the native kernel keeps between calls (large blocks of its
    recent calls, reused by calls of a similar size: at most 16 blocks, 2 GiB;
    ``kernel_info()["native"]["scratch_kept_bytes"]`` says how much). A no-op when the library
    did not load."""
    try:
        lib, _ = _load()
    except ParameterError:
        return
    if lib is not None:
        lib.hdao_scratch_release()


def kernel_info(kernel: str | None = None) -> dict[str, Any]:
    """Which kernel runs a CPU call and a CUDA call, and why.

    Keys: "cpu" and "cuda" (the kernel each would run, or an error message), "requested" and
    "source" (the kernel= argument, HDAO_KERNEL or the default), "why" (a sentence) and
    "native" (`native_status()`: loaded?, path, ISA, threads, or the reason it did not load).
    """
    want, source = requested(kernel)
    info: dict[str, Any] = {"requested": want, "source": source}
    for device in ("cpu", "cuda"):
        try:
            info[device] = choose(want, device)
        except (KernelUnavailableError, ParameterError) as exc:
            info[device] = f"error: {exc}"
    status = native_status()
    info["native"] = status
    if status.get("invalid_environment") and want in ("auto", "native"):
        why = f"CPU calls raise {status['reason']}"
    elif want == "auto":
        if status["loaded"]:
            why = (f"auto: CPU inputs run the native kernel ({status['isa']}, "
                   f"{status['threads']} threads by default); CUDA inputs the compiled path")
        else:
            why = (f"auto: the native library did not load ({status['reason']}), so every "
                   "input runs the compiled path")
    else:
        why = f"{want} requested by {source}"
    info["why"] = why
    return info
