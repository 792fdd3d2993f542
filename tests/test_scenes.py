"""fit.scenes: built-ins and their declared effects, views, the content hash, XML, meshes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fit.scenes import (
    BUILTIN,
    DEFAULT_SCENE,
    MeshData,
    Scene,
    SceneError,
    View,
    box,
    cylinder,
    displaced_sphere,
    get_scene,
    load_xml,
    quad,
    scene_hash,
)

pytestmark = pytest.mark.xdist_group("mitsuba")  # cornell-box and XML load Mitsuba


def test_builtins_and_their_effects():
    assert set(BUILTIN) == {"crevices", "terrain", "detail", "thin", "cornell-box"}
    assert DEFAULT_SCENE == "crevices"
    effects = {name: get_scene(name).effects for name in BUILTIN}
    assert effects["crevices"] == {"normals": False, "msaa": None, "mask": []}
    assert effects["terrain"] == {"normals": False, "msaa": None, "mask": ["terrain"]}
    assert effects["detail"] == {"normals": True, "msaa": None, "mask": []}
    assert effects["thin"] == {"normals": False, "msaa": 4, "mask": []}
    assert effects["cornell-box"] == {"normals": False, "msaa": None, "mask": []}
    for name in BUILTIN:
        scene = get_scene(name)
        assert len(scene.views) >= 3 and scene.radius > 0
        shapes = scene.shapes()
        assert set(scene.mask) <= set(shapes)
    detail = get_scene("detail")
    assert detail.depth_shapes is not None
    assert set(detail.depth_shapes()) == set(detail.shapes())  # base and displaced copies


def test_views_argument_and_stems():
    one = get_scene("crevices", views=1)
    assert len(one.views) == 1 and one.stem(0) == "crevices"
    two = get_scene("crevices", views=2)
    assert two.stem(1) == "crevices.view1"
    assert two.views == get_scene("crevices").views[:2]
    for bad in (0, -1, 4, 1.5, True):
        with pytest.raises(SceneError):
            get_scene("crevices", views=bad)
    with pytest.raises(SceneError):
        two.stem(2)
    with pytest.raises(SceneError, match="unknown scene"):
        get_scene("nope")
    with pytest.raises(SceneError, match="not found"):
        get_scene("/no/such/file.xml")


def test_scene_hash_tracks_content():
    base = get_scene("crevices")
    h = scene_hash(base)
    assert h == scene_hash(get_scene("crevices")) and len(h) == 64
    # fewer views do not change the hash of the kept view; a changed view does
    assert scene_hash(base, 0) == scene_hash(base.with_views(1), 0)
    assert scene_hash(base, 0) != scene_hash(base, 1)
    moved = dataclasses.replace(
        base, views=(dataclasses.replace(base.views[0], fov=61.0), *base.views[1:])
    )
    assert scene_hash(moved, 0) != scene_hash(base, 0)
    assert scene_hash(moved, 1) == scene_hash(base, 1)
    # effects, default radius and geometry
    assert scene_hash(dataclasses.replace(base, msaa=2)) != h
    assert scene_hash(dataclasses.replace(base, normals=True)) != h
    assert scene_hash(dataclasses.replace(base, radius=0.4)) != h
    shapes = dict(base.shapes())
    shapes["sphere_big"] = {**shapes["sphere_big"], "radius": 0.51}
    assert scene_hash(dataclasses.replace(base, shapes=lambda: shapes)) != h
    shapes = dict(base.shapes())
    shapes["box_rotated"] = box((0.0, 0.3, 1.5), (0.6, 0.6, 0.6), rot_y=31.0)
    assert scene_hash(dataclasses.replace(base, shapes=lambda: shapes)) != h
    # the name is not content
    assert scene_hash(dataclasses.replace(base, name="other")) == h
    hashes = {scene_hash(get_scene(n)) for n in BUILTIN}
    assert len(hashes) == len(BUILTIN)


def test_scene_validation():
    view = View(origin=(0, 0, -1), target=(0, 0, 0))
    shapes = lambda: {"p": quad((0, 0, 0), (1, 0, 0), (0, 1, 0))}
    Scene(name="ok", shapes=shapes, views=(view,), radius=0.5, msaa=8)
    bad = [
        dict(radius=0.0),
        dict(radius=float("nan")),
        dict(msaa=3),
        dict(msaa=1),
        dict(views=()),
        dict(name="../escape"),
        dict(shapes=None),
    ]
    for kw in bad:
        with pytest.raises(SceneError):
            Scene(**{"name": "ok", "shapes": shapes, "views": (view,), "radius": 0.5, **kw})
    for kw in (dict(fov=0.0), dict(near=0.0), dict(near=2.0, far=1.0), dict(target=(0, 0, -1))):
        with pytest.raises(SceneError):
            View(**{"origin": (0, 0, -1), "target": (0, 0, 0), **kw})


def test_meshes_are_closed_and_consistent():
    for mesh in (box((0, 0, 0), (1, 2, 3), rot_y=20), cylinder((0, 0, 0), (0, 1, 0), 0.2, 1.0)):
        assert mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.uint32
        assert not mesh.vertices.flags.writeable
    b = box((1, 2, 3), (1, 2, 3))
    np.testing.assert_allclose(b.vertices.min(0), [0.5, 1.0, 1.5])
    np.testing.assert_allclose(b.vertices.max(0), [1.5, 3.0, 4.5])
    # outward winding: the face normals point away from the centre
    v = b.vertices.astype(np.float64)
    f = b.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centroid = v[f].mean(1) - [1, 2, 3]
    assert (np.sum(n * centroid, 1) > 0).all()
    s = displaced_sphere((0, 0, 0), 1.0, lambda d: 0.0 * d[:, 0], 16, 32)
    np.testing.assert_allclose(np.linalg.norm(s.vertices, axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(np.sum(s.normals * s.vertices, 1), 1.0, atol=0.02)
    with pytest.raises(ValueError):
        MeshData(np.zeros((3, 3)), np.array([[0, 1, 3]]))


#: Two sensors over a floor and a ball whose radius is SIZE (replaced before loading).
XML = (Path(__file__).parent / "data" / "scenes" / "two_sensors.xml").read_text(encoding="utf-8")


def test_xml_scene_views_from_sensors(tmp_path):
    path = tmp_path / "my scene.xml"
    path.write_text(XML.replace("SIZE", "0.5"))
    scene = get_scene(str(path))
    assert scene.name == "my_scene" and len(scene.views) == 2
    assert scene.effects == {"normals": False, "msaa": None, "mask": []}
    a, b = scene.views
    np.testing.assert_allclose(a.origin, (0, 1, -4), atol=1e-6)
    forward = np.subtract(a.target, a.origin)
    np.testing.assert_allclose(
        forward / np.linalg.norm(forward),
        np.array([0, -0.5, 4]) / np.linalg.norm([0, -0.5, 4]),
        atol=1e-5,
    )
    assert a.fov == pytest.approx(45.0) and a.near == pytest.approx(0.1) and a.far == 50.0
    assert b.fov == pytest.approx(30.0)
    assert get_scene(str(path), views=1).views == (a,)
    h = scene_hash(scene, 0)
    path.write_text(XML.replace("SIZE", "0.6"))
    assert scene_hash(get_scene(str(path)), 0) != h
    masked = load_xml(path, mask=("floor",), radius=0.2)
    assert masked.mask == ("floor",) and masked.radius == 0.2
    with pytest.raises(SceneError, match="unknown shape"):
        load_xml(path, mask=("nothing",))
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='nonexistent'/></scene>")
    with pytest.raises(SceneError):
        get_scene(str(bad))
