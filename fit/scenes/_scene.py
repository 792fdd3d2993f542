"""The :class:`Scene` and :class:`View` records and the scene content hash."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdao_diff.pattern import MSAA_POSITIONS

from ._mesh import MeshData

__all__ = ["Scene", "SceneError", "View", "scene_hash"]

#: A scene recipe: shape id -> Mitsuba plugin dict (e.g. ``{"type": "sphere", ...}``) or
#: :class:`MeshData`. Ids are what ``Scene.mask`` names.
ShapeRecipe = Callable[[], Mapping[str, Any]]


class SceneError(ValueError):
    """A scene name, file or definition that cannot be used."""


@dataclass(frozen=True)
class View:
    """A pinhole camera: Mitsuba ``look_at(origin, target, up)``.

    ``fov`` is the horizontal field of view in degrees (Mitsuba's ``fov_axis="x"``; the vertical
    one follows from the aspect ratio). ``near`` and ``far`` are the clip distances along the
    view axis; nothing outside them is hit (such pixels are sky).
    """

    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 60.0
    near: float = 0.05
    far: float = 100.0

    def __post_init__(self) -> None:
        for name in ("origin", "target", "up"):
            value = tuple(float(x) for x in getattr(self, name))
            if len(value) != 3 or not all(np.isfinite(value)):
                raise SceneError(f"View.{name} must be 3 finite numbers, got {value}")
            object.__setattr__(self, name, value)
        if np.allclose(self.origin, self.target):
            raise SceneError("View.origin and View.target coincide")
        if not 0.0 < self.fov < 180.0:
            raise SceneError(f"View.fov must be in (0, 180) degrees, got {self.fov}")
        if not 0.0 < self.near < self.far:
            raise SceneError(f"View needs 0 < near < far, got near={self.near}, far={self.far}")

    def as_dict(self) -> dict[str, Any]:
        return {
            "origin": list(self.origin),
            "target": list(self.target),
            "up": list(self.up),
            "fov": self.fov,
            "fov_axis": "x",
            "near": self.near,
            "far": self.far,
        }


@dataclass(frozen=True)
class Scene:
    """A Mitsuba scene plus what HDAO needs to know about it.

    - ``shapes``: recipe returning the shape dict (ids -> Mitsuba plugin dicts or
      :class:`MeshData`); ``None`` for an XML scene (``xml_path``).
    - ``depth_shapes``: for normal-mapped scenes, the recipe of the smooth base surfaces whose hit
      gives camera Z; ``shapes`` then holds the finely displaced copies, whose hit gives the
      normal and starts the AO rays. ``None``: one scene serves both.
    - ``views``: one or more cameras.
    - ``radius``: default world-space AO radius of the ground truth.
    - effects: ``normals`` (render camera-space normals), ``msaa`` (samples per pixel of the
      per-sample camera Z, 2/4/8, or ``None``), ``mask`` (ids of low-density shapes that get no
      HDAO). A scene that does not declare an effect never renders or stores it.
    """

    name: str
    shapes: ShapeRecipe | None
    views: tuple[View, ...]
    radius: float
    normals: bool = False
    msaa: int | None = None
    mask: tuple[str, ...] = ()
    depth_shapes: ShapeRecipe | None = None
    xml_path: str | None = None
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "views", tuple(self.views))
        object.__setattr__(self, "mask", tuple(self.mask))
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.+-]*", self.name):
            raise SceneError(f"scene name {self.name!r} is not a safe file stem")
        if not self.views or not all(isinstance(v, View) for v in self.views):
            raise SceneError(f"scene {self.name!r} needs at least one View")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise SceneError(f"scene {self.name!r}: radius must be > 0, got {self.radius}")
        if self.msaa is not None and (self.msaa not in MSAA_POSITIONS or self.msaa < 2):
            raise SceneError(
                f"scene {self.name!r}: msaa must be one of "
                f"{sorted(k for k in MSAA_POSITIONS if k > 1)} or None, got {self.msaa}"
            )
        if (self.shapes is None) == (self.xml_path is None):
            raise SceneError(f"scene {self.name!r} needs exactly one of shapes / xml_path")
        if self.xml_path is not None and self.depth_shapes is not None:
            raise SceneError("an XML scene cannot have depth_shapes")

    @property
    def effects(self) -> dict[str, Any]:
        """The declared effects, as stored in the sidecar."""
        return {"normals": bool(self.normals), "msaa": self.msaa, "mask": list(self.mask)}

    def with_views(self, count: int | None) -> Scene:
        """The same scene keeping only its first ``count`` views (all when ``None``)."""
        if count is None:
            return self
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise SceneError(f"views must be a positive integer, got {count!r}")
        if count > len(self.views):
            raise SceneError(
                f"scene {self.name!r} has {len(self.views)} view(s), {count} requested"
            )
        return dataclasses.replace(self, views=self.views[: int(count)])

    def stem(self, view: int) -> str:
        """File stem of a view's EXR: ``<scene>`` for a one-view scene, else ``<scene>.view<k>``."""
        self.check_view(view)
        return self.name if len(self.views) == 1 else f"{self.name}.view{view}"

    def check_view(self, view: int) -> View:
        if isinstance(view, bool) or not isinstance(view, (int, np.integer)):
            raise SceneError(f"view must be an integer, got {view!r}")
        if not 0 <= view < len(self.views):
            raise SceneError(
                f"scene {self.name!r} has views 0..{len(self.views) - 1}, got view {view}"
            )
        return self.views[int(view)]


def _feed(h: Any, obj: Any) -> None:
    """Feed a canonical, type-tagged encoding of ``obj`` into the hash ``h``."""
    if isinstance(obj, Mapping):
        h.update(b"{")
        for key in sorted(obj, key=str):
            _feed(h, str(key))
            _feed(h, obj[key])
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for item in obj:
            _feed(h, item)
        h.update(b"]")
    elif isinstance(obj, MeshData):
        h.update(b"mesh")
        _feed(h, obj.vertices)
        _feed(h, obj.faces)
        _feed(h, obj.normals)
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"nd{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    elif obj is None or isinstance(obj, (bool, str)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, (int, float, np.integer, np.floating)):
        h.update(f"num:{float(obj)!r};".encode())
    elif isinstance(obj, View):
        _feed(h, obj.as_dict())
    elif hasattr(obj, "matrix"):  # Mitsuba transforms (mi.cornell_box() uses them)
        _feed(h, np.array(obj.matrix, dtype=np.float64))
    else:
        raise TypeError(f"scene_hash cannot encode {type(obj).__name__}")


_XML_FILE_ATTR = re.compile(r'(?:filename|value)\s*=\s*"([^"]+)"')


def _feed_xml(h: Any, path: str) -> None:
    with open(path, "rb") as f:
        text = f.read()
    h.update(text)
    # referenced files (meshes, textures) next to the XML: their content is scene content too
    base = os.path.dirname(os.path.abspath(path))
    for ref in sorted(set(_XML_FILE_ATTR.findall(text.decode("utf-8", "replace")))):
        ref_path = os.path.join(base, ref)
        if os.path.isfile(ref_path):
            _feed(h, ref)
            with open(ref_path, "rb") as f:
                h.update(hashlib.sha256(f.read()).digest())


def scene_hash(scene: Scene, view: int | None = None) -> str:
    """Hex SHA-256 of the scene's content: geometry, effects, default radius and views.

    With ``view`` only that view's camera enters the hash (so keeping fewer views does not change
    the hash of the ones kept); with ``None`` all of them do. The name does not enter it.
    """
    h = hashlib.sha256(b"hdao-diff scene v1")
    if scene.xml_path is not None:
        _feed_xml(h, scene.xml_path)
    else:
        assert scene.shapes is not None
        _feed(h, dict(scene.shapes()))
        _feed(h, None if scene.depth_shapes is None else dict(scene.depth_shapes()))
    _feed(h, scene.effects)
    _feed(h, scene.radius)
    if view is None:
        _feed(h, list(scene.views))
    else:
        _feed(h, scene.check_view(view))
    return h.hexdigest()
