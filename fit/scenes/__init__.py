"""Scenes for the ground truth: built-in procedural ones and Mitsuba XML files.

>>> scene = get_scene("crevices", views=2)
>>> scene.effects
{'normals': False, 'msaa': None, 'mask': []}
"""

from __future__ import annotations

import os

from ._builtin import BUILTIN as _BUILTIN_SCENES
from ._mesh import MeshData, box, cylinder, displaced_sphere, grid, merge, quad
from ._scene import Scene, SceneError, View, scene_hash
from ._xml import load_xml

__all__ = [
    "BUILTIN",
    "DEFAULT_SCENE",
    "MeshData",
    "Scene",
    "SceneError",
    "View",
    "box",
    "cylinder",
    "displaced_sphere",
    "get_scene",
    "grid",
    "load_xml",
    "merge",
    "quad",
    "scene_hash",
]

#: Names of the built-in scenes.
BUILTIN: tuple[str, ...] = tuple(_BUILTIN_SCENES)
DEFAULT_SCENE = "crevices"


def get_scene(name_or_path: str | os.PathLike[str] | Scene, views: int | None = None) -> Scene:
    """A built-in scene by name, or a Mitsuba XML file (``*.xml``) as a scene.

    ``views`` keeps the first that many views (all when ``None``). A :class:`Scene` passes
    through (with ``views`` applied).
    """
    if isinstance(name_or_path, Scene):
        return name_or_path.with_views(views)
    key = os.fspath(name_or_path)
    if key in _BUILTIN_SCENES:
        return _BUILTIN_SCENES[key].with_views(views)
    if key.lower().endswith(".xml"):
        return load_xml(key).with_views(views)
    raise SceneError(
        f"unknown scene {key!r}: use one of {', '.join(BUILTIN)} or a Mitsuba .xml file"
    )
