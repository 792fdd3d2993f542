"""The fitted HDAO pass as shaders: HLSL, GLSL 4.50 and WGSL (framework-free; NumPy only).

`emit` writes the hard-mode pass (the HDAO10.1 sample's shader exactly) from a params.json, with
the constants baked or as uniforms; `write_shaders` writes the three files `hdao-fit` leaves
beside params.json; `Runner` / `run_shader` execute an emitted shader through wgpu on any
adapter and return its output as a NumPy array (the check that the shipped pass computes what
was fitted); `validate` compiles and validates one (glslangValidator, spirv-val, naga).
"""

from ._constants import HLSL_NAMES, float_literal, parameter_values, shipped_value
from ._emit import FORMS, LANGUAGES, STAGES, UNIFORM_FIELDS, Variant, emit, emit_variant
from ._files import SHADER_FILES, shader_texts, write_shaders
from ._runner import NoAdapterError, Runner, adapter_name, run_shader, validate
from ._toolchain import ShaderError

__all__ = [
    "FORMS",
    "HLSL_NAMES",
    "SHADER_FILES",
    "LANGUAGES",
    "STAGES",
    "UNIFORM_FIELDS",
    "NoAdapterError",
    "Runner",
    "ShaderError",
    "Variant",
    "adapter_name",
    "emit",
    "emit_variant",
    "float_literal",
    "parameter_values",
    "run_shader",
    "shader_texts",
    "shipped_value",
    "validate",
    "write_shaders",
]
