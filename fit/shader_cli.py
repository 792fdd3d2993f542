"""``hdao-shader``: the HDAO pass of a params.json as an HLSL, GLSL 4.50 or WGSL shader.

Exit codes and errors as ``hdao-fit``'s (`fit.cli`): 0 done; 2 a usage error; 1 a failure once
the arguments parsed (an unreadable or invalid params.json, a shader that fails validation);
130 interrupted. Each error is one line on stderr.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .cli import _main, _OneLineParser

__all__ = ["main"]


def parser() -> argparse.ArgumentParser:
    from hdao_diff import DEPTH_KINDS
    from hdao_diff.shaders import FORMS, LANGUAGES, STAGES

    p = _OneLineParser(
        prog="hdao-shader",
        description=(
            "Write the HDAO pass (hard mode: the HDAO10.1 sample's shader exactly) for the "
            "constants in PARAMS.json, as HLSL (full-screen vertex + pixel shader and a compute "
            "form, for Unity and Unreal), GLSL 4.50 (Vulkan, Godot 4: one stage per file) or "
            "WGSL (WebGPU, Bevy, three.js; every stage). hdao-fit writes all three beside its "
            "params.json."
        ),
    )
    p.add_argument("params", metavar="PARAMS.json", help="a params.json written by hdao-fit")
    p.add_argument("--lang", required=True, choices=LANGUAGES,
                   help="shading language")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="write the shader to FILE (atomically) instead of standard output")
    p.add_argument("--form", choices=FORMS, default="baked",
                   help="baked: the fitted constants as literals (undetermined parameters ship "
                   "their bound); uniform: every parameter in the uniform block "
                   "(default %(default)s)")
    p.add_argument("--depth-kind", choices=DEPTH_KINDS, default=None,
                   help="depth encoding the pass reads; every one but linear camera Z takes the "
                   "camera's near and far planes as uniforms (default: the one params.json's "
                   "ground truth records, else linear)")
    p.add_argument("--normals", action=argparse.BooleanOptionalAction, default=None,
                   help="read a camera-space normals texture (default: as fitted, i.e. when "
                   "params.json has normal_scale)")
    p.add_argument("--mask", action="store_true",
                   help="read a mask texture: 0 where HDAO must not apply")
    p.add_argument("--composite", action="store_true",
                   help="write colour * AO (reads a colour texture) instead of AO")
    p.add_argument("--stage", choices=STAGES, default=None,
                   help="GLSL only, one stage per file (default compute); HLSL and WGSL hold "
                   "every stage")
    p.add_argument("--validate", action="store_true",
                   help="compile and validate the shader first (glslangValidator and spirv-val "
                   "for HLSL/GLSL, naga through wgpu for all three)")
    return p


def _emit(args: argparse.Namespace) -> None:
    from hdao_diff.shaders import emit, validate
    from hdao_diff.shaders._files import write_text_atomic

    text = emit(args.params, args.lang, form=args.form, depth_kind=args.depth_kind,
                normals=args.normals, mask=args.mask, composite=args.composite,
                stage=args.stage)
    if args.validate:
        validate(text)
    if args.out is None:
        sys.stdout.write(text)
    else:
        write_text_atomic(args.out, text)
        print(f"{args.out}: {text.splitlines()[0].split(': ', 1)[1]}")


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = parser()
    args = p.parse_args(argv)
    if args.stage is not None and args.lang != "glsl":
        p.error(f"--stage: {args.lang} holds every stage in one file; it is for --lang glsl")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """``hdao-shader``: parse ``argv`` (default ``sys.argv[1:]``), write the shader; the exit
    code (see the module docstring)."""
    return _main("hdao-shader", _parse, _emit, argv)


if __name__ == "__main__":
    sys.exit(main())
