"""The torch module's optional depth-aware blur of the AO: its options and kornia's filter."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch

from .._errors import ParameterError
from .._params import check_choice


@dataclass(frozen=True)
class Blur:
    """Depth-aware blur of the AO: kornia's joint bilateral filter guided by camera Z.

    kernel_size: odd window size in pixels. sigma_color: camera-Z difference scale of the range
    weight; None uses the current reject radius (a depth step larger than it is another surface,
    the same scale the valley test uses), detached so the blur does not train the radius.
    sigma_space: spatial sigma in pixels; None is kernel_size / 4. border_type: kornia's padding;
    "replicate" is HDAO's clamp-to-edge.
    """

    kernel_size: int = 5
    sigma_color: float | None = None
    sigma_space: float | None = None
    border_type: str = "replicate"

    def __post_init__(self) -> None:
        k = self.kernel_size
        if isinstance(k, bool) or not isinstance(k, int) or k < 1 or k % 2 == 0:
            raise ParameterError(f"blur.kernel_size: expected an odd int >= 1, got {k!r}")
        for name in ("sigma_color", "sigma_space"):
            s = getattr(self, name)
            if s is not None:
                ok = isinstance(s, (int, float)) and not isinstance(s, bool)
                if not ok or not (math.isfinite(s) and s > 0):
                    raise ParameterError(f"blur.{name}: expected None or a float > 0, got {s!r}")
        check_choice("blur.border_type", self.border_type,
                     ("constant", "reflect", "replicate", "circular"))

    @property
    def space(self) -> float:
        return self.kernel_size / 4.0 if self.sigma_space is None else float(self.sigma_space)


def check_blur(blur: object) -> Blur | None:
    """None / False: off. True: the defaults. An int: the kernel size. A mapping: Blur's fields."""
    if blur is None or blur is False:
        return None
    if blur is True:
        return Blur()
    if isinstance(blur, Blur):
        return blur
    if isinstance(blur, int):
        return Blur(kernel_size=blur)
    if isinstance(blur, Mapping):
        unknown = sorted(set(blur) - {"kernel_size", "sigma_color", "sigma_space", "border_type"})
        if unknown:
            raise ParameterError(
                f"blur: unknown option(s) {unknown}; expected kernel_size, sigma_color, "
                "sigma_space, border_type"
            )
        return Blur(**blur)
    raise ParameterError(
        f"blur: expected None, True, an odd kernel size or a dict of options, got {blur!r}"
    )


def blur_ao(cfg: Blur, ao, z, reject, mask):
    """`ao` blurred as `cfg` says, guided by camera Z `z`; sky and masked-out pixels stay 1."""
    from kornia.filters import joint_bilateral_blur  # kornia is needed only with a blur

    fin = torch.isfinite(z)
    if cfg.sigma_color is None:
        sigma = reject.detach().reshape(1).to(ao.dtype)
    else:
        sigma = torch.full((1,), cfg.sigma_color, dtype=ao.dtype, device=ao.device)
    # kornia differences the guide, and inf - inf is NaN: sky becomes a finite Z so far
    # beyond every surface that its range weight underflows to exactly 0.
    far = torch.where(fin, z, 0.0).amax(dim=(-2, -1), keepdim=True).detach() + 64 * sigma
    guide = torch.where(fin, z, far)
    out = joint_bilateral_blur(ao, guide, cfg.kernel_size, sigma, (cfg.space, cfg.space),
                               border_type=cfg.border_type)
    keep = fin if mask is None else fin & mask.to(fin.device)
    return torch.where(keep, out, 1.0)
