"""Small synthetic camera-Z buffers (H, W) float64, +inf = sky, and matching normals/masks.

Rows go down, columns go right (screen axes of the spec). All generators are deterministic.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "add_sky",
    "encode_depth",
    "flat_and_rough_normals",
    "grid",
    "normals_from_depth",
    "plane",
    "quantised_scene",
    "random_field",
    "random_mask",
    "slanted_plane",
    "slot",
    "sphere_on_floor",
    "step_edge",
    "v_crease",
]


def grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) index grids as float64."""
    rows, cols = np.mgrid[0:h, 0:w]
    return rows.astype(np.float64), cols.astype(np.float64)


def plane(h: int, w: int, z0: float = 2.0) -> np.ndarray:
    """A plane facing the camera: constant Z."""
    return np.full((h, w), float(z0))


def slanted_plane(h: int, w: int, z0: float = 2.0, gx: float = 0.013, gy: float = -0.021):
    """Z linear in columns and rows: z = z0 + gx * col + gy * row."""
    rows, cols = grid(h, w)
    return z0 + gx * cols + gy * rows


def v_crease(h: int, w: int, a: float = 3.0, b: float = 0.02, x0: int | None = None):
    """A V-shaped crease along a column: z = a - b * |col - x0| (deepest at x0)."""
    x0 = w // 2 if x0 is None else x0
    _, cols = grid(h, w)
    return a - b * np.abs(cols - x0)


def step_edge(h: int, w: int, z_far: float = 3.0, z_near: float = 2.5, col: int | None = None):
    """Far surface on the left, near surface from column `col` on."""
    col = w // 2 if col is None else col
    z = np.full((h, w), float(z_far))
    z[:, col:] = z_near
    return z


def slot(
    h: int, w: int, z_far: float = 3.0, z_near: float = 2.95, col: int | None = None, width: int = 1
):
    """A narrow far slot (`width` columns from `col`) between two near surfaces."""
    col = w // 2 if col is None else col
    z = np.full((h, w), float(z_near))
    z[:, col : col + width] = z_far
    return z


def sphere_on_floor(
    h: int,
    w: int,
    floor_z0: float = 2.0,
    floor_gy: float = -0.03,
    centre: tuple[float, float] | None = None,
    radius: float | None = None,
    depth_scale: float = 0.02,
):
    """A slanted floor (farther towards the top rows) with a sphere-like bump in front of it.

    The sphere's front surface is z = floor - depth_scale * sqrt(R^2 - d^2) (in pixel units).
    """
    rows, cols = grid(h, w)
    cy, cx = ((h - 1) * 0.55, (w - 1) * 0.5) if centre is None else centre
    radius = min(h, w) * 0.33 if radius is None else radius
    floor = floor_z0 + floor_gy * (rows - (h - 1))
    d2 = (rows - cy) ** 2 + (cols - cx) ** 2
    inside = d2 < radius**2
    cap = np.zeros_like(floor)
    cap[inside] = np.sqrt(radius**2 - d2[inside])
    return floor - depth_scale * cap


def random_field(
    h: int,
    w: int,
    seed: int = 0,
    base: float = 2.0,
    smooth_amp: float = 0.15,
    noise_amp: float = 0.03,
):
    """Smooth random waves plus per-pixel noise: many valleys inside the default radii."""
    rng = np.random.default_rng(seed)
    rows, cols = grid(h, w)
    z = np.full((h, w), float(base))
    for _ in range(4):
        kx, ky = rng.uniform(-0.8, 0.8, size=2)
        phase = rng.uniform(0, 2 * np.pi)
        z += smooth_amp / 4 * np.sin(kx * cols + ky * rows + phase)
    z += noise_amp * rng.standard_normal((h, w))
    return z


def add_sky(z: np.ndarray, kind: str = "corner") -> np.ndarray:
    """A copy of z with a sky (+inf) region: `corner` (top-left block), `top` (top rows),
    `column` (the last column, a border) or `blobs` (a few scattered pixels too)."""
    z = np.array(z, dtype=np.float64, copy=True)
    h, w = z.shape
    if kind in ("corner", "blobs"):
        z[: max(1, h // 3), : max(1, w // 4)] = np.inf
    if kind == "top":
        z[: max(1, h // 4), :] = np.inf
    if kind in ("column", "blobs"):
        z[:, -1] = np.inf
    if kind == "blobs":
        z[h // 2, w // 2] = np.inf
        z[h - 1, 1] = np.inf
    if kind not in ("corner", "top", "column", "blobs"):
        raise ValueError(kind)
    return z


def normals_from_depth(z: np.ndarray, pixel_size: float = 0.05) -> np.ndarray:
    """(3, H, W) unit normals of the height field z (finite part), facing the camera (-z)."""
    zf = np.where(np.isfinite(z), z, np.nanmax(np.where(np.isfinite(z), z, np.nan)))
    gy, gx = np.gradient(zf)
    n = np.stack([gx / pixel_size, -gy / pixel_size, -np.ones_like(zf)])
    return n / np.linalg.norm(n, axis=0, keepdims=True)


def flat_and_rough_normals(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(3, H, W) normals, deliberately not all unit length: the left half flat (all equal, so
    the normal rejection test finds a flat region there), the right half random, scaled by
    random lengths in [0.5, 2], with one zero vector."""
    rng = np.random.default_rng(seed + 1000)
    n = np.zeros((3, h, w))
    n[2] = -1.0
    n[0] = 0.1
    right = slice(w // 2, None)
    rnd = rng.standard_normal((3, h, w - w // 2))
    rnd[2] = -np.abs(rnd[2]) - 0.3
    n[:, :, right] = rnd
    n *= rng.uniform(0.5, 2.0, size=(1, h, w))
    n[:, h // 2, w - 2] = 0.0
    return n


def random_mask(h: int, w: int, seed: int = 0, p_true: float = 0.7) -> np.ndarray:
    rng = np.random.default_rng(seed + 2000)
    return rng.random((h, w)) < p_true


def quantised_scene(h: int, w: int, seed: int = 0, step: float = 0.01, levels: int = 7):
    """Z on a grid of multiples of `step` (plus an offset), with unit normals from a small
    discrete set whose nz is -1 or -0.8 and whose pairwise dots are 1, 0.8, 0.64 or 0.28.

    With the depths all multiples of `step`, every depth difference (also the normal-offset
    ones with normal_scale a multiple of step / 0.2) is a multiple of `step`: radii chosen
    half-way between multiples never tie, and no normal dot lies near 0.98, so the soft mode
    converges to the hard mode quickly and measurably. Returns (z, normals).
    """
    rng = np.random.default_rng(seed + 3000)
    k = rng.integers(0, levels, size=(h, w))
    # a flat, constant-normal patch so the normal gate is closed somewhere
    k[: h // 3, : w // 3] = 2
    z = 2.0 + step * k
    choices = np.array([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8], [0.0, 0.6, -0.8], [-0.6, 0.0, -0.8]])
    idx = rng.integers(0, len(choices), size=(h, w))
    idx[: h // 2, : w // 2] = 0
    normals = np.moveaxis(choices[idx], -1, 0).copy()
    return z, normals


def encode_depth(z: np.ndarray, kind: str, near: float, far: float) -> np.ndarray:
    """Camera Z (+inf = sky) -> what a depth buffer stores: the inverse of the spec's
    linearisation. hardware: Q (1 - near / z), Q = far / (far - near), sky -> 1 (the far-plane
    clear value); reversed: 1 - hardware (sky -> 0); linear: a copy of z (sky stays +inf)."""
    z = np.asarray(z, dtype=np.float64)
    if kind == "linear":
        return z.copy()
    if kind not in ("hardware", "reversed"):
        raise ValueError(f"unknown depth kind {kind!r}")
    finite = np.isfinite(z)
    q = far / (far - near)
    d = np.where(finite, q * (1.0 - near / np.where(finite, z, 1.0)), 1.0)
    return d if kind == "hardware" else 1.0 - d
