"""The shaders `hdao-fit` leaves beside params.json, written atomically."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from .._atomic import atomic_path
from ._emit import emit

#: File name -> (language, stage): HLSL and WGSL hold every stage; GLSL's file is the compute
#: form (Godot 4's compositor effects run compute shaders).
SHADER_FILES: dict[str, tuple[str, str | None]] = {
    "hdao.hlsl": ("hlsl", None),
    "hdao.glsl": ("glsl", "compute"),
    "hdao.wgsl": ("wgsl", None),
}


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def shader_texts(
    params: str | os.PathLike | Mapping[str, Any],
    *,
    mask: bool = False,
    depth_kind: str | None = None,
) -> dict[str, str]:
    """File name -> text of the three shaders (baked constants) for `params` (a params.json
    path or mapping, e.g. before it is written); `depth_kind` None: the one its ground truth
    records, else linear; normals as fitted."""
    return {name: emit(params, lang, stage=stage, mask=mask, depth_kind=depth_kind)
            for name, (lang, stage) in SHADER_FILES.items()}


def write_shaders(
    params: str | os.PathLike | Mapping[str, Any],
    out_dir: str | os.PathLike,
    *,
    mask: bool = False,
    depth_kind: str | None = None,
) -> list[str]:
    """Write hdao.hlsl, hdao.glsl and hdao.wgsl (`shader_texts`) into `out_dir`; returns their
    paths. Every text is emitted before any file is written, so a bad params leaves no file."""
    texts = shader_texts(params, mask=mask, depth_kind=depth_kind)
    paths = []
    for name, text in texts.items():
        path = os.path.join(os.fspath(out_dir), name)
        write_text_atomic(path, text)
        paths.append(path)
    return paths
