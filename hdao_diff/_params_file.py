"""The `params.json` format that `hdao-fit` writes and the modules load (framework-free): reading,
validating and writing it, and the conversion to and from a module's parameters and options.

Required: the three radii/intensity parameters, `quality`, `kernel_scale` [sx, sy] and the
`resolution` [W, H] that kernel scale applies at. Optional (present when fitted with normals):
`normal_scale`, `accept_angle`. Any other top-level key is an error (a typo must not silently
fall back to a default), except the report:

- `report`: one JSON object that the fit writes for people and tools (errors, losses, timings,
  the scenes). Its contents belong to the writer (`fit/`): this module carries it through
  unread, so a new report entry needs no change here and no loader rejects it.
- `REPORT_KEYS`: the report entries of files written before the nested `report`, at the top
  level. Still read (ignored by `load_params`, gathered by `load_report`); a new entry goes
  into `report`, never into this list.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_path
from ._errors import ParameterError
from ._params import PARAM_NAMES, check_param_value
from ._pattern import REFERENCE_SIZE, check_quality

REQUIRED_KEYS: tuple[str, ...] = (
    "reject_radius",
    "accept_radius",
    "intensity",
    "quality",
    "kernel_scale",
    "resolution",
)
OPTIONAL_KEYS: tuple[str, ...] = ("normal_scale", "accept_angle")
#: The object a file's report is in: carried through, never read here.
REPORT: str = "report"
#: Top-level report entries of files written before the nested `report` (read, never written).
REPORT_KEYS: tuple[str, ...] = (
    "mse_default",
    "mse_fitted",
    "mse_grid",
    "loss",
    "mse_srgb_default",
    "mse_srgb_fitted",
    "mse_srgb_grid",
    "stderr",
    "undetermined",
    "evaluations",
    "evaluations_grid",
    "seconds",
    "seconds_grid",
    "solver_result",
    "scenes",
    "groundtruth",
)
_PARAM_KEYS = ("reject_radius", "accept_radius", "intensity", *OPTIONAL_KEYS)


def check_pair(name: str, value: object, kind: type) -> list:
    """A two-element JSON array of finite numbers (kind float) or positive ints (kind int)."""
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ParameterError(f"{name}: expected a list of two numbers, got {value!r}")
    out = []
    for v in value:  # type: ignore[union-attr]
        if isinstance(v, (bool, np.bool_)):
            raise ParameterError(f"{name}: expected numbers, got {value!r}")
        if kind is int:
            # JSON writers may emit 256.0; accept integral floats, nothing else.
            if not isinstance(v, numbers.Real) or not float(v).is_integer() or v < 1:
                raise ParameterError(f"{name}: expected two integers >= 1 ([W, H]), got {value!r}")
            out.append(int(v))
        else:
            if not isinstance(v, numbers.Real):
                raise ParameterError(f"{name}: expected numbers, got {value!r}")
            f = float(v)
            if not (math.isfinite(f) and f >= 0):
                raise ParameterError(f"{name}: expected finite values >= 0, got {value!r}")
            out.append(f)
    return out


def _read(source: str | os.PathLike | Mapping[str, Any]) -> Mapping[str, Any]:
    if isinstance(source, Mapping):
        return source
    if not isinstance(source, (str, os.PathLike)):
        raise ParameterError(
            f"params: expected a path or a mapping, got {type(source).__name__}"
        )
    path = Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ParameterError(f"params: cannot read {path}: {e.strerror or e}") from e
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ParameterError(f"params: {path} is not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise ParameterError(f"params: {path} must hold a JSON object, got {type(data).__name__}")
    return data


def load_params(source: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """Read and validate a `params.json` (a path, or an already-parsed mapping).

    Returns the required keys and whichever optional keys are present, normalised: floats for the
    parameters, an int `quality`, `kernel_scale` as [sx, sy] floats and `resolution` as [W, H]
    ints. The report is dropped (`load_report` reads it). Raises `ParameterError` naming the
    offending key.
    """
    data = _read(source)
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise ParameterError(f"params: missing required key(s): {', '.join(missing)}")
    known = set(REQUIRED_KEYS) | set(OPTIONAL_KEYS) | set(REPORT_KEYS) | {REPORT}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise ParameterError(
            f"params: unknown key(s): {', '.join(unknown)} (allowed: required "
            f"{', '.join(REQUIRED_KEYS)}; optional {', '.join(OPTIONAL_KEYS)}; {REPORT!r})"
        )
    if REPORT in data and not isinstance(data[REPORT], Mapping):
        raise ParameterError(
            f"{REPORT}: expected a JSON object, got {type(data[REPORT]).__name__}"
        )
    out: dict[str, Any] = {}
    for k in _PARAM_KEYS:
        if k in data:
            if isinstance(data[k], (bool, np.bool_)) or not isinstance(data[k], numbers.Real):
                raise ParameterError(f"{k}: expected a number, got {data[k]!r}")
            out[k] = check_param_value(k, data[k])
    out["quality"] = check_quality(data["quality"])
    out["kernel_scale"] = check_pair("kernel_scale", data["kernel_scale"], float)
    out["resolution"] = check_pair("resolution", data["resolution"], int)
    return {k: out[k] for k in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if k in out}


def _report_value(v: Any) -> Any:
    """A report value as strict JSON: NumPy scalars and arrays become Python numbers and lists,
    and non-finite numbers become null (JSON has no NaN; a failed solve's MSE stays visible)."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Mapping):
        return {str(k): _report_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_report_value(x) for x in v]
    return v


def load_report(source: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """The report of a `params.json` (a path or a parsed mapping), as written: its `report`
    object, over the top-level `REPORT_KEYS` of a file written before the nested report. {} when
    there is none. The parameters are validated as `load_params` does."""
    data = _read(source)
    load_params(data)
    old = {k: data[k] for k in REPORT_KEYS if k in data}
    return {**old, **data.get(REPORT, {})}


def save_params(path: str | os.PathLike, params: Mapping[str, Any],
                report: Mapping[str, Any] | None = None) -> None:
    """Validate and write `params` as JSON, atomically (a temp file in the same folder, then
    os.replace), so a reader never sees a half-written file. The parameter keys are written as
    `load_params` normalises them.

    The report, as strict JSON (see `_report_value`): with `report`, that object (and any of
    params' own `report` or top-level `REPORT_KEYS` under it) is written nested as `report`;
    without it, params' top-level `REPORT_KEYS` stay at the top level, as files were written
    before the nested report, and params' own `report` is written as given."""
    out: dict[str, Any] = load_params(params)  # never write a file a reader would refuse
    old = {k: params[k] for k in REPORT_KEYS if k in params}
    nested = {**(params.get(REPORT) or {}), **(report or {})}
    if report is not None:
        nested, old = {**old, **nested}, {}
    out.update({k: _report_value(v) for k, v in old.items()})
    if nested or report is not None:
        out[REPORT] = _report_value(nested)
    try:
        text = json.dumps(out, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as e:
        raise ParameterError(f"params: cannot write as strict JSON: {e}") from e
    with atomic_path(path, ".json") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def rescale_kernel_scale(
    kernel_scale: tuple[float, float] | list[float],
    fitted_resolution: tuple[int, int] | list[int],
    new_resolution: tuple[int, int] | list[int],
) -> tuple[float, float]:
    """The kernel scale at `new_resolution` [W', H'] for one chosen at `fitted_resolution` [W, H].

    Per axis, (sx * W'/W, sy * H'/H), the shader's own convention (its default is W/1024,
    H/768), so the footprint keeps its size relative to the screen; [1, 1] at [1024, 768] is the
    shader's default at every size. At the same aspect ratio this is the uniform W'/W.
    """
    sx, sy = check_pair("kernel_scale", kernel_scale, float)
    w, h = check_pair("resolution", fitted_resolution, int)
    w2, h2 = check_pair("new resolution", new_resolution, int)
    return (sx * w2 / w, sy * h2 / h)


# --- A module's parameters and options <-> params.json ----------------------------------------

#: Keys `module_kwargs` takes from the file; passing them as config too is ambiguous.
FILE_KEYS: tuple[str, ...] = (*PARAM_NAMES, "quality", "kernel_scale")


def check_resolution(resolution: object) -> tuple[int, int] | None:
    if resolution is None:
        return None
    w, h = check_pair("resolution", resolution, int)
    return (w, h)


def as_written(x: object, dtype_name: str) -> float:
    """A stored value as the shortest decimal that reads back to the same float32 (0.07, not
    0.0699999928...); float64 values are written in full."""
    if dtype_name == "float64":
        return float(x)  # type: ignore[arg-type]
    return float(str(np.float32(x)))


def to_params(
    values: Mapping[str, float],
    quality: int,
    kernel_scale: tuple[float, float] | None,
    resolution: tuple[int, int] | None,
    at: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """The `params.json` dict (required keys plus normal_scale and accept_angle, which the modules
    always hold), with the kernel scale stated at `at` (default: the stored resolution)."""
    at = check_resolution(at)
    if kernel_scale is None:
        # The shader's default is (W/1024, H/768) at every size: exactly [1, 1] at 1024x768.
        ks, res = (1.0, 1.0), REFERENCE_SIZE
    elif resolution is None:
        if at is None:
            raise ParameterError(
                f"resolution: kernel_scale {kernel_scale} applies at every input size; pass "
                "resolution=(W, H) to state the size it was chosen for"
            )
        ks, res = kernel_scale, at
    else:
        ks, res = kernel_scale, resolution
    if at is not None and tuple(at) != tuple(res):
        ks, res = rescale_kernel_scale(ks, res, at), at
    out: dict[str, Any] = {n: float(values[n]) for n in PARAM_NAMES[:3]}
    out["quality"] = int(quality)
    out["kernel_scale"] = [float(ks[0]), float(ks[1])]
    out["resolution"] = [int(res[0]), int(res[1])]
    for n in PARAM_NAMES[3:]:
        out[n] = float(values[n])
    return out


def module_kwargs(source, config: Mapping[str, Any]) -> tuple[dict[str, Any], tuple[int, int]]:
    """Module constructor keyword arguments from a params file plus `config`, and the fitted
    resolution. Parameters missing from the file (normal_scale, accept_angle when not fitted)
    keep the constructor's defaults."""
    clash = [k for k in config if k in FILE_KEYS]
    if clash:
        raise ParameterError(
            f"{', '.join(clash)}: given by the params file; edit the file or construct HDAO "
            "directly to override"
        )
    p = load_params(source)
    kwargs = {n: p[n] for n in PARAM_NAMES if n in p}
    kwargs["quality"] = p["quality"]
    kwargs["kernel_scale"] = tuple(p["kernel_scale"])
    kwargs.update(config)
    return kwargs, tuple(p["resolution"])  # type: ignore[return-value]
