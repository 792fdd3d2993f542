"""Mitsuba 3 set-up: pick a usable libLLVM before the first ``import mitsuba``, then a variant.

Dr.Jit's LLVM backend loads whatever ``libLLVM`` it finds first. On machines with several
LLVM versions installed an old one (14, 15) can be picked and then aborts the whole process
on the first mesh intersection. :func:`configure_llvm` therefore points ``DRJIT_LIBLLVM_PATH``
at a known-good library (LLVM 19 first) when the variable is unset or names a missing file, and
:func:`mitsuba` selects ``llvm_ad_rgb`` (vectorised) or, without a usable libLLVM,
``scalar_rgb`` with a :class:`MitsubaFallbackWarning`.

Every process that renders must go through :func:`mitsuba` (``fit.groundtruth`` does) rather
than importing ``mitsuba`` itself first.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import warnings
from types import ModuleType

__all__ = [
    "LLVM_ENV",
    "MitsubaFallbackWarning",
    "configure_llvm",
    "find_libllvm",
    "mitsuba",
    "variant",
]

LLVM_ENV = "DRJIT_LIBLLVM_PATH"

#: Preferred variants, best first.
VECTOR_VARIANT = "llvm_ad_rgb"
SCALAR_VARIANT = "scalar_rgb"

#: The oldest LLVM major version that Dr.Jit 1.x runs meshes with (14 and 15 abort).
MIN_LLVM_MAJOR = 16

_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)

_variant: str | None = None


class MitsubaFallbackWarning(RuntimeWarning):
    """Mitsuba runs in the (slow, per-ray) scalar variant because no usable libLLVM was found."""


def _llvm_major(path: str) -> int | None:
    name = os.path.basename(path)
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", name)
    if m is None:
        m = re.search(r"llvm[-@]?(\d+)", path)
    return int(m.group(1)) if m else None


def find_libllvm() -> str | None:
    """Path of the newest installed libLLVM with major version >= 16, or None.

    ``/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1`` (Debian's ``libllvm19``) is tried first.
    """
    preferred = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
    if os.path.isfile(preferred):
        return preferred
    found: list[tuple[int, str]] = []
    for d in _LIB_DIRS:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(
            os.path.join(d, "libLLVM*.dylib")
        ):
            major = _llvm_major(path)
            if major is not None and major >= MIN_LLVM_MAJOR and os.path.isfile(path):
                found.append((major, path))
    if not found:
        return None
    found.sort(key=lambda t: (t[0], -len(t[1])), reverse=True)
    return found[0][1]


def configure_llvm() -> str | None:
    """Set ``DRJIT_LIBLLVM_PATH`` unless it already names an existing file; return the path used.

    Must run before ``mitsuba``/``drjit`` are imported; afterwards it has no effect on the
    running process (a warning-free no-op that still reports the variable).
    """
    current = os.environ.get(LLVM_ENV)
    if current and os.path.isfile(current):
        return current
    path = find_libllvm()
    if path is not None:
        os.environ[LLVM_ENV] = path
    elif current:
        # A stale path would make Dr.Jit fail later with a less clear message.
        del os.environ[LLVM_ENV]
    return path


def mitsuba() -> ModuleType:
    """The ``mitsuba`` module with a variant set: ``llvm_ad_rgb``, else ``scalar_rgb``.

    Idempotent. If some other code already set a variant, that variant is kept when it is one of
    the two supported here.
    """
    global _variant
    if _variant is not None:
        import mitsuba as mi

        return mi

    already_loaded = "drjit" in sys.modules
    llvm = configure_llvm() if not already_loaded else os.environ.get(LLVM_ENV)
    import mitsuba as mi

    current = mi.variant()
    if current in (VECTOR_VARIANT, SCALAR_VARIANT):
        _variant = current
        return mi
    chosen = SCALAR_VARIANT
    if llvm is not None and VECTOR_VARIANT in mi.variants():
        try:
            mi.set_variant(VECTOR_VARIANT)
            chosen = VECTOR_VARIANT
        except Exception as exc:  # any failure means: no usable LLVM backend
            reason = f"{VECTOR_VARIANT} failed to initialise ({exc})"
        else:
            reason = ""
    else:
        reason = (
            f"no libLLVM >= {MIN_LLVM_MAJOR} found (install libllvm19 or set {LLVM_ENV})"
            if llvm is None
            else f"Mitsuba build has no {VECTOR_VARIANT} variant"
        )
    if chosen == SCALAR_VARIANT:
        mi.set_variant(SCALAR_VARIANT)
        warnings.warn(
            f"Mitsuba falls back to {SCALAR_VARIANT}: {reason}; ground-truth renders trace one "
            "ray at a time and are orders of magnitude slower.",
            MitsubaFallbackWarning,
            stacklevel=2,
        )
    _variant = chosen
    return mi


def variant() -> str:
    """The variant in use (selects it first if needed)."""
    mitsuba()
    assert _variant is not None
    return _variant
