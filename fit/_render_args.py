"""Checks of the render arguments (resolution, counts, AO radius): ``ValueError`` naming each."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .scenes import Scene

__all__ = ["check_int", "check_radius", "parse_resolution"]


def parse_resolution(resolution: Any) -> tuple[int, int]:
    """``256`` or ``"256"`` -> (256, 256); ``(W, H)``; ``"320x240"`` -> (320, 240)."""
    if isinstance(resolution, str):
        parts = resolution.strip().lower().split("x")
        if len(parts) not in (1, 2) or not all(p.strip().isdigit() for p in parts):
            raise ValueError(f"resolution must look like 256 or 320x240, got {resolution!r}")
        values = [int(p) for p in parts]
    elif isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        values = [int(resolution)]
    elif isinstance(resolution, (tuple, list)) and all(
        isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in resolution
    ):
        values = [int(x) for x in resolution]
    else:
        raise ValueError(f"resolution must be N, (W, H) or 'WxH', got {resolution!r}")
    if len(values) == 1:
        values = values * 2
    if len(values) != 2:
        raise ValueError(f"resolution must be N, (W, H) or 'WxH', got {resolution!r}")
    w, h = values
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ValueError(f"resolution must be between 1 and 16384 per axis, got {w}x{h}")
    return w, h


def check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_radius(scene: Scene, radius: float | None) -> float:
    r = scene.radius if radius is None else radius
    try:
        r = float(r)
    except (TypeError, ValueError):
        raise ValueError(f"radius must be a number, got {radius!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius must be finite and > 0, got {r}")
    return r

