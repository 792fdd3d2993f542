"""Hand-off to the engine: the fitted values as the HDAO10.1 sample's cbuffer constants."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from hdao_diff import DEFAULTS

#: The sample's constant names, in the order PARAM_NAMES uses.
HLSL_NAMES = {
    "reject_radius": "g_fHDAORejectRadius",
    "accept_radius": "g_fHDAOAcceptRadius",
    "intensity": "g_fHDAOIntensity",
    "normal_scale": "g_fNormalScale",
    "accept_angle": "g_fAcceptAngle",
}


def hlsl_constants(params: Mapping[str, Any], scenes: Sequence[str]) -> str:
    """The HLSL block: five constants plus the kernel scale as a function of render-target size.

    The kernel scale was fitted at `resolution` and keeps the footprint's size relative to the
    screen, as the sample's (W / 1024, H / 768) does: at another size it scales linearly.
    """
    w, h = params["resolution"]
    sx, sy = params["kernel_scale"]
    lines = [
        "// HDAO constants fitted by hdao-diff (hdao-fit) against ray-traced AO.",
        f"// scenes: {', '.join(scenes)}; fitted at {w}x{h}, quality {params['quality']}",
    ]
    if "mse_fitted" in params:
        err = f"// hard-mode MSE {params['mse_fitted']:.6g}"
        if "mse_default" in params:
            err += f" (sample defaults: {params['mse_default']:.6g})"
        lines.append(err)
    for key, name in HLSL_NAMES.items():
        fitted = key in params
        value = float(params[key]) if fitted else DEFAULTS[key]
        note = "" if fitted else "  // not fitted (no normals): the sample's default"
        lines.append(f"static const float {name} = {value:.9g}f;{note}")
    lines += [
        f"static const int g_iHDAOQuality = {int(params['quality'])};",
        f"// kernel scale ({sx:.9g}, {sy:.9g}) at {w}x{h}, proportional to the target size",
        "float2 HDAOKernelScale(float2 f2RTSize)",
        "{",
        f"    return f2RTSize * float2({sx / w:.9g}f, {sy / h:.9g}f);",
        "}",
    ]
    return "\n".join(lines) + "\n"
