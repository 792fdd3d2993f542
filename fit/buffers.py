"""Bring your own buffers: an engine's depth / reference AO (+ normals, mask) EXRs as targets."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from hdao_diff import DEPTH_KINDS, Effects

from .exr import read_exr
from .objective import Target

#: Channel fall-backs, first match wins.
DEPTH_CHANNELS = ("Z", "Y", "R")
REFERENCE_CHANNELS = ("AO", "Y", "R")
NORMAL_CHANNELS = (("N.X", "N.Y", "N.Z"), ("R", "G", "B"))
MASK_CHANNELS = ("mask",)


class BufferError(ValueError):
    """A user buffer that cannot be used: missing file or channel, size or encoding mismatch."""


def _pick(path: str, chans: dict[str, np.ndarray], wanted: Sequence[str], what: str) -> np.ndarray:
    for c in wanted:
        if c in chans:
            return chans[c]
    raise BufferError(
        f"{path}: no {what} channel (looked for {', '.join(wanted)}; has {', '.join(chans)})"
    )


def _read(path: str) -> dict[str, np.ndarray]:
    if not os.path.isfile(path):
        raise BufferError(f"{path}: no such file")
    return read_exr(path)


def _same(path: str, a: np.ndarray, ref_path: str, ref: np.ndarray) -> None:
    if a.shape[-2:] != ref.shape[-2:]:
        raise BufferError(
            f"{path}: size {a.shape[-1]}x{a.shape[-2]} does not match {ref_path} "
            f"({ref.shape[-1]}x{ref.shape[-2]})"
        )


def load_view(
    depth: str,
    reference: str,
    *,
    normals: str | None = None,
    mask: str | None = None,
    depth_kind: str = "linear",
    near: float | None = None,
    far: float | None = None,
    depth_channel: str | None = None,
    reference_channel: str | None = None,
    normals_channels: Sequence[str] | None = None,
    mask_channel: str | None = None,
) -> Target:
    """One view from EXR files. The far-plane clear value of `depth` is sky."""
    import hdao_diff.jax as hdj
    from hdao_diff import HDAOError

    if depth_kind not in DEPTH_KINDS:
        raise BufferError(f"--depth-kind: expected one of {', '.join(DEPTH_KINDS)}, got "
                          f"{depth_kind!r}")
    if depth_kind != "linear" and (near is None or far is None):
        raise BufferError(f"--depth-kind {depth_kind} needs --near and --far")
    d = _pick(depth, _read(depth), [depth_channel] if depth_channel else DEPTH_CHANNELS, "depth")
    try:
        z = np.asarray(hdj.linearize_depth(d, near, far, depth_kind), np.float32)
    except HDAOError as exc:
        raise BufferError(f"{depth}: {exc}") from None
    ref_chans = _read(reference)
    ao = _pick(reference, ref_chans,
               [reference_channel] if reference_channel else REFERENCE_CHANNELS, "reference AO")
    _same(reference, ao, depth, z)
    if not np.all(np.isfinite(ao)) or ao.min() < 0 or ao.max() > 1:
        raise BufferError(f"{reference}: reference AO must be finite and in [0, 1], got "
                          f"[{np.nanmin(ao):g}, {np.nanmax(ao):g}]")
    n = None
    if normals is not None:
        chans = _read(normals)
        groups = [tuple(normals_channels)] if normals_channels else NORMAL_CHANNELS
        for g in groups:
            if all(c in chans for c in g):
                n = np.stack([chans[c] for c in g]).astype(np.float32)
                break
        else:
            looked = " or ".join("/".join(g) for g in groups)
            raise BufferError(
                f"{normals}: no normal channels (looked for {looked}; has {', '.join(chans)})"
            )
        _same(normals, n, depth, z)
        if not np.all(np.isfinite(n)):
            raise BufferError(f"{normals}: normals must be finite")
    m = None
    if mask is not None:
        mv = _pick(mask, _read(mask), [mask_channel] if mask_channel else MASK_CHANNELS, "mask")
        _same(mask, mv, depth, z)
        m = mv > 0.5
    counted = np.isfinite(z) if m is None else np.isfinite(z) & m
    if not counted.any():
        raise BufferError(f"{depth}: no pixel to fit (all sky or masked out)")
    return Target(
        z=z,
        ao=np.ascontiguousarray(ao, np.float32),
        weight=counted.astype(np.float32),
        normals=n,
        mask=m,
        effects=Effects(normals=n is not None, mask=m is not None),
    )


def load_views(
    depth: Sequence[str],
    reference: Sequence[str],
    *,
    normals: Sequence[str] | None = None,
    mask: Sequence[str] | None = None,
    **kwargs: Any,
) -> list[Target]:
    """Several views (pairs in order) fitted with one shared set."""
    if len(depth) != len(reference):
        raise BufferError(f"--depth and --reference come in pairs: got {len(depth)} depth and "
                          f"{len(reference)} reference file(s)")
    for name, extra in (("--normals", normals), ("--mask", mask)):
        if extra and len(extra) != len(depth):
            raise BufferError(f"{name}: expected one file per --depth ({len(depth)}), got "
                              f"{len(extra)}")
    views = []
    for i, (d, r) in enumerate(zip(depth, reference, strict=True)):
        views.append(load_view(d, r, normals=normals[i] if normals else None,
                               mask=mask[i] if mask else None, **kwargs))
    shapes = {t.shape for t in views}
    if len(shapes) > 1:
        raise BufferError(f"all views must share one size, got {sorted(shapes)}")
    return views
