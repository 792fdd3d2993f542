"""The built-in procedural scenes (metres; floor at y = 0, +y up). Python only, no downloads.

Each recipe is cached: it returns the same (read-only) arrays every call, so hashing and
rendering a scene several times builds its meshes once.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from ._mesh import box, cylinder, displaced_sphere, grid, merge, quad
from ._scene import Scene, View

__all__ = ["BUILTIN", "builtin"]


def _sphere(center, radius: float) -> dict[str, Any]:
    return {"type": "sphere", "center": [float(c) for c in center], "radius": float(radius)}


# ----------------------------------------------------------------------------------- crevices
@functools.cache
def _crevices_shapes() -> dict[str, Any]:
    s: dict[str, Any] = {}
    s["floor"] = quad((0.0, 0.0, 0.0), (0.0, 0.0, 7.0), (7.0, 0.0, 0.0))  # 14 x 14 m, normal +y
    s["wall_back"] = quad((1.5, 1.5, 3.0), (4.5, 0.0, 0.0), (0.0, 1.5, 0.0))  # z = 3
    s["wall_left"] = quad((-3.0, 1.5, -1.5), (0.0, 0.0, 4.5), (0.0, 1.5, 0.0))  # x = -3
    # boxes at several scales: one in the corner, a rotated one with a small one stacked on it,
    # a tiny one in the wall crease, a flat slab
    s["box_corner"] = box((-2.5, 0.5, 2.5), (1.0, 1.0, 1.0))
    s["box_rotated"] = box((0.0, 0.3, 1.5), (0.6, 0.6, 0.6), rot_y=30.0)
    s["box_stacked"] = box((0.05, 0.7, 1.45), (0.2, 0.2, 0.2), rot_y=-15.0)
    s["box_tiny"] = box((1.0, 0.05, 2.95), (0.1, 0.1, 0.1))
    s["slab"] = box((1.9, 0.04, 2.2), (1.2, 0.08, 0.6), rot_y=10.0)
    # spheres resting on the floor, in the wall crease, and small ones along the back wall
    s["sphere_big"] = _sphere((1.5, 0.5, 0.8), 0.5)
    s["sphere_crease"] = _sphere((-2.85, 0.15, 0.4), 0.15)
    for k, x in enumerate((-0.9, -0.75, -0.6)):
        s[f"sphere_small{k}"] = _sphere((x, 0.05, 2.95), 0.05)
    # a standing cylinder touching the back wall and a lying one on the floor
    s["cylinder_standing"] = cylinder((-1.3, 0.0, 2.7), (0, 1, 0), 0.3, 1.2)
    s["cylinder_lying"] = cylinder((-0.2, 0.2, -0.4), (1, 0, 0.15), 0.2, 1.4)
    return s


CREVICES = Scene(
    name="crevices",
    shapes=_crevices_shapes,
    views=(
        View(origin=(2.6, 2.1, -2.6), target=(-0.8, 0.4, 1.6), fov=60.0),
        View(origin=(-0.3, 1.3, -1.2), target=(-2.2, 0.35, 2.2), fov=55.0),
        View(origin=(2.8, 3.6, -0.6), target=(0.3, 0.0, 1.4), fov=60.0),
    ),
    radius=0.5,
    description="floor, two walls meeting in a corner, boxes, spheres and cylinders",
)


# ------------------------------------------------------------------------------------ terrain
def _terrain_height(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    return (
        0.45 * np.sin(0.7 * x + 0.3) * np.cos(0.55 * z)
        + 0.25 * np.sin(1.3 * z + 0.8 * x)
        + 0.12 * np.cos(2.1 * x - 1.7 * z)
    )


@functools.cache
def _terrain_shapes() -> dict[str, Any]:
    s: dict[str, Any] = {}
    # coarse faceted heightfield: 14 x 14 quads over 10 x 10 m
    s["terrain"] = grid(
        lambda u, v: np.stack([u, _terrain_height(u, v), v], -1),
        (-5.0, 5.0),
        (-5.0, 5.0),
        15,
        15,
        smooth=False,
    )
    # a detailed object resting on it (a small tracked vehicle): hull, tracks, turret, barrel
    gx, gz = 0.0, 0.0
    footprint = _terrain_height(
        np.array([gx - 0.9, gx + 0.9, gx - 0.9, gx + 0.9, gx]),
        np.array([gz - 0.6, gz - 0.6, gz + 0.6, gz + 0.6, gz]),
    )
    ground = float(np.mean(footprint))
    rot = 20.0
    c, sn = np.cos(np.radians(rot)), np.sin(np.radians(rot))

    def at(dx: float, dy: float, dz: float) -> tuple[float, float, float]:
        return (gx + c * dx + sn * dz, ground + dy, gz - sn * dx + c * dz)

    s["hull"] = box(at(0.0, 0.45, 0.0), (1.8, 0.35, 1.0), rot_y=rot)
    s["tracks"] = merge(
        box(at(0.0, 0.2, 0.58), (2.0, 0.4, 0.28), rot_y=rot),
        box(at(0.0, 0.2, -0.58), (2.0, 0.4, 0.28), rot_y=rot),
    )
    s["turret"] = cylinder(at(-0.1, 0.62, 0.0), (0, 1, 0), 0.38, 0.25, segments=48)
    s["hatch"] = cylinder(at(-0.2, 0.87, 0.1), (0, 1, 0), 0.12, 0.06, segments=32)
    s["barrel"] = cylinder(at(0.2, 0.75, 0.0), (c, 0.05, -sn), 0.05, 1.1, segments=24)
    wheels = []
    for side in (0.75, -0.75):
        for dx in (-0.7, -0.35, 0.0, 0.35, 0.7):
            wheels.append(cylinder(at(dx, 0.16, side - 0.03), (sn, 0, c), 0.13, 0.06, segments=24))
    s["wheels"] = merge(*wheels)
    # rocks half buried in the terrain
    rng = np.random.default_rng(7)
    for k in range(6):
        x, z = rng.uniform(-3.5, 3.5, size=2)
        if abs(x) < 1.6 and abs(z) < 1.4:
            x += 2.2
        r = float(rng.uniform(0.12, 0.35))
        y = float(_terrain_height(np.array(x), np.array(z)))
        s[f"rock{k}"] = _sphere((x, y + 0.3 * r, z), r)
    return s


TERRAIN = Scene(
    name="terrain",
    shapes=_terrain_shapes,
    views=(
        View(origin=(3.2, 2.4, -3.6), target=(0.0, 0.2, 0.0), fov=55.0),
        View(origin=(-3.5, 1.8, -2.0), target=(0.2, 0.3, 0.3), fov=50.0),
        View(origin=(0.5, 5.0, -3.0), target=(0.0, 0.0, 0.5), fov=60.0),
    ),
    radius=0.5,
    mask=("terrain",),
    description="coarse faceted heightfield (masked) with a detailed vehicle and rocks on it",
)


# ------------------------------------------------------------------------------------- detail
_TILE = 0.5  # floor tile size (m)
_GROOVE = 0.02  # half width of the grout lines between tiles (m)
_GROOVE_DEPTH = 0.02
_BRICK = (0.25, 0.1)  # brick width, height (m)
_MORTAR = 0.014  # half width of the mortar lines
_MORTAR_DEPTH = 0.012


def _groove(d: np.ndarray, half_width: float) -> np.ndarray:
    """1 in the middle of a line at distance ``d`` (>= 0), 0 outside, bevelled edges."""
    t = np.clip((half_width - d) / half_width * 2.0, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _line_distance(x: np.ndarray, period: float) -> np.ndarray:
    f = np.mod(x, period)
    return np.minimum(f, period - f)


def _tile_height(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Floor tiles: grooves between 0.5 m tiles and a faint bump texture; <= 0 (below base)."""
    g = np.maximum(
        _groove(_line_distance(x, _TILE), _GROOVE), _groove(_line_distance(z, _TILE), _GROOVE)
    )
    bumps = 0.0015 * (np.sin(37.0 * x) * np.sin(41.0 * z) + 1.0)
    return -_GROOVE_DEPTH * g - bumps


def _brick_depth(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Wall bricks: recess (>= 0, into the wall) of the mortar lines between staggered bricks."""
    bw, bh = _BRICK
    row = np.floor(y / bh)
    xs = x + 0.5 * bw * np.mod(row, 2.0)
    g = np.maximum(
        _groove(_line_distance(y, bh), _MORTAR), _groove(_line_distance(xs, bw), _MORTAR)
    )
    return _MORTAR_DEPTH * g


def _sphere_bumps(d: np.ndarray) -> np.ndarray:
    """Studs on the sphere: a grid of round bumps in latitude/longitude, +-1.5 cm."""
    theta = np.arccos(np.clip(d[:, 1], -1.0, 1.0))
    phi = np.arctan2(d[:, 2], d[:, 0])
    return 0.015 * np.sin(10.0 * theta) ** 2 * np.cos(8.0 * phi) - 0.005


_FLOOR_HALF = 2.0
_WALL_Z = 2.0
_WALL_HEIGHT = 2.0
_BALL = ((0.3, 0.55, 0.6), 0.55)


@functools.cache
def _detail_base() -> dict[str, Any]:
    h = _FLOOR_HALF
    return {
        "floor": quad((0.0, 0.0, 0.0), (0.0, 0.0, h), (h, 0.0, 0.0)),
        "wall": quad((0.0, _WALL_HEIGHT / 2, _WALL_Z), (h, 0.0, 0.0), (0.0, _WALL_HEIGHT / 2, 0.0)),
        "ball": _sphere(*_BALL),
    }


@functools.cache
def _detail_fine() -> dict[str, Any]:
    h = _FLOOR_HALF
    step = 0.008  # 8 mm tessellation: the grooves' bevels span about one cell
    n_floor = int(round(2 * h / step)) + 1
    floor = grid(
        lambda u, v: np.stack([u, _tile_height(u, v), v], -1),
        (-h, h),
        (-h, h),
        n_floor,
        n_floor,
        smooth=True,
    )
    wall = grid(
        lambda u, v: np.stack([u, v, _WALL_Z + _brick_depth(u, v)], -1),
        (-h, h),
        (0.0, _WALL_HEIGHT),
        n_floor,
        int(round(_WALL_HEIGHT / step)) + 1,
        smooth=True,
    )
    ball = displaced_sphere(_BALL[0], _BALL[1], _sphere_bumps, n_theta=192, n_phi=384)
    return {"floor": floor, "wall": wall, "ball": ball}


DETAIL = Scene(
    name="detail",
    shapes=_detail_fine,
    depth_shapes=_detail_base,
    views=(
        View(origin=(1.6, 1.5, -1.2), target=(-0.2, 0.3, 1.4), fov=55.0),
        View(origin=(-1.2, 0.9, -0.6), target=(0.4, 0.3, 1.5), fov=50.0),
        View(origin=(0.2, 2.6, -0.8), target=(0.1, 0.0, 0.8), fov=55.0),
    ),
    radius=0.25,
    normals=True,
    description="normal-mapped floor tiles, brick wall and studded ball: Z from the smooth base "
    "surfaces, normals and AO from finely displaced copies",
)


# --------------------------------------------------------------------------------------- thin
@functools.cache
def _thin_shapes() -> dict[str, Any]:
    s: dict[str, Any] = {
        "floor": quad((0.0, 0.0, 0.0), (0.0, 0.0, 5.0), (5.0, 0.0, 0.0)),
        "wall": quad((0.0, 1.5, 2.0), (4.0, 0.0, 0.0), (0.0, 1.5, 0.0)),
    }
    poles = [
        cylinder((x, 0.0, z), (0, 1, 0), r, 2.2, segments=24)
        for x, z, r in (
            (-1.2, 1.2, 0.02),
            (-0.7, 1.5, 0.012),
            (-0.2, 1.0, 0.03),
            (0.35, 1.7, 0.015),
            (0.9, 1.3, 0.025),
            (1.4, 1.85, 0.01),
        )
    ]
    s["poles"] = merge(*poles)
    # horizontal slats: 2 cm thick, 5 cm tall, 4 cm from the wall and further out
    s["slats"] = merge(
        *[box((0.0, y, z), (2.4, 0.05, 0.02)) for y, z in ((0.6, 1.96), (0.9, 1.9), (1.2, 1.6))]
    )
    s["rail"] = cylinder((-1.6, 0.4, 1.4), (1, 0, 0.2), 0.01, 3.0, segments=16)
    return s


THIN = Scene(
    name="thin",
    shapes=_thin_shapes,
    views=(
        View(origin=(-0.6, 1.3, -1.8), target=(0.2, 0.9, 2.0), fov=50.0),
        View(origin=(1.8, 1.0, -0.8), target=(-0.2, 0.8, 1.8), fov=50.0),
        View(origin=(0.0, 2.8, -0.6), target=(0.0, 0.5, 1.6), fov=55.0),
    ),
    radius=0.3,
    msaa=4,
    description="thin poles, a rail and slats in front of a wall, 4x MSAA depth",
)


# -------------------------------------------------------------------------------- cornell-box
@functools.cache
def _cornell_shapes() -> dict[str, Any]:
    from .. import _mitsuba

    mi = _mitsuba.mitsuba()
    d = dict(mi.cornell_box())
    for key in ("type", "integrator", "sensor"):
        d.pop(key, None)
    return d


CORNELL_BOX = Scene(
    name="cornell-box",
    shapes=_cornell_shapes,
    views=(
        # mi.cornell_box()'s own sensor
        View(origin=(0.0, 0.0, 3.9), target=(0.0, 0.0, 0.0), fov=39.3077, near=0.001, far=100.0),
        View(origin=(0.6, 0.5, 2.2), target=(-0.3, -0.5, 0.0), fov=50.0, near=0.001),
        View(origin=(-0.7, -0.3, 1.8), target=(0.4, -0.6, -0.5), fov=50.0, near=0.001),
    ),
    radius=0.3,
    description="Mitsuba's mi.cornell_box()",
)


BUILTIN: dict[str, Scene] = {s.name: s for s in (CREVICES, TERRAIN, DETAIL, THIN, CORNELL_BOX)}


def builtin(name: str) -> Scene:
    return BUILTIN[name]
