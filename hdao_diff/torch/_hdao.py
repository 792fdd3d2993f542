"""`hdao`: the HDAO pass on batched torch tensors (B, C, H, W)."""

from __future__ import annotations

import torch

from .._checks import check_bool, image_size, same_size
from .._params import DEFAULTS, check_temperature
from .._pattern import check_kernel_scale, recipe
from . import _fused, _native, _ops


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
) -> torch.Tensor:
    """HDAO ambient occlusion of camera-space Z.

    Args:
        z: (B, 1, H, W) camera-space Z (positive, away from the camera); +inf is sky (AO = 1).
        reject_radius, accept_radius, intensity: the sample's parameters (floats or 0-d tensors).
        quality: number of sample rings, 1..4 (2, 6, 12, 20 gathers).
        kernel_scale: None for the shader's (W/1024, H/768), or an explicit (sx, sy).
        normals: optional (B, 3, H, W) camera-space normals (normalised here; zero = none).
        normal_scale, accept_angle: the normals path's parameters (used only with normals).
        mask: optional (B, 1, H, W) bool, True where HDAO applies; False pixels get AO = 1.
        temperature: None for the exact (hard) shader; a float > 0 for the soft, differentiable
            valley test, dimensionless and relative to each radius (see `_params.soft_scales`).
        kernel: None (HDAO_KERNEL, default "auto"), "auto", "native", "compiled" or "plain":
            which implementation runs (see `hdao_diff.kernel_info`).

    Returns:
        (B, 1, H, W) AO in [0, 1]; float64 for float64 input, else float32.
    """
    if not isinstance(z, torch.Tensor):
        raise _ops.ShapeError(f"z: expected a torch.Tensor, got {type(z).__name__}")
    image_size("z", tuple(z.shape), ("B",), 1)
    z = _ops.float_input("z", z)
    _ops.no_nan("z", z)
    b, _, h, w = z.shape
    t = check_temperature(temperature)
    rec = recipe(quality, check_kernel_scale(kernel_scale, w, h))
    p = {
        name: _ops.scalar(name, v, z)
        for name, v in (
            ("reject_radius", reject_radius),
            ("accept_radius", accept_radius),
            ("intensity", intensity),
        )
    }
    n = None
    if normals is not None:
        if not isinstance(normals, torch.Tensor):
            raise _ops.ShapeError(f"normals: expected a torch.Tensor, got {type(normals)}")
        image_size("normals", tuple(normals.shape), ("B",), 3)
        same_size("normals", (normals.shape[0], *normals.shape[2:]), "z", (b, h, w))
        n = _ops.float_input("normals", normals, z.dtype)
        _ops.no_nan("normals", n, allow_neg_inf=False)
        if _ops.eager() and not bool(torch.isfinite(n).all()):
            raise _ops.NonFiniteError("normals: expected finite values")
        p["normal_scale"] = _ops.scalar("normal_scale", normal_scale, z)
        p["accept_angle"] = _ops.scalar("accept_angle", accept_angle, z)
    m = None
    if mask is not None:
        if not isinstance(mask, torch.Tensor):
            raise _ops.ShapeError(f"mask: expected a torch.Tensor, got {type(mask)}")
        image_size("mask", tuple(mask.shape), ("B",), 1)
        same_size("mask", tuple(mask.shape), "z", tuple(z.shape))
        check_bool("mask", _ops.kind(mask), mask.dtype)
        m = mask[:, 0].to(z.device)
    ao = _native.hdao_kernel(
        kernel,
        _ops,
        z[:, 0],
        rec,
        p["reject_radius"],
        p["accept_radius"],
        p["intensity"],
        normals=n,
        normal_scale=p.get("normal_scale"),
        accept_angle=p.get("accept_angle"),
        mask=m,
        temperature=t,
        gather_loop=_fused.gather_loop,  # memory-lean backward, compiled on large images
    )
    return ao[:, None]
