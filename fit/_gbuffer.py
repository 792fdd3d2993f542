"""The ground-truth record of one view: :class:`GBuffer` and its EXR channel layout."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .scenes import Scene

__all__ = ["GBuffer", "expected_channels"]


@dataclass
class GBuffer:
    """One view's ground truth; float32 arrays, (H, W) unless noted.

    ``z``: camera-space Z (+inf on sky); ``ao``, ``ao_var``; ``valid`` (1 hit, 0 sky);
    ``normals`` (3, H, W) camera-space unit normals, facing the viewer (nz < 0), 0 on sky, only
    when the scene declares normals; ``mask`` 1 where HDAO applies, 0 on the declared meshes,
    only when declared; ``msaa`` (S, H, W) camera Z per MSAA sample in D3D standard order, only
    when declared; ``meta`` the sidecar dict.
    """

    z: np.ndarray
    ao: np.ndarray
    ao_var: np.ndarray
    valid: np.ndarray
    normals: np.ndarray | None = None
    mask: np.ndarray | None = None
    msaa: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.z.shape  # type: ignore[return-value]

    def channels(self) -> dict[str, np.ndarray]:
        """EXR channels: ``Z AO AO.var valid`` and, when present, ``N.X N.Y N.Z mask MSAA.k``."""
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
        out = {"Z": f32(self.z), "AO": f32(self.ao), "AO.var": f32(self.ao_var)}
        out["valid"] = f32(self.valid)
        if self.normals is not None:
            for k, axis in enumerate("XYZ"):
                out[f"N.{axis}"] = f32(self.normals[k])
        if self.mask is not None:
            out["mask"] = f32(self.mask)
        if self.msaa is not None:
            for k in range(self.msaa.shape[0]):
                out[f"MSAA.{k}"] = f32(self.msaa[k])
        return out

    @classmethod
    def from_channels(
        cls, channels: dict[str, np.ndarray], meta: dict[str, Any] | None = None
    ) -> GBuffer:
        """Inverse of :meth:`channels`; missing required channels raise ``KeyError``."""
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
        normals = None
        if "N.X" in channels:
            normals = np.stack([f32(channels[f"N.{a}"]) for a in "XYZ"])
        msaa = None
        if "MSAA.0" in channels:
            n = 0
            while f"MSAA.{n}" in channels:
                n += 1
            msaa = np.stack([f32(channels[f"MSAA.{k}"]) for k in range(n)])
        return cls(
            z=f32(channels["Z"]),
            ao=f32(channels["AO"]),
            ao_var=f32(channels["AO.var"]),
            valid=f32(channels["valid"]),
            normals=normals,
            mask=f32(channels["mask"]) if "mask" in channels else None,
            msaa=msaa,
            meta=dict(meta or {}),
        )



def expected_channels(scene: Scene) -> set[str]:
    """The channel names a render of ``scene`` has (its declared effects decide the extras)."""
    names = {"Z", "AO", "AO.var", "valid"}
    if scene.normals:
        names |= {"N.X", "N.Y", "N.Z"}
    if scene.mask:
        names.add("mask")
    if scene.msaa:
        names |= {f"MSAA.{k}" for k in range(scene.msaa)}
    return names
