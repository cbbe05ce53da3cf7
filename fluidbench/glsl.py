"""Shader files as sources: includes, the interface each pass declares, one source per stage.

One program per file in ``shaders/``, its stages selected by ``#if defined VERTEX_SHADER`` and
so on (the moderngl-window convention); ``#include "x_inc.glsl"`` is expanded textually.  The
version line is the loader's, not the file's: GLSL ES 3.10 natively (3.20 with a geometry
stage), and 3.00 for the vertex passes where WebGL2 runs them.

A pass declares the arrays it reads and writes once, in its file, one line each::

    #pragma input  vec4  u_position  fetch     // read: a texture, or in a compute twin ...
    #pragma input  int   u_cell_start          // ... a read-only storage buffer
    #pragma output vec2  density               // written: a captured varying v_density, or
    #pragma buffer uvec2 pairs                 //   a write-only buffer; read and written (compute)

and each line becomes that backend's declaration (the vertex backend's samplers and
transform-feedback varyings; the compute backend's ``layout(binding = ...)`` buffers, images
for ``fetch``, samplers for ``texture``), with ``store_<name>(i, value)`` for every output, so
one body writes either.  ``vertex`` or ``compute`` limits a line to one backend; ``exact``
reads an array stored in half floats at float32 all the same (the vertex backend binds its
float32 texture: :class:`fluidbench.gl.GpuArray`), for a pass that must see what was
written, such as the integrator reading its own particle's state.  Bindings,
units and varyings are numbered here in declaration order; :mod:`fluidbench.gl` binds arrays
by these names, so no binding index or varying name is written twice.

Every included file gets a ``#line`` and a source-string number of its own, so a compiler
error names the file and line where the code is written (:func:`where`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

SHADER_DIR = Path(__file__).with_name("shaders")

#: Texture width of every particle/cell/sample array.  2048 is the GLES 3.x minimum of
#: GL_MAX_TEXTURE_SIZE, so an array of N elements needs ceil(N / 2048) rows.
TEX_WIDTH = 2048
TEX_SHIFT = 11

STAGE_DEFINES = {
    "vertex": "VERTEX_SHADER",
    "geometry": "GEOMETRY_SHADER",
    "fragment": "FRAGMENT_SHADER",
    "compute": "COMPUTE_SHADER",
}
ROLES = ("input", "output", "buffer")
OPTIONS = ("fetch", "texture", "vertex", "compute", "exact")

_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$')
_PRAGMA = re.compile(r"^\s*#pragma\s+(input|output|buffer)\b(.*?)(//.*)?$")
_VERSION = re.compile(r"^\s*#version\b")


class ShaderError(ValueError):
    """A shader file that cannot be read as this loader's format, or that does not compile."""


@dataclass(frozen=True)
class Declared:
    """One array a pass reads or writes: ``#pragma <role> <type> <name> [options]``."""

    role: str  # input (read), output (written), buffer (read and written, compute only)
    type: str  # a GLSL type, or a macro that names one (SAMPLE)
    name: str  # as the shader's body uses it, and as Python binds it
    options: frozenset[str] = frozenset()
    where: str = ""  # file:line of the declaration

    def on(self, backend: str) -> bool:
        """Whether the array exists on the ``vertex`` or ``compute`` backend."""
        if self.role == "buffer":
            return backend == "compute"
        limited = self.options & {"vertex", "compute"}
        return not limited or backend in limited

    @property
    def base(self) -> str:
        """float, int or uint: the sampler family and the varying's interpolation."""
        if self.type == "int" or self.type.startswith("ivec"):
            return "int"
        if self.type == "uint" or self.type.startswith("uvec"):
            return "uint"
        return "float"

    @property
    def varying(self) -> str:
        return f"v_{self.name}"

    def declare(self, backend: str, binding: int) -> list[str]:
        """The declaration of this array on ``backend`` at ``binding`` (a buffer binding, an
        image unit, a texture unit: numbered by :class:`Interface`)."""
        sampler = {"float": "sampler2D", "int": "isampler2D", "uint": "usampler2D"}[self.base]
        store = f"void store_{self.name}(int i, {self.type} value) "
        if backend == "vertex":
            if self.role == "input":
                return [f"uniform highp {sampler} {self.name};"]
            flat = "flat " if self.base != "float" else ""
            return [f"{flat}out {self.type} {self.varying};",
                    store + f"{{ {self.varying} = value; }}"]
        if self.role == "input" and "fetch" in self.options:
            return [f"layout(rgba32f, binding = {binding}) readonly uniform highp image2D "
                    f"{self.name};"]
        if self.role == "input" and "texture" in self.options:
            return [f"uniform highp {sampler} {self.name};"]
        access = {"input": "readonly ", "output": "writeonly ", "buffer": ""}[self.role]
        lines = [f"layout(std430, binding = {binding}) {access}buffer {self.block} "
                 f"{{ {self.type} {self.name}[]; }};"]
        if self.role == "output":
            lines.append(store + f"{{ {self.name}[i] = value; }}")
        return lines

    @property
    def block(self) -> str:
        """The storage block's name (what GL introspection lists for a compute program)."""
        return f"{self.name}_block"

    def kind(self, backend: str) -> str:
        """How :mod:`fluidbench.gl` binds it: ``texture``, ``image``, ``buffer``, ``varying``."""
        if backend == "vertex":
            return "texture" if self.role == "input" else "varying"
        if self.role == "input" and "fetch" in self.options:
            return "image"
        if self.role == "input" and "texture" in self.options:
            return "texture"
        return "buffer"


@dataclass(frozen=True)
class Interface:
    """The arrays a program file declares, numbered per backend: texture units, image units
    and buffer bindings each count up in declaration order (over every declaration, active
    or not under the defines, so a binding never moves with them)."""

    declared: tuple[Declared, ...]

    def on(self, backend: str) -> list[Declared]:
        return [d for d in self.declared if d.on(backend)]

    def slot(self, backend: str, name: str) -> int:
        """The unit, binding or varying position of ``name`` on ``backend``."""
        mine = self.on(backend)
        target = next((d for d in mine if d.name == name), None)
        if target is None:
            raise KeyError(name)
        kind = target.kind(backend)
        return [d.name for d in mine if d.kind(backend) == kind].index(name)

    def outputs(self, backend: str) -> list[Declared]:
        return [d for d in self.on(backend) if d.role == "output"]

    def varyings(self) -> list[str]:
        """The vertex backend's transform-feedback outputs, in declaration order."""
        return [d.varying for d in self.outputs("vertex")]

    def dtype(self, backend: str) -> np.dtype:
        """One element of the outputs captured interleaved, as NumPy reads it back."""
        fields = []
        for d in self.outputs(backend):
            size = int(d.type[-1]) if d.type[-1].isdigit() else 1
            scalar = {"float": "<f4", "int": "<i4", "uint": "<u4"}[d.base]
            fields.append((d.name, scalar, size) if size > 1 else (d.name, scalar))
        return np.dtype(fields)


@dataclass
class ProgramFile:
    """``shaders/<name>.glsl`` with its includes expanded: the lines, the file each line comes
    from (source-string numbers: 0 is the program's file), and the declared interface."""

    name: str
    lines: list[tuple[int, int, str]]  # (file number, line number, text)
    files: list[str]
    stages: list[str]
    interface: Interface = field(default_factory=lambda: Interface(()))


def _read(name: str, files: list[str], seen: tuple[str, ...]) -> list[tuple[int, int, str]]:
    if name in seen:
        raise ShaderError(f"shader include cycle: {' -> '.join((*seen, name))}")
    path = SHADER_DIR / name
    try:
        text = path.read_text()
    except OSError as exc:
        raise ShaderError(f"shaders/{name}: cannot read ({exc.strerror})") from exc
    if name not in files:
        files.append(name)
    number = files.index(name)
    out: list[tuple[int, int, str]] = []
    for k, line in enumerate(text.splitlines(), start=1):
        if _VERSION.match(line):
            raise ShaderError(f"shaders/{name}:{k}: a #version line; the loader writes the "
                              "version (GLSL ES 3.00, 3.10 or 3.20 by stage and target)")
        include = _INCLUDE.match(line)
        if include:
            out += _read(include.group(1), files, (*seen, name))
        else:
            out.append((number, k, line))
    return out


@cache
def load(name: str) -> ProgramFile:
    """The program file ``shaders/<name>.glsl`` (read once)."""
    files: list[str] = []
    lines = _read(f"{name}.glsl", files, ())
    # the stages the program's own file selects (its includes serve several kinds)
    own = "\n".join(text for number, _, text in lines if number == 0)
    stages = [stage for stage, macro in STAGE_DEFINES.items() if macro in own]
    declared: list[Declared] = []
    for number, k, text in lines:
        match = _PRAGMA.match(text)
        # an include read by two stages' sections declares its arrays once
        if match and all(d.where != f"{files[number]}:{k}" for d in declared):
            declared.append(_declaration(match, f"{files[number]}:{k}"))
    for k, d in enumerate(declared):
        for other in declared[:k]:
            if other.name == d.name and any(d.on(b) and other.on(b)
                                            for b in ("vertex", "compute")):
                raise ShaderError(f"shaders/{d.where}: {d.name} is declared again (first "
                                  f"at {other.where})")
    return ProgramFile(name, lines, files, stages, Interface(tuple(declared)))


def _declaration(match: re.Match[str], where: str) -> Declared:
    role, rest = match.group(1), match.group(2).split()
    if len(rest) < 2:
        raise ShaderError(f"shaders/{where}: #pragma {role} needs a type and a name")
    type_, name, *options = rest
    unknown = set(options) - set(OPTIONS)
    if unknown:
        raise ShaderError(f"shaders/{where}: unknown option {sorted(unknown)[0]} (options: "
                          f"{', '.join(OPTIONS)})")
    if "exact" in options and role != "input":
        raise ShaderError(f"shaders/{where}: exact is for inputs")
    if "fetch" in options and (role != "input" or type_ != "vec4"):
        raise ShaderError(f"shaders/{where}: fetch (an rgba32f image) is for vec4 inputs")
    return Declared(role, type_, name, frozenset(options), where)


def version(name: str, target: str = "native") -> str:
    """The GLSL ES version a program is compiled as: 3.20 with a geometry stage, 3.00 for the
    vertex passes on WebGL2 (``target = "webgl2"``), else 3.10."""
    stages = load(name).stages
    if "geometry" in stages:
        return "320 es"
    if target == "webgl2":
        if "compute" in stages and len(stages) == 1:
            raise ShaderError(f"shaders/{name}.glsl is a compute program: WebGL2 has none")
        return "300 es"
    return "310 es"


def source(name: str, stage: str, defines: Mapping[str, object] | None = None,
           target: str = "native") -> str:
    """The complete source of one stage of ``shaders/<name>.glsl``: the version line, the
    stage's define, the defines, then the file with its includes, each declaration of its
    interface written for the stage's backend."""
    program = load(name)
    backend = "compute" if stage == "compute" else "vertex"
    head = [f"#version {version(name, target)}", f"#define {STAGE_DEFINES[stage]} 1",
            f"#define TEX_WIDTH {TEX_WIDTH}", f"#define TEX_SHIFT {TEX_SHIFT}"]
    head += [f"#define {key} {literal(value)}" for key, value in (defines or {}).items()]
    body: list[str] = []
    current = (-1, -1)  # (file, next line) the compiler believes it is at
    for number, k, text in program.lines:
        if current != (number, k):
            body.append(f"#line {k} {number}")
        match = _PRAGMA.match(text)
        if match:
            decl = next(d for d in program.interface.declared
                        if d.where == f"{program.files[number]}:{k}")
            if decl.on(backend):
                slot = program.interface.slot(backend, decl.name)
                body += decl.declare(backend, slot)
            current = (-1, -1)  # the generated lines shift the count: resynchronise
        else:
            body.append(text)
            current = (number, k + 1)
    return "\n".join(head + body) + "\n"


def literal(value: object) -> str:
    """A define's value as GLSL text: booleans as 0/1, floats to float32's precision."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return f"{float(value):.9e}"
    return str(value)


_LOG = re.compile(r"(?<![\w.])(\d+):(\d+)")


def where(name: str, log: str) -> str:
    """A compiler log with ``S:L`` (source string, line) written as ``file.glsl:L``."""
    files = load(name).files

    def repl(match: re.Match[str]) -> str:
        number = int(match.group(1))
        return f"{files[number]}:{match.group(2)}" if number < len(files) else match.group(0)

    return _LOG.sub(repl, log)
