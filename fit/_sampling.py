"""Counter-based random numbers and hemisphere sampling for the AO rays.

Every random number is a hash of (seed, view, pixel, sample), so a render does not depend on how
its rays are chunked, on the Mitsuba variant, or on which machine traces it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["cosine_directions", "hashes", "pixel_positions", "stream", "uniforms", "unit"]

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def stream(seed: int, view: int) -> np.uint64:
    key = np.array(
        [(seed * 0x100000001B3 + view * 0x9E37 + 0x5EED) & 0xFFFFFFFFFFFFFFFF], np.uint64
    )
    return _splitmix64(_splitmix64(key))[0]


def hashes(stream: np.uint64, counter: np.ndarray) -> np.ndarray:
    """uint64 hash of each counter under a stream key: SplitMix64 of ``counter + stream``."""
    with np.errstate(over="ignore"):
        return _splitmix64(np.asarray(counter).astype(np.uint64) + np.uint64(stream))


def uniforms(stream: np.uint64, ray_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = hashes(stream, ray_index)
    scale = np.float32(2.0**-24)
    u1 = (h >> np.uint64(40)).astype(np.float32) * scale
    u2 = ((h >> np.uint64(16)) & np.uint64(0xFFFFFF)).astype(np.float32) * scale
    return u1, u2


def cosine_directions(n: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Cosine-weighted unit directions about unit normals ``n`` (3, N) (Duff et al. frame)."""
    r = np.sqrt(u1)
    phi = np.float32(2.0 * np.pi) * u2
    lx, ly = r * np.cos(phi), r * np.sin(phi)
    lz = np.sqrt(np.maximum(np.float32(0.0), np.float32(1.0) - u1))
    nx, ny, nz = n
    sign = np.where(nz >= 0, np.float32(1.0), np.float32(-1.0))
    a = np.float32(-1.0) / (sign + nz)
    b = nx * ny * a
    d = np.empty((3, len(u1)), np.float32)
    d[0] = (np.float32(1.0) + sign * nx * nx * a) * lx + b * ly + nx * lz
    d[1] = sign * b * lx + (sign + ny * ny * a) * ly + ny * lz
    d[2] = -sign * nx * lx - ny * ly + nz * lz
    return d


def unit(v: np.ndarray) -> np.ndarray:
    length = np.sqrt(np.sum(v * v, axis=0, keepdims=True))
    return v / np.where(length > 0, length, 1.0)


def pixel_positions(width: int, height: int, idx: np.ndarray, offset=(0.0, 0.0)):
    """Film positions in [0, 1]^2 of flat pixel indices ``idx``: the centre plus ``offset``."""
    col = (idx % width).astype(np.float64)
    row = (idx // width).astype(np.float64)
    return (col + 0.5 + offset[0]) / width, (row + 0.5 + offset[1]) / height

