"""hdao-diff's JAX backend: unbatched (H, W) arrays, batched with `jax.vmap`, like equinox."""

from ._depth import linearize_depth, resolve_msaa
from ._hdao import hdao
from ._module import HDAO

__all__ = ["HDAO", "hdao", "linearize_depth", "resolve_msaa"]
