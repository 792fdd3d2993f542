"""hdao-diff: AMD's HDAO screen-space ambient occlusion, exact and differentiable.

The top-level package is framework-free: the parameters (names, defaults, ranges, the
unconstrained map), the params.json format and the errors. The operators and modules live in
`hdao_diff.torch` and `hdao_diff.jax` (importing this package imports neither); the sample
pattern's tables in `hdao_diff.pattern`.
"""

from ._atomic import atomic_path
from ._dispatch import KERNELS, KernelUnavailableError, kernel_info, release_native_scratch
from ._effects import Effects
from ._errors import DTypeError, HDAOError, NonFiniteError, ParameterError, ShapeError
from ._params import (
    ACCEPT_FLOOR,
    DEFAULTS,
    DEPTH_KINDS,
    MSAA_MODES,
    NORMAL_PARAMS,
    PARAM_NAMES,
    check_param_value,
)
from ._params_file import (
    OPTIONAL_KEYS,
    REPORT_KEYS,
    REQUIRED_KEYS,
    load_params,
    rescale_kernel_scale,
    save_params,
)
from ._pattern import QUALITIES, default_kernel_scale
from ._reparam import from_unconstrained, to_unconstrained

__version__ = "0.1.0"

__all__ = [
    "ACCEPT_FLOOR",
    "DEFAULTS",
    "DEPTH_KINDS",
    "KERNELS",
    "MSAA_MODES",
    "NORMAL_PARAMS",
    "OPTIONAL_KEYS",
    "PARAM_NAMES",
    "QUALITIES",
    "REPORT_KEYS",
    "REQUIRED_KEYS",
    "DTypeError",
    "Effects",
    "HDAOError",
    "KernelUnavailableError",
    "NonFiniteError",
    "ParameterError",
    "ShapeError",
    "atomic_path",
    "check_param_value",
    "default_kernel_scale",
    "from_unconstrained",
    "kernel_info",
    "release_native_scratch",
    "load_params",
    "rescale_kernel_scale",
    "save_params",
    "to_unconstrained",
]
