"""hdao-diff's torch backend: (B, C, H, W) tensors, like kornia."""

from ._blur import Blur
from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao
from ._module import HDAO

__all__ = ["HDAO", "Blur", "hdao", "linearize_depth", "resolve_msaa"]
