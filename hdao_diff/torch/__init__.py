"""hdao-diff's torch backend: (B, C, H, W) tensors, like kornia."""

from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao
from ._module import HDAO

__all__ = ["HDAO", "hdao", "linearize_depth", "resolve_msaa"]
