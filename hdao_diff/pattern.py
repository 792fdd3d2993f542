"""The HDAO10.1 sample pattern, public: its tables (rings of gathers, lane order, weights,
totals, normal-test pairs, MSAA sample positions) and the recipe of one (quality, kernel scale)."""

from ._pattern import (
    LANES,
    MSAA_POSITIONS,
    NORMAL_PAIRS,
    RINGS,
    TOTAL_WEIGHTS,
    WEIGHTS,
    Recipe,
    recipe,
)

__all__ = [
    "LANES",
    "MSAA_POSITIONS",
    "NORMAL_PAIRS",
    "RINGS",
    "TOTAL_WEIGHTS",
    "WEIGHTS",
    "Recipe",
    "recipe",
]
