"""The fit's choices and the bounds of the commands' numeric arguments, import-light: the
commands' argument parsers read them without loading JAX (so that parsing, and a Ctrl-C
during it, stays quick).

Every float the fit computes with ends in float32, so a float argument must be a normal
float32 (`FLOAT32_RANGE`) besides its own range.
"""

from __future__ import annotations

from hdao_diff import QUALITIES
from hdao_diff.pattern import RINGS

#: Fitting resolution and ground-truth rays per pixel of a plain ``hdao-fit``.
DEFAULT_RESOLUTION = (128, 128)
DEFAULT_SPP = 256

#: What the error compares: AO itself, or AO after the sRGB transfer (what a viewer sees).
LOSSES = ("linear", "srgb")

#: The solvers ``hdao-fit --solver`` takes.
SOLVERS = ("lm", "gn", "dogleg", "bfgs")

#: The HDAO qualities (rings), from the pattern's tables.
QUALITY_CHOICES = tuple(QUALITIES)

#: Smallest normal and largest finite float32.
FLOAT32_RANGE = (1.1754943508222875e-38, 3.4028234663852886e38)

#: Largest image side a render or fit takes (per axis).
MAX_SIDE = 16384

#: The farthest texel the pattern reads at kernel scale 1: its outermost gather offset plus
#: the quad's second texel.
PATTERN_REACH = max(max(abs(x), abs(y)) for ring in RINGS for x, y in ring) + 1

#: Largest kernel scale: the pattern then reaches across the largest image; beyond it every
#: outer sample is the clamped edge.
MAX_KERNEL_SCALE = MAX_SIDE / PATTERN_REACH

#: Horizontal field of view of a pinhole camera, in degrees (``--fov``).
FOV_RANGE = (1.0, 179.0)

#: Rays per pixel of a render (``--spp``): 1/sqrt(N) noise is under 0.4 % at the top.
SPP_RANGE = (1, 1 << 16)

#: Random seeds (``--seed``): non-negative 64-bit integers.
SEED_RANGE = (0, (1 << 63) - 1)

#: Most views of one scene a command renders or fits (``--views``).
MAX_VIEWS = 1024

#: Pixels a view's sample may hold (``hdao-fit --pixels``): up to every pixel of the largest
#: image.
PIXELS_RANGE = (1, MAX_SIDE * MAX_SIDE)

#: ``hdao-fit``'s default pixel budget, ``--pixels auto``: `AUTO_TOTAL_PIXELS` shared by the
#: views of one parameter set, at least `AUTO_VIEW_PIXELS` a view. The fit's precision follows
#: the pixels of all its views together: one view gets the total, whose fitted constants' and
#: grid's full-image errors stay within 0.2% of an all-pixels fit's (README, Pixel budget), and
#: many views share it, so a level of engine-resolution views fits in about a minute. Views of
#: fewer counted pixels are fitted whole, as without a budget.
AUTO = "auto"
AUTO_TOTAL_PIXELS = 100_000
AUTO_VIEW_PIXELS = 25_000
DEFAULT_PIXELS: int | str | None = AUTO


def view_budget(pixels: int | str | None, n_views: int) -> int | None:
    """The per-view budget of a parameter set over ``n_views`` views: ``pixels`` itself (an int,
    or None: every pixel), or for `AUTO` the total shared out (rounded up), at least
    `AUTO_VIEW_PIXELS`."""
    if pixels != AUTO:
        return pixels  # type: ignore[return-value]
    return max(AUTO_VIEW_PIXELS, -(-AUTO_TOTAL_PIXELS // max(int(n_views), 1)))
