"""The unconstrained storage of the parameters: always-valid values <-> unconstrained reals.

One map for the fit and the modules, so that no optimiser step can make a parameter invalid:

    accept_radius = exp(u)                  (when reject_radius is learnable too)
    reject_radius = accept_radius + exp(u)  (accept learnable or fixed: reject > accept always)
    intensity = exp(u), normal_scale = exp(u), accept_angle = tanh(u)

Only the learnable parameters (those given a `u`) are mapped; the others are fixed values. The
coupled map cannot hold when accept is learnable but reject is fixed (reject has no `u`), so then
accept is stored as `accept = reject * sigmoid(u)`, which keeps 0 < accept < reject. Fixed
values only need to pass the operator's own checks (accept 0 or intensity 0 are allowed there).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from ._errors import ParameterError
from ._params import PARAM_NAMES, check_param_value


def check_learnable_values(values: Mapping[str, float], learnable: Iterable[str]
                           ) -> dict[str, float]:
    """`values` checked as parameters, and the learnable ones inside their map's open range."""
    learnable = tuple(learnable)
    v = {n: check_param_value(n, values[n]) for n in PARAM_NAMES if n in values}
    acc, rej = v.get("accept_radius"), v.get("reject_radius")
    if "accept_radius" in learnable and not 0 < acc < rej:
        raise ParameterError(
            f"accept_radius: a learnable accept radius needs 0 < accept < reject, got "
            f"accept={acc}, reject={rej}"
        )
    if "reject_radius" in learnable and not rej > acc:
        raise ParameterError(
            f"reject_radius: a learnable reject radius needs reject > accept, got "
            f"reject={rej}, accept={acc}"
        )
    for n in ("intensity", "normal_scale"):
        if n in learnable and not v[n] > 0:
            raise ParameterError(f"{n}: a learnable {n} needs a value > 0, got {v[n]}")
    if "accept_angle" in learnable and not -1 < v["accept_angle"] < 1:
        raise ParameterError(
            f"accept_angle: a learnable accept angle needs a value in (-1, 1), got "
            f"{v['accept_angle']}"
        )
    return v


def to_unconstrained(params: Mapping[str, float], learnable: Iterable[str] | None = None
                     ) -> dict[str, float]:
    """The unconstrained reals (Python floats) of the `learnable` parameters; `params` also
    holds the fixed values their map needs. By default every parameter in `params` is
    learnable, and accept_radius, reject_radius and intensity must be among them (the fit's
    vector). Raises ParameterError on invalid values."""
    if learnable is None:
        missing = [n for n in PARAM_NAMES[:3] if n not in params]
        if missing:
            raise ParameterError(f"{', '.join(missing)}: missing from the parameters")
        learnable = params
    names = [n for n in PARAM_NAMES if n in tuple(learnable)]
    v = check_learnable_values(params, names)
    acc, rej = v.get("accept_radius"), v.get("reject_radius")
    u: dict[str, float] = {}
    for n in names:
        if n == "accept_radius":
            if "reject_radius" in names:
                u[n] = math.log(acc)
            else:
                p = acc / rej
                u[n] = math.log(p) - math.log1p(-p)  # logit
        elif n == "reject_radius":
            u[n] = math.log(rej - acc)
        elif n == "accept_angle":
            u[n] = math.atanh(v[n])
        else:
            u[n] = math.log(v[n])
    return u


def from_unconstrained(u: Mapping[str, Any], xp: Any, fixed: Mapping[str, Any] | None = None
                       ) -> dict[str, Any]:
    """Inverse of `to_unconstrained`: the values of the learnable parameters in `u` and of the
    `fixed` ones, in PARAM_NAMES order, differentiable in the namespace `xp` (torch /
    jax.numpy)."""
    fixed = fixed or {}
    out: dict[str, Any] = dict(fixed)
    if "accept_radius" in u:
        if "reject_radius" in u:
            out["accept_radius"] = xp.exp(u["accept_radius"])
        else:
            sig = 0.5 + 0.5 * xp.tanh(0.5 * u["accept_radius"])  # sigmoid, no overflow
            out["accept_radius"] = fixed["reject_radius"] * sig
    if "reject_radius" in u:
        out["reject_radius"] = out["accept_radius"] + xp.exp(u["reject_radius"])
    for n in ("intensity", "normal_scale"):
        if n in u:
            out[n] = xp.exp(u[n])
    if "accept_angle" in u:
        out["accept_angle"] = xp.tanh(u["accept_angle"])
    return {n: out[n] for n in PARAM_NAMES if n in out}
