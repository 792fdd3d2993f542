"""OpenEXR 3.x I/O (``OpenEXR.File``), JSON sidecars and atomic writes.

- :func:`write_exr` writes a dict of (H, W) channels, atomically (temp file + ``os.replace``).
  Channels must be float32, float16 or uint32; they are passed on C-contiguous (a strided view
  would otherwise be written scrambled without an error); bool and float64 are refused rather
  than converted silently.
- :func:`read_exr` reads every channel of a scanline or tiled single-part EXR as separate
  (H, W) arrays; a missing, corrupt or truncated file raises :class:`EXRError`.
- :func:`write_json` / :func:`read_json`: the sidecars, also atomic.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import OpenEXR  # at import: a Ctrl-C must never land in its first, lazy import

from hdao_diff import atomic_path

__all__ = [
    "EXRError",
    "atomic_path",
    "read_exr",
    "read_json",
    "write_exr",
    "write_json",
]

_ALLOWED = (np.dtype(np.float32), np.dtype(np.float16), np.dtype(np.uint32))


class EXRError(ValueError):
    """An EXR file that cannot be read (missing, corrupt, truncated) or channels not writable."""

    def __init__(self, path: str | os.PathLike[str] | None, message: str) -> None:
        self.path = None if path is None else os.fspath(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


def _check_channels(channels: Mapping[str, Any]) -> dict[str, np.ndarray]:
    if not channels:
        raise EXRError(None, "no channels to write")
    out: dict[str, np.ndarray] = {}
    shape = None
    for name, value in channels.items():
        if not isinstance(name, str) or not name:
            raise EXRError(None, f"channel names must be non-empty strings, got {name!r}")
        a = np.asarray(value)
        if a.dtype not in _ALLOWED:
            raise EXRError(
                None,
                f"channel {name!r} has dtype {a.dtype}; EXR channels must be float32, float16 "
                "or uint32 (convert explicitly)",
            )
        if a.ndim != 2:
            raise EXRError(None, f"channel {name!r} must be 2-D (H, W), got shape {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise EXRError(None, f"channel {name!r} has shape {a.shape}, others {shape}")
        out[name] = np.ascontiguousarray(a)
    assert shape is not None
    if 0 in shape:
        raise EXRError(None, f"channels have an empty shape {shape}")
    return out


def write_exr(
    path: str | os.PathLike[str],
    channels: Mapping[str, np.ndarray],
    compression: str = "zip",
) -> None:
    """Write ``channels`` (name -> (H, W) float32/float16/uint32) to ``path`` atomically.

    ``compression`` is ``"zip"`` (default, lossless), ``"piz"`` or ``"none"``.
    """
    modes = {
        "zip": OpenEXR.ZIP_COMPRESSION,
        "piz": OpenEXR.PIZ_COMPRESSION,
        "none": OpenEXR.NO_COMPRESSION,
    }
    if compression not in modes:
        raise EXRError(path, f"unknown compression {compression!r}; use one of {sorted(modes)}")
    data = _check_channels(channels)
    header = {"compression": modes[compression], "type": OpenEXR.scanlineimage}
    with atomic_path(path, ".exr") as tmp:
        try:
            OpenEXR.File(header, data).write(tmp)
        except Exception as exc:
            raise EXRError(path, f"OpenEXR could not write the file: {exc}") from exc


def read_exr(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """All channels of the EXR at ``path``, name -> (H, W) array (dtype as stored).

    Raises :class:`EXRError` (a ``ValueError``) naming the path when the file is missing,
    not an EXR, corrupt or truncated, or has no channels.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise EXRError(path, "no such file")
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic != b"\x76\x2f\x31\x01":
            raise EXRError(path, "not an OpenEXR file (bad magic number)")
        f = OpenEXR.File(path, separate_channels=True)
        out = {}
        for name, channel in f.channels().items():
            pixels = channel.pixels
            if pixels is None:
                raise EXRError(path, f"channel {name!r} has no pixel data")
            out[name] = np.ascontiguousarray(pixels)
    except EXRError:
        raise
    except Exception as exc:
        raise EXRError(path, f"corrupt or truncated EXR ({type(exc).__name__}: {exc})") from exc
    if not out:
        raise EXRError(path, "the EXR has no channels")
    shapes = {a.shape for a in out.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise EXRError(path, f"channels have inconsistent shapes {sorted(shapes)}")
    return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        if not math.isfinite(value):
            raise ValueError(f"sidecar value {value} is not finite")
        return value
    return obj


def write_json(path: str | os.PathLike[str], data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON, atomically."""
    text = json.dumps(_jsonable(data), indent=2, sort_keys=True, allow_nan=False) + "\n"
    with atomic_path(path, ".json") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write a text file (HLSL, Markdown) atomically."""
    with atomic_path(path, os.path.splitext(os.fspath(path))[1]) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)


def read_json(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The JSON object at ``path``, or ``None`` when it is missing or not a valid JSON object."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
