"""The HDAO10.1 sample pattern: rings of 2x2 gathers, lane order, weights and totals (NumPy only).

Offsets are screen texels: (x, y) is x columns right and y rows down. Everything here is the
framework-free recipe; the backends only slice and do arithmetic on what `recipe` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._errors import ParameterError

#: Gather offsets per ring, at the 1024x768 reference pattern.
RINGS: tuple[tuple[tuple[int, int], ...], ...] = (
    ((1, -1), (0, 1)),
    ((0, 3), (2, 1), (3, -1), (1, -3)),
    ((1, -5), (3, -3), (5, -1), (4, 1), (2, 3), (0, 5)),
    ((0, 7), (2, 5), (4, 3), (6, 1), (7, -1), (5, -3), (3, -5), (1, -7)),
)

#: Lane offsets inside a 2x2 gather (lanes x, y, z, w), as gather4 returns them.
LANES: tuple[tuple[int, int], ...] = ((0, 1), (1, 1), (1, 0), (0, 0))

#: Lane weights (x, y, z, w) of each gather, ring by ring, in RINGS order: the sample's constants.
WEIGHTS: tuple[tuple[tuple[float, float, float, float], ...], ...] = (
    ((1.00000, 0.50000, 0.44721, 0.70711), (0.50000, 0.44721, 0.70711, 1.00000)),
    (
        (0.30000, 0.29104, 0.37947, 0.40000),
        (0.42426, 0.33282, 0.37947, 0.53666),
        (0.40000, 0.30000, 0.29104, 0.37947),
        (0.53666, 0.42426, 0.33282, 0.37947),
    ),
    (
        (0.31530, 0.29069, 0.24140, 0.25495),
        (0.36056, 0.29069, 0.26000, 0.30641),
        (0.26000, 0.21667, 0.21372, 0.25495),
        (0.29069, 0.24140, 0.25495, 0.31530),
        (0.29069, 0.26000, 0.30641, 0.36056),
        (0.21667, 0.21372, 0.25495, 0.26000),
    ),
    (
        (0.17500, 0.17365, 0.19799, 0.20000),
        (0.22136, 0.20870, 0.24010, 0.25997),
        (0.24749, 0.21864, 0.24010, 0.28000),
        (0.22136, 0.19230, 0.19799, 0.23016),
        (0.20000, 0.17500, 0.17365, 0.19799),
        (0.25997, 0.22136, 0.20870, 0.24010),
        (0.28000, 0.24749, 0.21864, 0.24010),
        (0.23016, 0.22136, 0.19230, 0.19799),
    ),
)

#: Normalisation totals per quality (QUALITIES order): the sample's constants (from unrounded
#: weights).
TOTAL_WEIGHTS: tuple[float, ...] = (5.30864, 11.39610, 17.92677, 24.93639)

#: Normal rejection test: pair offsets (not kernel-scaled); each mirror is -(offset + (1, 1)).
NORMAL_PAIRS: tuple[tuple[int, int], ...] = ((1, 8), (8, -1), (5, 4), (4, -4))

#: Direct3D standard MSAA sample positions, 1/16 pixel from the pixel centre (x right, y down).
MSAA_POSITIONS: dict[int, tuple[tuple[int, int], ...]] = {
    1: ((0, 0),),
    2: ((4, 4), (-4, -4)),
    4: ((-2, -6), (6, -2), (-6, 2), (2, 6)),
    8: ((1, -3), (-1, 3), (5, 1), (-3, -5), (-5, 5), (-7, -1), (3, 7), (7, -7)),
}

#: The quality levels: quality q runs the first q rings.
QUALITIES: tuple[int, ...] = tuple(range(1, len(RINGS) + 1))

#: The largest kernel scale per axis: it keeps every ring offset (at most the largest RINGS
#: coordinate times the scale, plus 1 texel) far inside the kernels' 32-bit texel offsets.
MAX_KERNEL_SCALE = 65536.0
REFERENCE_SIZE = (1024, 768)


def check_quality(quality: object) -> int:
    expected = f"quality: expected an int in {QUALITIES[0]}..{QUALITIES[-1]}"
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)):
        raise ParameterError(f"{expected}, got {quality!r}")
    if int(quality) not in QUALITIES:
        raise ParameterError(f"{expected}, got {quality}")
    return int(quality)


def default_kernel_scale(width: int, height: int) -> tuple[float, float]:
    """The shader's scale: the 1024x768 footprint kept the same size relative to the screen."""
    return (width / REFERENCE_SIZE[0], height / REFERENCE_SIZE[1])


def check_kernel_scale(kernel_scale: object, width: int, height: int) -> tuple[float, float]:
    if kernel_scale is None:
        return default_kernel_scale(width, height)
    try:
        sx, sy = (float(v) for v in kernel_scale)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ParameterError(
            f"kernel_scale: expected None or a (sx, sy) pair of floats, got {kernel_scale!r}"
        ) from None
    # v - v == 0: finite, and traceable (torch.compile(dynamic=True) passes symbolic floats)
    if not (sx - sx == 0 and sy - sy == 0) or sx < 0 or sy < 0:
        raise ParameterError(f"kernel_scale: expected finite values >= 0, got ({sx}, {sy})")
    if sx > MAX_KERNEL_SCALE or sy > MAX_KERNEL_SCALE:
        raise ParameterError(f"kernel_scale: expected values <= {MAX_KERNEL_SCALE:g}, got "
                             f"({sx}, {sy})")
    return (sx, sy)


def round_offset(scale: tuple[float, float], offset: tuple[int, int]) -> tuple[int, int]:
    """r = floor(scale * offset + 0.5) per axis."""
    return (
        math.floor(scale[0] * offset[0] + 0.5),
        math.floor(scale[1] * offset[1] + 0.5),
    )


@dataclass(frozen=True)
class Recipe:
    """Everything the backends need for one (quality, kernel scale) pair.

    gathers: per gather, the rounded top-left offset r = (rx, ry) of its quad; the four lanes are
        r + LANES[i], the twin texels -(r + LANES[i]).
    weights: (G, 4) float64 lane weights, in the same order.
    total: the normalisation total for the quality.
    pad: the clamp-to-edge padding (texels) every shifted view needs: max |r| + 1.
    """

    quality: int
    kernel_scale: tuple[float, float]
    gathers: tuple[tuple[int, int], ...]
    weights: np.ndarray
    total: float
    pad: int

    @property
    def n_gathers(self) -> int:
        return len(self.gathers)


def recipe(quality: int, kernel_scale: tuple[float, float]) -> Recipe:
    quality = check_quality(quality)
    gathers: list[tuple[int, int]] = []
    weights: list[tuple[float, ...]] = []
    for ring in range(quality):
        for offset, w in zip(RINGS[ring], WEIGHTS[ring], strict=True):
            gathers.append(round_offset(kernel_scale, offset))
            weights.append(w)
    pad = max(max(abs(rx), abs(ry)) for rx, ry in gathers) + 1
    return Recipe(
        quality=quality,
        kernel_scale=tuple(kernel_scale),  # type: ignore[arg-type]
        gathers=tuple(gathers),
        weights=np.asarray(weights, dtype=np.float64),
        total=TOTAL_WEIGHTS[quality - 1],
        pad=pad,
    )


#: Padding the normal rejection test needs: the largest |offset| of a pair or its mirror.
NORMAL_PAD = max(max(abs(x), abs(y), abs(x + 1), abs(y + 1)) for x, y in NORMAL_PAIRS)
