"""What the module tests share: options, parameter values, small scenes, a params.json dict, the
depth encoding at the modules' near and far planes, and torch batches of the scenes."""

from __future__ import annotations

import functools

import numpy as np

from tests.helpers import scenes

__all__ = ["ALL", "FAR", "KW", "NEAR", "OTHER", "SOFT", "batch", "encode", "params_dict", "scene"]

KW = dict(quality=2, kernel_scale=(1.0, 1.0))
SOFT = 0.3
ALL = ("reject_radius", "accept_radius", "intensity", "normal_scale", "accept_angle")
# Parameters of synthetic targets: away from the sample's defaults (0.07, 0.00312, 2.14, 0.3, 0.98).
OTHER = dict(reject_radius=0.15, accept_radius=0.006, intensity=3.5, normal_scale=0.1,
             accept_angle=0.9)
NEAR, FAR = 0.5, 20.0


@functools.cache
def scene(seed: int = 11, sky: bool = True):
    """(z, normals, mask) numpy: 16 x 16 float32 camera Z, (3, 16, 16) normals, bool mask."""
    z = scenes.random_field(16, 16, seed=seed)
    if sky:
        z = scenes.add_sky(z, "corner")
    n = scenes.normals_from_depth(z)
    n[:, :8] += 0.3 * np.random.default_rng(seed).standard_normal((3, 8, 16))  # rough half
    return z.astype(np.float32), n.astype(np.float32), scenes.random_mask(16, 16, seed=seed)


def batch(b: int = 2, sky: bool = True):
    """(B, 1, H, W) z, (B, 3, H, W) normals, (B, 1, H, W) mask as torch tensors."""
    import torch

    items = [scene(11 + i, sky) for i in range(b)]
    z = torch.from_numpy(np.stack([i[0] for i in items]))[:, None]
    n = torch.from_numpy(np.stack([i[1] for i in items]))
    m = torch.from_numpy(np.stack([i[2] for i in items]))[:, None]
    return z, n, m


def encode(z: np.ndarray, kind: str) -> np.ndarray:
    """Camera Z -> depth buffer values at this module's near and far planes."""
    return scenes.encode_depth(z, kind, NEAR, FAR)


def params_dict(**over):
    d = dict(reject_radius=0.1, accept_radius=0.004, intensity=2.5, quality=2,
             kernel_scale=[1.0, 1.0], resolution=[16, 16], normal_scale=0.25, accept_angle=0.95)
    d.update(over)
    return d
