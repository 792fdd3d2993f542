"""Typed errors. Each names the argument and what was expected."""


class HDAOError(Exception):
    """Base class of every error hdao-diff raises on bad input."""


class ShapeError(HDAOError, ValueError):
    """An array has the wrong rank, channel count or size."""


class DTypeError(HDAOError, TypeError):
    """An array has a dtype the op cannot use (integer, complex, bool where float is needed)."""


class ParameterError(HDAOError, ValueError):
    """A parameter or option is out of its valid range, or unknown."""


class NonFiniteError(HDAOError, ValueError):
    """NaN (or another forbidden non-finite value) in an input."""


class UnsupportedTransformError(HDAOError, NotImplementedError):
    """A framework transform the chosen kernel cannot serve exactly (the message names the
    transform and the kernel that serves it)."""
