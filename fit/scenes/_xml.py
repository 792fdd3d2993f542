"""Mitsuba XML scene files as :class:`Scene` objects: every sensor becomes a view."""

from __future__ import annotations

import os
import re

import numpy as np

from ._scene import Scene, SceneError, View

__all__ = ["load_xml"]

_PINHOLE_TYPES = ("PerspectiveCamera", "ThinLensCamera")


def _matrix(transform) -> np.ndarray:
    return np.array(transform.matrix, dtype=np.float64).reshape(4, 4)


def load_xml(
    path: str | os.PathLike[str],
    *,
    radius: float | None = None,
    normals: bool = False,
    msaa: int | None = None,
    mask: tuple[str, ...] = (),
    name: str | None = None,
) -> Scene:
    """A :class:`Scene` from a Mitsuba 3 XML file; each sensor is a view, in file order.

    Perspective (and thin-lens, used as a pinhole) sensors are supported. The horizontal field of
    view is taken as the sensor has it for the film in the file. ``radius`` defaults to 5% of
    the scene's bounding-box diagonal. The file declares no effects; pass ``normals``, ``msaa``
    or ``mask`` (shape ids from the file) to declare them.
    """
    from .. import _mitsuba

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SceneError(f"scene file not found: {path}")
    mi = _mitsuba.mitsuba()
    try:
        loaded = mi.load_file(path, optimize=False)
    except Exception as exc:
        raise SceneError(f"cannot load Mitsuba scene {path}: {exc}") from exc
    views = []
    for k, sensor in enumerate(loaded.sensors()):
        kind = sensor.class_name() if hasattr(sensor, "class_name") else type(sensor).__name__
        if kind not in _PINHOLE_TYPES:
            raise SceneError(f"{path}: sensor {k} is a {kind}; only perspective sensors are views")
        m = _matrix(sensor.world_transform())
        origin = m[:3, 3]
        forward = m[:3, 2] / np.linalg.norm(m[:3, 2])
        up = m[:3, 1] / np.linalg.norm(m[:3, 1])
        fov = float(np.ravel(np.array(mi.traverse(sensor)["x_fov"]))[0])
        views.append(
            View(
                origin=tuple(origin),
                target=tuple(origin + forward),
                up=tuple(up),
                fov=fov,
                near=float(sensor.near_clip()),
                far=float(sensor.far_clip()),
            )
        )
    if not views:
        raise SceneError(f"{path}: the scene has no sensor, so no view")
    ids = {shape.id() for shape in loaded.shapes()}
    missing = [m for m in mask if m not in ids]
    if missing:
        raise SceneError(f"{path}: mask names unknown shape ids {missing}; ids are {sorted(ids)}")
    if radius is None:
        bbox = loaded.bbox()
        diag = float(np.linalg.norm(np.ravel(np.array(bbox.max)) - np.ravel(np.array(bbox.min))))
        radius = 0.05 * diag if np.isfinite(diag) and diag > 0 else 1.0
    if name is None:
        stem = os.path.splitext(os.path.basename(path))[0]
        name = re.sub(r"[^A-Za-z0-9_.+-]", "_", stem).lstrip("._+-") or "scene"
    return Scene(
        name=name,
        shapes=None,
        xml_path=os.path.abspath(path),
        views=tuple(views),
        radius=float(radius),
        normals=normals,
        msaa=msaa,
        mask=tuple(mask),
        description=f"Mitsuba XML scene {path}",
    )
