"""Triangle meshes generated in NumPy (no Mitsuba import): boxes, quads, cylinders, grids.

A :class:`MeshData` is what a scene recipe puts in its shape dict for a procedural mesh;
``fit.groundtruth`` turns it into a ``mi.Mesh``. Faces wind counter-clockwise seen from the side
the normal points to (the winding does not matter for AO: every hit is face-forwarded).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MeshData",
    "box",
    "cylinder",
    "displaced_sphere",
    "grid",
    "merge",
    "quad",
    "vertex_normals",
]


@dataclass(frozen=True, eq=False)
class MeshData:
    """A triangle mesh: ``vertices`` (N, 3) float32, ``faces`` (M, 3) uint32.

    ``normals`` (N, 3) are per-vertex shading normals; ``None`` means faceted (Mitsuba's
    ``face_normals``: the shading normal is the triangle's own normal).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float32)
        f = np.ascontiguousarray(self.faces, dtype=np.uint32)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(
                f"MeshData wants (N, 3) vertices and (M, 3) faces, got {v.shape}, {f.shape}"
            )
        if f.size and int(f.max()) >= len(v):
            raise ValueError("MeshData face index out of range")
        v.flags.writeable = False
        f.flags.writeable = False
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.normals is not None:
            n = np.ascontiguousarray(self.normals, dtype=np.float32)
            if n.shape != v.shape:
                raise ValueError(f"MeshData normals {n.shape} do not match vertices {v.shape}")
            n.flags.writeable = False
            object.__setattr__(self, "normals", n)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def merge(*meshes: MeshData) -> MeshData:
    """One mesh from several; all faceted or all smooth."""
    smooth = [m.normals is not None for m in meshes]
    if any(smooth) and not all(smooth):
        raise ValueError("merge() needs all meshes faceted or all smooth")
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    v = np.concatenate([m.vertices for m in meshes])
    f = np.concatenate([m.faces.astype(np.int64) + o for m, o in zip(meshes, offsets, strict=True)])
    n = np.concatenate([m.normals for m in meshes]) if all(smooth) else None
    return MeshData(v, f, n)


def quad(center, u, v) -> MeshData:
    """Rectangle ``center + s*u + t*v`` for s, t in [-1, 1]; normal along ``u x v``."""
    c, u, v = (np.asarray(a, dtype=np.float64) for a in (center, u, v))
    verts = np.stack([c - u - v, c + u - v, c + u + v, c - u + v])
    return MeshData(verts, np.array([[0, 1, 2], [0, 2, 3]]))


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def box(center, size, rot_y: float = 0.0) -> MeshData:
    """Axis-aligned box of full extents ``size`` rotated by ``rot_y`` degrees about +y; faceted."""
    c = np.asarray(center, dtype=np.float64)
    h = np.asarray(size, dtype=np.float64) / 2.0
    r = _rot_y(rot_y)
    faces_v = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = np.zeros(3), np.zeros(3)
            a[(axis + 1) % 3] = 1.0
            b[(axis + 2) % 3] = 1.0
            if sign < 0:
                a, b = b, a
            # corners of the face, counter-clockwise around n
            pts = [n + s * a + t * b for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            faces_v.append(np.array(pts) * h)
    verts = np.concatenate(faces_v) @ r.T + c
    idx = np.arange(6)[:, None] * 4
    tris = np.concatenate([idx + [0, 1, 2], idx + [0, 2, 3]])
    return MeshData(verts, tris)


def cylinder(base, axis, radius: float, height: float, segments: int = 64) -> MeshData:
    """Closed cylinder: smooth side, flat caps (separate vertices, so the rims stay sharp)."""
    base = np.asarray(base, dtype=np.float64)
    w = _unit(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(w, helper))
    v = np.cross(w, u)
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v  # (S, 3) unit radial
    top = base + w * height
    side_v = np.concatenate([base + radius * ring, top + radius * ring])
    side_n = np.concatenate([ring, ring])
    k = np.arange(segments)
    k1 = (k + 1) % segments
    side_f = np.concatenate(
        [np.stack([k, k1, k1 + segments], 1), np.stack([k, k1 + segments, k + segments], 1)]
    )
    # caps: centre vertex + ring, with the cap normal
    caps_v, caps_n, caps_f = [], [], []
    offset = len(side_v)
    for centre, normal, flip in ((base, -w, True), (top, w, False)):
        cv = np.concatenate([centre[None], centre + radius * ring])
        caps_v.append(cv)
        caps_n.append(np.repeat(normal[None], len(cv), axis=0))
        tri = np.stack([np.zeros(segments, int), 1 + k, 1 + k1], 1)
        if flip:
            tri = tri[:, [0, 2, 1]]
        caps_f.append(tri + offset)
        offset += len(cv)
    verts = np.concatenate([side_v, *caps_v])
    normals = np.concatenate([side_n, *caps_n])
    faces = np.concatenate([side_f, *caps_f])
    return MeshData(verts, faces, normals)


def _grid_faces(nu: int, nv: int) -> np.ndarray:
    i = np.arange(nu * nv).reshape(nv, nu)
    a, b = i[:-1, :-1].ravel(), i[:-1, 1:].ravel()
    c, d = i[1:, 1:].ravel(), i[1:, :-1].ravel()
    return np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])


def grid(
    point: Callable[[np.ndarray, np.ndarray], np.ndarray],
    u_range: tuple[float, float],
    v_range: tuple[float, float],
    nu: int,
    nv: int,
    smooth: bool,
) -> MeshData:
    """Parametric surface ``point(u, v) -> (..., 3)`` sampled on an ``nu`` x ``nv`` vertex grid.

    ``smooth`` gives area-weighted vertex normals, otherwise the mesh is faceted.
    """
    u, v = np.meshgrid(np.linspace(*u_range, nu), np.linspace(*v_range, nv))
    verts = np.asarray(point(u, v), dtype=np.float64).reshape(-1, 3)
    faces = _grid_faces(nu, nv)
    return MeshData(verts, faces, vertex_normals(verts, faces) if smooth else None)


def displaced_sphere(
    center, radius: float, height: Callable[[np.ndarray], np.ndarray], n_theta: int, n_phi: int
) -> MeshData:
    """Sphere of ``radius`` displaced along its normal by ``height(unit_dir)``; smooth normals.

    The poles are single vertices so the mesh is closed (no seam cracks: the phi seam shares
    vertices too).
    """
    c = np.asarray(center, dtype=np.float64)
    theta = np.linspace(0.0, np.pi, n_theta + 1)[1:-1]  # interior rings
    phi = np.linspace(0.0, 2.0 * np.pi, n_phi, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    dirs = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    dirs = np.concatenate([dirs, [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]])
    verts = c + dirs * (radius + height(dirs))[:, None]
    rings = n_theta - 1
    k = np.arange(n_phi)
    k1 = (k + 1) % n_phi
    faces = []
    for r in range(rings - 1):
        a, b = r * n_phi + k, r * n_phi + k1
        c0, d = (r + 1) * n_phi + k1, (r + 1) * n_phi + k
        faces += [np.stack([a, b, c0], 1), np.stack([a, c0, d], 1)]
    north, south = rings * n_phi, rings * n_phi + 1
    faces.append(np.stack([np.full(n_phi, north), k1, k], 1))
    last = (rings - 1) * n_phi
    faces.append(np.stack([np.full(n_phi, south), last + k, last + k1], 1))
    faces = np.concatenate(faces)
    return MeshData(verts, faces, vertex_normals(verts, faces))
