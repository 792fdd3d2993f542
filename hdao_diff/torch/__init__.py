"""hdao-diff's torch backend: (B, C, H, W) tensors, like kornia."""

from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao

__all__ = ["hdao", "linearize_depth", "resolve_msaa"]
