"""The three shading languages' syntax for the few constructs the pass description uses.

The pass (`_pass`) is written once in a neutral C-like notation, line by line:

    let TYPE NAME = EXPR;         an immutable local      (WGSL: let NAME: TYPE = EXPR;)
    var TYPE NAME = EXPR;         a mutable local         (WGSL: var NAME: TYPE = EXPR;)
    for NAME < EXPR {             for (int NAME = 0; NAME < EXPR; NAME++) {
    fn TYPE NAME(TYPE a, ...) {   a function              (WGSL: fn NAME(a: TYPE, ...) -> TYPE {)

Every other line is the same in the three languages once `$name` placeholders are substituted:
`$float4` and the other types, and `$g_fName` for the constants (a plain name in HLSL and GLSL,
a member of the uniform block in WGSL's uniform form).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from string import Template

NEUTRAL_TYPES = ("float", "float2", "float3", "float4", "int", "int2", "uint", "bool")

_LET = re.compile(r"^(\s*)(let|var) (\w+) (\w+) = (.*)$")
_FOR = re.compile(r"^(\s*)for (\w+) < (.*) \{$")
_FN = re.compile(r"^fn (\w+) (\w+)\((.*)\) \{$")


@dataclass(frozen=True)
class Syntax:
    name: str
    types: dict[str, str]
    #: how a scalar constant is declared: "static const", "const"
    const_kw: str

    def substitute(self, line: str, names: dict[str, str]) -> str:
        return Template(line).substitute({**self.types, **names})

    def line(self, text: str, names: dict[str, str]) -> str:
        """One neutral line in this language."""
        m = _LET.match(text)
        if m:
            indent, kind, ty, name, expr = m.groups()
            return indent + self.local(kind, self.types[ty], name, self.substitute(expr, names))
        m = _FOR.match(text)
        if m:
            indent, var, bound = m.groups()
            return indent + self.loop(var, self.substitute(bound, names))
        m = _FN.match(text)
        if m:
            ret, name, params = m.groups()
            args = [p.split() for p in params.split(", ")] if params else []
            return self.function(self.types[ret], name, [(self.types[t], n) for t, n in args])
        return self.substitute(text, names)

    def lines(self, text: str, names: dict[str, str]) -> list[str]:
        return [self.line(t, names) for t in text.strip("\n").split("\n")]

    # -- per language ---------------------------------------------------------------------
    def local(self, kind: str, ty: str, name: str, expr: str) -> str:
        return f"{ty} {name} = {expr}"

    def loop(self, var: str, bound: str) -> str:
        return f"for (int {var} = 0; {var} < {bound}; {var}++) {{"

    def function(self, ret: str, name: str, args: list[tuple[str, str]]) -> str:
        return f"{ret} {name}({', '.join(f'{t} {n}' for t, n in args)})\n{{"

    def const(self, ty: str, name: str, value: str) -> str:
        return f"{self.const_kw} {self.types[ty]} {name} = {value};"

    def array(self, ty: str, name: str, items: list[str]) -> list[str]:
        t = self.types[ty]
        body = [f"    {it}," for it in items]
        body[-1] = body[-1][:-1]
        return [f"{self.const_kw} {t} {name}[{len(items)}] = {self.array_open(t, len(items))}",
                *body, f"{self.array_close()};"]

    def array_open(self, t: str, n: int) -> str:
        return "{"

    def array_close(self) -> str:
        return "}"


class _GLSL(Syntax):
    def array_open(self, t: str, n: int) -> str:
        return f"{t}[{n}]("

    def array_close(self) -> str:
        return ")"


class _WGSL(Syntax):
    def local(self, kind: str, ty: str, name: str, expr: str) -> str:
        return f"{kind} {name}: {ty} = {expr}"

    def loop(self, var: str, bound: str) -> str:
        return f"for (var {var}: i32 = 0; {var} < {bound}; {var}++) {{"

    def function(self, ret: str, name: str, args: list[tuple[str, str]]) -> str:
        return f"fn {name}({', '.join(f'{n}: {t}' for t, n in args)}) -> {ret} {{"

    def const(self, ty: str, name: str, value: str) -> str:
        return f"const {name}: {self.types[ty]} = {value};"

    def array(self, ty: str, name: str, items: list[str]) -> list[str]:
        t = self.types[ty]
        body = [f"    {it}," for it in items]
        body[-1] = body[-1][:-1]
        return [f"const {name} = array<{t}, {len(items)}>(", *body, ");"]


HLSL = Syntax(
    "hlsl",
    {"float": "float", "float2": "float2", "float3": "float3", "float4": "float4", "int": "int",
     "int2": "int2", "uint": "uint", "bool": "bool"},
    "static const",
)
GLSL = _GLSL(
    "glsl",
    {"float": "float", "float2": "vec2", "float3": "vec3", "float4": "vec4", "int": "int",
     "int2": "ivec2", "uint": "uint", "bool": "bool"},
    "const",
)
WGSL = _WGSL(
    "wgsl",
    {"float": "f32", "float2": "vec2<f32>", "float3": "vec3<f32>", "float4": "vec4<f32>",
     "int": "i32", "int2": "vec2<i32>", "uint": "u32", "bool": "bool"},
    "const",
)

SYNTAX = {s.name: s for s in (HLSL, GLSL, WGSL)}
