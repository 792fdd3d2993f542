"""Effect selection: which optional inputs are present decides which parts of the op exist."""

from __future__ import annotations

from dataclasses import dataclass

from ._errors import ParameterError
from ._pattern import MSAA_POSITIONS


@dataclass(frozen=True)
class Effects:
    """The optional effects of one HDAO evaluation (or one scene).

    normals: the normal-offset valley test and the normal rejection test run.
    mask: a per-pixel mask restricts where HDAO applies.
    msaa: number of depth samples per pixel resolved before the pass (None: single-sample).
    """

    normals: bool = False
    mask: bool = False
    msaa: int | None = None

    def __post_init__(self) -> None:
        if self.msaa is not None and self.msaa not in MSAA_POSITIONS:
            raise ParameterError(
                f"msaa: expected None or one of {sorted(MSAA_POSITIONS)} samples, got {self.msaa}"
            )

    @property
    def normalisation(self) -> int:
        """k in occlusion = S / (k * total): 2 without normals, 3 with."""
        return 3 if self.normals else 2

    def names(self) -> list[str]:
        out = []
        if self.normals:
            out.append("normals")
        if self.mask:
            out.append("mask")
        if self.msaa:
            out.append(f"msaa{self.msaa}")
        return out
