"""The parameters: names, the sample's defaults, valid ranges and the soft tests' temperatures.

Framework-free: functions that compute on arrays take the array namespace (`torch` or
`jax.numpy`) as `xp`, so both backends share one definition.
"""

from __future__ import annotations

import math
from typing import Any

from ._errors import ParameterError

#: The five HDAO parameters, in the order every table and file uses.
PARAM_NAMES: tuple[str, ...] = (
    "reject_radius",
    "accept_radius",
    "intensity",
    "normal_scale",
    "accept_angle",
)
#: Parameters that exist only when the normals effect is on.
NORMAL_PARAMS: tuple[str, ...] = ("normal_scale", "accept_angle")

#: The sample's GUI start values (camera-Z units of its scene).
DEFAULTS: dict[str, float] = {
    "reject_radius": 0.070,
    "accept_radius": 0.00312,
    "intensity": 2.14,
    "normal_scale": 0.3,
    "accept_angle": 0.98,
}

DEPTH_KINDS: tuple[str, ...] = ("hardware", "reversed", "linear")
MSAA_MODES: tuple[str, ...] = ("min", "max", "sample0")

# Floors that keep the soft temperatures strictly positive. They are relative to a scale that
# itself scales with the scene (reject radius) or is dimensionless (dot products), so scale
# invariance holds.
ACCEPT_FLOOR = 1e-3  # accept temperature is T * max(accept, ACCEPT_FLOOR * reject)
ANGLE_FLOOR = 1e-3  # normal-test temperature is T * max(1 - accept_angle, ANGLE_FLOOR)
GATE_CENTRE = 0.375  # soft normal gate: s lies in {0} or [0.75, 4]; centre between them


#: Valid values of each parameter besides being finite: (lowest, highest, lowest excluded, what).
RANGES: dict[str, tuple[float, float, bool, str]] = {
    "reject_radius": (0.0, math.inf, True, "> 0"),
    "accept_radius": (0.0, math.inf, False, ">= 0"),
    "intensity": (0.0, math.inf, False, ">= 0"),
    "normal_scale": (-math.inf, math.inf, False, "a finite value"),
    "accept_angle": (-1.0, 1.0, False, "a cosine in [-1, 1]"),
}


def in_range(name: str, v: Any) -> Any:
    """Whether v (a float, or an array: then element-wise) is a valid value of `name`."""
    lo, hi, lo_open, _ = RANGES[name]
    above = (v > lo) if lo_open else (v >= lo)
    return above & (v <= hi) & (v - v == 0)  # v - v == 0: finite (inf - inf and NaN are NaN)


def check_param_value(name: str, value: float) -> float:
    """Validate one concrete parameter value; returns it as a float."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name}: expected a finite value, got {v}")
    if name in RANGES and not in_range(name, v):
        raise ParameterError(f"{name}: expected {RANGES[name][3]}, got {v}")
    return v


def check_temperature(temperature: object) -> float | None:
    """None (hard, exact shader) or a finite float > 0 (soft)."""
    if temperature is None:
        return None
    if isinstance(temperature, bool):
        raise ParameterError(f"temperature: expected None or a float > 0, got {temperature!r}")
    try:
        t = float(temperature)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(
            f"temperature: expected None or a float > 0, got {temperature!r}"
        ) from None
    if not (math.isfinite(t) and t > 0):
        raise ParameterError(f"temperature: expected None or a finite float > 0, got {t}")
    return t


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ParameterError(f"{name}: expected one of {', '.join(choices)}; got {value!r}")
    return value  # type: ignore[return-value]


def check_near_far(near: float, far: float) -> tuple[float, float]:
    try:
        n, f = float(near), float(far)
    except (TypeError, ValueError):
        raise ParameterError(
            f"near, far: expected real numbers 0 < near < far, got near={near!r}, far={far!r}"
        ) from None
    if not (math.isfinite(n) and math.isfinite(f)) or not 0 < n < f:
        raise ParameterError(f"near, far: expected finite 0 < near < far, got near={n}, far={f}")
    return n, f


def soft_scales(xp: Any, temperature: float, reject: Any, accept: Any, accept_angle: Any):
    """Inverse temperatures of the soft tests: (1/t_accept, 1/t_reject, 1/t_angle).

    `temperature` is dimensionless, relative to each radius: t_reject = T * reject and
    t_accept = T * max(accept, 1e-3 * reject). Scaling Z and both radii by k leaves the soft AO
    unchanged, and one T works across scenes of any scale. The normal test's dot products are
    already dimensionless: t_angle = T * max(1 - accept_angle, 1e-3).
    """
    inv_acc = 1.0 / (temperature * xp.maximum(accept, ACCEPT_FLOOR * reject))
    inv_rej = 1.0 / (temperature * reject)
    inv_ang = None
    if accept_angle is not None:
        inv_ang = 1.0 / (temperature * xp.clip(1.0 - accept_angle, ANGLE_FLOOR, None))
    return inv_acc, inv_rej, inv_ang
