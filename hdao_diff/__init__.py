"""hdao-diff: AMD's HDAO screen-space ambient occlusion, exact and differentiable.

The top-level package is framework-free: pattern tables, parameters, effects and errors. The
backends are `hdao_diff.torch` and `hdao_diff.jax`; importing this package imports neither.
"""

from ._effects import Effects
from ._errors import DTypeError, HDAOError, NonFiniteError, ParameterError, ShapeError
from ._params import (
    DEFAULTS,
    DEPTH_KINDS,
    MSAA_MODES,
    NORMAL_PARAMS,
    PARAM_NAMES,
    check_param_value,
    check_temperature,
    from_unconstrained,
    to_unconstrained,
)
from ._params_file import (
    OPTIONAL_KEYS,
    REPORT_KEYS,
    REQUIRED_KEYS,
    load_params,
    rescale_kernel_scale,
    save_params,
)
from ._pattern import (
    LANES,
    MSAA_POSITIONS,
    NORMAL_PAIRS,
    QUALITIES,
    RINGS,
    TOTAL_WEIGHTS,
    WEIGHTS,
    Recipe,
    default_kernel_scale,
    recipe,
)

__version__ = "0.1.0"

__all__ = [
    "DEFAULTS",
    "DEPTH_KINDS",
    "LANES",
    "MSAA_MODES",
    "MSAA_POSITIONS",
    "NORMAL_PAIRS",
    "NORMAL_PARAMS",
    "OPTIONAL_KEYS",
    "PARAM_NAMES",
    "QUALITIES",
    "REPORT_KEYS",
    "REQUIRED_KEYS",
    "RINGS",
    "TOTAL_WEIGHTS",
    "WEIGHTS",
    "DTypeError",
    "Effects",
    "HDAOError",
    "NonFiniteError",
    "ParameterError",
    "Recipe",
    "ShapeError",
    "check_param_value",
    "check_temperature",
    "default_kernel_scale",
    "from_unconstrained",
    "load_params",
    "recipe",
    "rescale_kernel_scale",
    "save_params",
    "to_unconstrained",
]
