"""`hdao`: the HDAO pass on batched torch tensors (B, C, H, W)."""

from __future__ import annotations

import torch

from .. import _frontend
from .._params import DEFAULTS
from . import _compiled, _inputs, _ops, _run


def hdao(
    z: torch.Tensor,
    reject_radius: float | torch.Tensor = DEFAULTS["reject_radius"],
    accept_radius: float | torch.Tensor = DEFAULTS["accept_radius"],
    intensity: float | torch.Tensor = DEFAULTS["intensity"],
    quality: int = 4,
    kernel_scale: tuple[float, float] | None = None,
    normals: torch.Tensor | None = None,
    normal_scale: float | torch.Tensor = DEFAULTS["normal_scale"],
    accept_angle: float | torch.Tensor = DEFAULTS["accept_angle"],
    mask: torch.Tensor | None = None,
    temperature: float | None = None,
    kernel: str | None = None,
    pixels: torch.Tensor | None = None,
) -> torch.Tensor:
    """HDAO ambient occlusion of camera-space Z.

    Args:
        z: (B, 1, H, W) camera-space Z (positive, away from the camera); +inf is sky (AO = 1).
        reject_radius, accept_radius, intensity: the sample's parameters (floats or 0-d tensors).
        quality: number of sample rings, one of `hdao_diff.QUALITIES` (quality q gathers the first
            q rings of the pattern, `hdao_diff._pattern.RINGS`).
        kernel_scale: None for the shader's (W/1024, H/768), or an explicit (sx, sy).
        normals: optional (B, 3, H, W) camera-space normals (normalised here; zero = none).
        normal_scale, accept_angle: the normals path's parameters (used only with normals).
        mask: optional (B, 1, H, W) bool, True where HDAO applies; False pixels get AO = 1.
        temperature: None for the exact (hard) shader; a float > 0 for the soft, differentiable
            valley test, dimensionless and relative to each radius (see `_params.soft_scales`).
        kernel: None (HDAO_KERNEL, default "auto"), "auto", "native", "compiled" or "plain":
            which implementation runs (see `hdao_diff.kernel_info`).
        pixels: optional (N,) int64 flat output-pixel indices `row * W + col`, sorted and
            unique: the AO at those pixels only, the same values as the whole image's there
            (the depth, normals and mask stay whole: each pixel gathers its neighbours, and
            gradients reach every texel the selected pixels read). A sample of a large image
            for a loss, as `hdao-fit --pixels` uses. Bad indices raise ShapeError (not 1-D),
            DTypeError (not int64) or ParameterError (out of range, unsorted, duplicated).

    Returns:
        (B, 1, H, W) AO in [0, 1]; float64 for float64 input, else float32. With `pixels`:
        (B, N), the AO at those pixels.
    """
    a = _frontend.prepare(_inputs, ("B",), True, z, reject_radius, accept_radius, intensity,
                          quality, kernel_scale, normals, normal_scale, accept_angle, mask,
                          temperature, pixels)
    # memory-lean backward, compiled on large images
    ao = _run.run_kernel(kernel, _ops, *a.args, gather_loop=_compiled.gather_loop, **a.kwargs)
    return ao if pixels is not None else ao[:, None]
