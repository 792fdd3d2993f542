"""Mitsuba scenes, sensors and ray queries for the renderer.

:func:`mitsuba_scenes` builds (and keeps the last two of) a scene's Mitsuba objects, from its
XML file or its Python shapes (:class:`fit.scenes.MeshData` meshes become ``mi.Mesh``);
:func:`sensor` is the view's pinhole camera with a box-filtered film; :class:`Tracer` makes the
few ray queries the renderer needs, vectorised under ``llvm_ad_rgb`` or one ray at a time under
``scalar_rgb``, with the same results.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .scenes import MeshData, Scene, scene_hash

__all__ = ["Tracer", "mitsuba_scenes", "sensor"]


def _to_mitsuba(mi: Any, name: str, value: Any) -> Any:
    if not isinstance(value, MeshData):
        return value
    props = mi.Properties()
    if value.normals is None:
        props["face_normals"] = True
    mesh = mi.Mesh(
        name,
        len(value.vertices),
        len(value.faces),
        props=props,
        has_vertex_normals=value.normals is not None,
    )
    params = mi.traverse(mesh)
    # the buffers' own types: drjit LLVM arrays, or scalar dynamic arrays in scalar_rgb
    for key, data in (
        ("vertex_positions", value.vertices),
        ("faces", value.faces),
        ("vertex_normals", value.normals),
    ):
        if data is not None:
            params[key] = type(params[key])(data.ravel())
    params.update()
    return mesh


def _load_shapes(mi: Any, shapes: dict[str, Any]) -> Any:
    d: dict[str, Any] = {"type": "scene"}
    for key, value in shapes.items():
        if key in ("type", "integrator", "sensor"):
            continue
        d[key] = _to_mitsuba(mi, key, value)
    return mi.load_dict(d, optimize=False)


_scene_cache: dict[str, tuple[Any, Any]] = {}


def mitsuba_scenes(mi: Any, scene: Scene) -> tuple[Any, Any]:
    """(ao_scene, depth_scene): the same object unless the scene has depth_shapes."""
    key = scene_hash(scene)
    if key in _scene_cache:
        return _scene_cache[key]
    if scene.xml_path is not None:
        ao = mi.load_file(scene.xml_path, optimize=False)
        depth = ao
    else:
        assert scene.shapes is not None
        ao = _load_shapes(mi, dict(scene.shapes()))
        depth = ao if scene.depth_shapes is None else _load_shapes(mi, dict(scene.depth_shapes()))
    if len(_scene_cache) >= 2:
        _scene_cache.pop(next(iter(_scene_cache)))
    _scene_cache[key] = (ao, depth)
    return ao, depth


def sensor(mi: Any, scene: Scene, view: int, width: int, height: int) -> Any:
    v = scene.check_view(view)
    return mi.load_dict(
        {
            "type": "perspective",
            "fov": v.fov,
            "fov_axis": "x",
            "near_clip": v.near,
            "far_clip": v.far,
            "to_world": mi.ScalarTransform4f().look_at(
                origin=list(v.origin), target=list(v.target), up=list(v.up)
            ),
            "film": {
                "type": "hdrfilm",
                "width": width,
                "height": height,
                "rfilter": {"type": "box"},
            },
        }
    )


class Tracer:
    """The few Mitsuba calls the renderer makes, vectorised (LLVM) or one ray at a time."""

    def __init__(self, mi: Any, sensor: Any) -> None:
        self.mi = mi
        self.sensor = sensor
        self.vectorised = not mi.variant().startswith("scalar")
        import drjit as dr

        self.dr = dr

    def _shape_index(self, scene: Any, si_shape: Any) -> np.ndarray:
        dr, mi = self.dr, self.mi
        ids = np.array(dr.reinterpret_array(mi.UInt32, scene.shapes_dr())).ravel()
        lookup = {int(r): k for k, r in enumerate(ids)}
        raw = np.array(dr.reinterpret_array(mi.UInt32, si_shape)).ravel()
        out = np.full(raw.shape, -1, dtype=np.int64)
        for r, k in lookup.items():
            out[raw == r] = k
        return out

    def camera_hits(
        self, scenes: list[Any], px: np.ndarray, py: np.ndarray
    ) -> tuple[np.ndarray, list[dict[str, np.ndarray]]]:
        """Camera rays through film positions (px, py) in [0,1]^2; hits in each scene.

        Returns the world ray directions (3, N) and, per scene, ``valid`` (N,), ``p``, ``ng``,
        ``ns`` (3, N) and ``shape`` (N,) index into ``scene.shapes()`` (-1: no hit).
        """
        mi = self.mi
        if self.vectorised:
            ray, _ = self.sensor.sample_ray(
                0.0, 0.5, mi.Point2f(px.astype(np.float32), py.astype(np.float32)), mi.Point2f(0.5)
            )
            out = []
            for scene in scenes:
                si = scene.ray_intersect(ray)
                valid = si.is_valid()
                # one kernel for every field read below (each read would otherwise re-trace)
                self.dr.eval(valid, si.p, si.n, si.sh_frame.n, si.shape)
                out.append(
                    {
                        "valid": np.array(valid).astype(bool).ravel(),
                        "p": np.array(si.p, dtype=np.float32).reshape(3, -1),
                        "ng": np.array(si.n, dtype=np.float32).reshape(3, -1),
                        "ns": np.array(si.sh_frame.n, dtype=np.float32).reshape(3, -1),
                        "shape": self._shape_index(scene, si.shape),
                    }
                )
            return np.array(ray.d, dtype=np.float32).reshape(3, -1), out
        # scalar fallback: one ray at a time
        n = len(px)
        dirs = np.zeros((3, n), np.float32)
        out = [
            {
                "valid": np.zeros(n, bool),
                "p": np.zeros((3, n), np.float32),
                "ng": np.zeros((3, n), np.float32),
                "ns": np.zeros((3, n), np.float32),
                "shape": np.full(n, -1, np.int64),
            }
            for _ in scenes
        ]
        names = [{s.id(): k for k, s in enumerate(scene.shapes())} for scene in scenes]
        for i in range(n):
            ray, _ = self.sensor.sample_ray(
                0.0, 0.5, mi.Point2f(float(px[i]), float(py[i])), mi.Point2f(0.5)
            )
            dirs[:, i] = list(ray.d)
            for scene, rec, ids in zip(scenes, out, names, strict=True):
                si = scene.ray_intersect(ray)
                if si.is_valid():
                    rec["valid"][i] = True
                    rec["p"][:, i] = list(si.p)
                    rec["ng"][:, i] = list(si.n)
                    rec["ns"][:, i] = list(si.sh_frame.n)
                    rec["shape"][i] = ids.get(si.shape.id(), -1)
        return dirs, out

    def occluded(self, scene: Any, o: np.ndarray, d: np.ndarray, maxt: float) -> np.ndarray:
        """Shadow-ray test: (3, N) origins and unit directions, hits within ``maxt``."""
        mi = self.mi
        if self.vectorised:
            ray = mi.Ray3f(mi.Point3f(o[0], o[1], o[2]), mi.Vector3f(d[0], d[1], d[2]))
            ray.maxt = mi.Float(maxt)
            return np.array(scene.ray_test(ray)).astype(bool).ravel()
        out = np.zeros(o.shape[1], bool)
        for i in range(o.shape[1]):
            ray = mi.Ray3f(mi.Point3f(*o[:, i].tolist()), mi.Vector3f(*d[:, i].tolist()))
            ray.maxt = maxt
            out[i] = bool(scene.ray_test(ray))
        return out

