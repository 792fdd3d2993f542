"""HLSL and GLSL to SPIR-V (glslangValidator), SPIR-V validation (spirv-val), and WGSL
validation (naga, through wgpu). HLSL's registers map to the bindings of `_resources`
through glslang's shift options: b0 -> 0, t0.. -> 1.., s0 -> 5, u0 -> 6."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile

from .._errors import HDAOError
from ._emit import Variant
from ._resources import BINDINGS, ENTRY_POINTS


class ShaderError(HDAOError, RuntimeError):
    """A shader failed to compile or validate, or a tool it needs is missing."""


_HLSL_SHIFTS = ("--shift-UBO-binding", str(BINDINGS["constants"]),
                "--shift-texture-binding", str(BINDINGS["depth"]),
                "--shift-sampler-binding", str(BINDINGS["sampler"]),
                "--shift-image-binding", str(BINDINGS["output"]))
_STAGE_FLAG = {"vertex": "vert", "fragment": "frag", "compute": "comp"}


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pkg = "glslang-tools" if name.startswith("glslang") else "spirv-tools"
        raise ShaderError(f"{name}: not found on PATH (Debian/Ubuntu: apt-get install {pkg})")
    return path


def _run(cmd: list[str], what: str) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    out = (r.stdout + r.stderr).strip()
    if r.returncode != 0:
        raise ShaderError(f"{what}: {os.path.basename(cmd[0])} failed: {out}")
    return out


def compile_spirv(source: str, variant: Variant, stage: str) -> bytes:
    """SPIR-V of one stage of an HLSL or GLSL shader, validated by spirv-val. Raises
    ShaderError on an error or any warning."""
    if variant.lang == "wgsl":
        raise ShaderError("compile_spirv: WGSL goes to wgpu as text")
    entry = ENTRY_POINTS[variant.lang][stage]
    with tempfile.TemporaryDirectory(prefix="hdao-shader-") as d:
        src = os.path.join(d, f"hdao.{variant.lang}")
        spv = os.path.join(d, f"hdao.{stage}.spv")
        with open(src, "w", encoding="utf-8") as f:
            f.write(source)
        cmd = [tool("glslangValidator"), "-V", "-S", _STAGE_FLAG[stage], "-o", spv]
        if variant.lang == "hlsl":
            cmd += ["-D", "-e", entry, *_HLSL_SHIFTS]
        out = _run([*cmd, src], f"{variant.lang} {stage}")
        warnings = [ln for ln in out.splitlines() if "WARNING" in ln.upper()]
        if warnings:
            raise ShaderError(f"{variant.lang} {stage}: glslangValidator warned: "
                              + "; ".join(warnings))
        val = _run([tool("spirv-val"), "--target-env", "vulkan1.1", spv],
                   f"{variant.lang} {stage} SPIR-V")
        if val:
            raise ShaderError(f"{variant.lang} {stage}: spirv-val reported: {val}")
        with open(spv, "rb") as f:
            return f.read()
