"""The one place that makes a headless GL context, loads shader files and times passes.

The report's pipeline (chapter 2) runs every pass as one vertex-shader invocation per element
with the results captured by transform feedback and the rasteriser discarded.  GLES 3.1 lets a
device offer zero vertex-shader storage blocks, so a pass reads its inputs through 2D textures
with ``texelFetch`` and writes through transform feedback into a buffer; the buffer is then copied
into the texture that the next pass reads (a GPU-side pixel-unpack copy, GLES 3.0 core).  That
pair is a :class:`GpuArray`; two of them that alternate are a :class:`PingPong`.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import moderngl
import numpy as np

from fluidbench.errors import DeviceError

SHADER_DIR = Path(__file__).with_name("shaders")

#: Texture width of every particle/cell/sample array.  2048 is the GLES 3.x minimum of
#: GL_MAX_TEXTURE_SIZE, so an array of N elements needs ceil(N / 2048) rows.
TEX_WIDTH = 2048
TEX_SHIFT = 11

_STAGE_DEFINES = {
    "vertex": "VERTEX_SHADER",
    "geometry": "GEOMETRY_SHADER",
    "fragment": "FRAGMENT_SHADER",
    "compute": "COMPUTE_SHADER",
}
_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.MULTILINE)
_VERSION = re.compile(r"^\s*#version\s+\d+\s+es\s*$", re.MULTILINE)

_DTYPES = {"f4": np.float32, "i4": np.int32, "u4": np.uint32}


# --------------------------------------------------------------------------- context


def backend_name() -> str:
    """The context backend: ``FLUIDBENCH_GL_BACKEND`` or EGL (headless, needs no display)."""
    return os.environ.get("FLUIDBENCH_GL_BACKEND", "egl")


@cache
def context() -> moderngl.Context:
    """The process-wide headless context (created once).

    A surfaceless EGL context silently captures zeros through transform feedback unless a
    framebuffer is bound, so a small one is bound here once and for all.
    """
    backend = backend_name()
    try:
        if backend in ("default", ""):
            ctx = moderngl.create_standalone_context(require=430)
        else:
            ctx = moderngl.create_standalone_context(require=430, backend=backend)
    except Exception as exc:  # glcontext raises plain Exceptions with the loader's message
        raise DeviceError(
            f"cannot create an OpenGL 4.3 context with backend {backend!r} "
            f"(FLUIDBENCH_GL_BACKEND): {exc}"
        ) from exc
    # a GL object dropped without release() (a Simulation nobody released) frees its memory
    # when Python collects it
    ctx.gc_mode = "auto"
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    ctx.extra = {"null_fbo": fbo}
    return ctx


def renderer(ctx: moderngl.Context | None = None) -> str:
    ctx = ctx or context()
    return str(ctx.info["GL_RENDERER"])


def max_elements(ctx: moderngl.Context | None = None) -> int:
    """Most elements one array may hold: TEX_WIDTH times the device's texture height limit,
    capped by the largest buffer a transform-feedback pass writes (16 bytes an element)."""
    ctx = ctx or context()
    rows = int(ctx.info["GL_MAX_TEXTURE_SIZE"])
    by_texture = TEX_WIDTH * rows
    by_memory = (1 << 31) // 16  # buffer sizes are GLsizeiptr, but drivers cap at 2 GiB
    return min(by_texture, by_memory)


# --------------------------------------------------------------------------- shaders


def _expand_includes(text: str, seen: tuple[str, ...] = ()) -> str:
    def repl(match: re.Match[str]) -> str:
        name = match.group(1)
        if name in seen:
            raise ValueError(f"shader include cycle: {' -> '.join((*seen, name))}")
        return _expand_includes((SHADER_DIR / name).read_text(), (*seen, name))

    return _INCLUDE.sub(repl, text)


def shader_stages(name: str) -> list[str]:
    """The stages a program file defines (``vertex``, ``geometry``, ...)."""
    text = (SHADER_DIR / f"{name}.glsl").read_text()
    return [stage for stage, macro in _STAGE_DEFINES.items() if macro in text]


def shader_source(name: str, stage: str, defines: Mapping[str, object] | None = None) -> str:
    """The full source of one stage of ``shaders/<name>.glsl``.

    One program per file, its stages selected by ``#if defined VERTEX_SHADER`` and so on (the
    moderngl-window convention); ``#include "x_inc.glsl"`` is expanded textually and the
    defines are inserted right after the ``#version`` line.
    """
    text = _expand_includes((SHADER_DIR / f"{name}.glsl").read_text())
    match = _VERSION.search(text)
    if match is None:
        raise ValueError(f"shaders/{name}.glsl has no GLSL ES #version line")
    lines = [f"#define {_STAGE_DEFINES[stage]} 1", f"#define TEX_WIDTH {TEX_WIDTH}",
             f"#define TEX_SHIFT {TEX_SHIFT}"]
    for key, value in (defines or {}).items():
        lines.append(f"#define {key} {_glsl_literal(value)}")
    head, tail = text[: match.end()], text[match.end():]
    return head + "\n" + "\n".join(lines) + "\n#line 2\n" + tail.lstrip("\n")


def _glsl_literal(value: object) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return f"{float(value):.9e}"
    return str(value)


def program(
    name: str,
    defines: Mapping[str, object] | None = None,
    varyings: Sequence[str] = (),
    capture: str = "interleaved",
    compute: bool = False,
) -> moderngl.Program | moderngl.ComputeShader:
    """Compile (once per distinct set of defines) the program in ``shaders/<name>.glsl``.

    A file may hold a vertex-shader pass and its compute-shader twin (the compute backend):
    ``compute`` picks the compute stage, otherwise the graphics stages are compiled.  A file
    with only a compute stage is a compute program either way.
    """
    key = (name, tuple(sorted((defines or {}).items())), tuple(varyings), capture, compute)
    return _compiled(key)


@cache
def _compiled(key: tuple) -> moderngl.Program | moderngl.ComputeShader:
    name, defines, varyings, capture, compute = key
    defines = dict(defines)
    stages = shader_stages(name)
    if compute or stages == ["compute"]:
        return context().compute_shader(shader_source(name, "compute", defines))
    sources = {f"{stage}_shader": shader_source(name, stage, defines)
               for stage in stages if stage != "compute"}
    return context().program(
        **sources, varyings=list(varyings), varyings_capture_mode=capture
    )


# --------------------------------------------------------------------------- arrays


@dataclass
class GpuArray:
    """An array of ``n`` elements of ``components`` values, as a transform-feedback target
    (``buffer``) and as a 2D texture the next pass reads with texelFetch (``texture``).

    Element i lives at texel (i % TEX_WIDTH, i / TEX_WIDTH); an array of at most TEX_WIDTH
    elements is one row of n texels.
    """

    n: int
    components: int
    dtype: str = "f4"
    buffer: moderngl.Buffer = field(init=False)
    texture: moderngl.Texture = field(init=False)

    def __post_init__(self) -> None:
        ctx = context()
        if self.n > max_elements(ctx):
            raise DeviceError(
                f"{self.n} elements exceed the device's limit of {max_elements(ctx)} per array"
            )
        rows = max(1, -(-self.n // TEX_WIDTH))
        # an array of one row is only as wide as it is long: texel(i) is (i, 0) either way
        width = TEX_WIDTH if rows > 1 else max(1, self.n)
        self.buffer = ctx.buffer(reserve=width * rows * self.components * 4)
        self.texture = ctx.texture((width, rows), self.components, dtype=self.dtype)
        self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)

    @property
    def nbytes(self) -> int:
        return self.buffer.size + self.texture.width * self.texture.height * self.components * 4

    def upload(self, values: np.ndarray) -> None:
        flat = np.ascontiguousarray(values, dtype=_DTYPES[self.dtype]).reshape(-1)
        if flat.size != self.n * self.components:
            raise ValueError(f"expected {self.n}x{self.components} values, got {flat.size}")
        self.buffer.write(flat.tobytes())
        self.sync()

    def sync(self) -> None:
        """Copy the buffer (what the last pass wrote) into the texture (what passes read)."""
        self.texture.write(self.buffer)

    def read(self) -> np.ndarray:
        raw = np.frombuffer(self.buffer.read(size=self.n * self.components * 4),
                            dtype=_DTYPES[self.dtype])
        return raw.reshape(self.n, self.components) if self.components > 1 else raw.copy()

    def release(self) -> None:
        self.buffer.release()
        self.texture.release()


@dataclass
class PingPong:
    """Two arrays of the same shape: passes read ``front`` and write ``back``, then swap."""

    front: GpuArray
    back: GpuArray

    @classmethod
    def like(cls, n: int, components: int, dtype: str = "f4") -> PingPong:
        return cls(GpuArray(n, components, dtype), GpuArray(n, components, dtype))

    def swap(self) -> None:
        self.front, self.back = self.back, self.front

    @property
    def nbytes(self) -> int:
        return self.front.nbytes + self.back.nbytes

    def release(self) -> None:
        self.front.release()
        self.back.release()


class Pass:
    """One vertex-shader-per-element pass written through transform feedback.

    ``run`` binds the named input arrays as textures, sets uniforms, draws ``count`` points
    with the rasteriser off and copies each output buffer into its texture.
    """

    def __init__(self, name: str, defines: Mapping[str, object] | None, varyings: Sequence[str],
                 capture: str = "interleaved") -> None:
        self.name = name
        self.program = program(name, defines, varyings, capture)
        self.vao = context().vertex_array(self.program, [])
        self.capture = capture

    def set(self, **uniforms: object) -> None:
        for key, value in uniforms.items():
            if key in self.program:
                self.program[key].value = value

    def run(self, count: int, outputs: GpuArray | Sequence[GpuArray],
            inputs: Mapping[str, GpuArray | moderngl.Texture] | None = None,
            **uniforms: object) -> None:
        ctx = context()
        for unit, (uniform, array) in enumerate((inputs or {}).items()):
            texture = array.texture if isinstance(array, GpuArray) else array
            texture.use(unit)
            if uniform in self.program:
                self.program[uniform].value = unit
        self.set(**uniforms)
        outs = [outputs] if isinstance(outputs, GpuArray) else list(outputs)
        ctx.enable_only(moderngl.RASTERIZER_DISCARD)
        target = outs[0].buffer if self.capture == "interleaved" else [o.buffer for o in outs]
        self.vao.transform(target, mode=moderngl.POINTS, vertices=count)
        ctx.disable(moderngl.RASTERIZER_DISCARD)
        for out in outs:
            out.sync()


# --------------------------------------------------------------------------- timing


@cache
def clock_kind() -> str:
    """``"gpu"`` where the driver's timer queries read real values, else ``"wall"``.

    llvmpipe reads 1 ns for compute passes and nonsense for transform feedback, so software
    renderers always use wall clock around ``ctx.finish()``; on other drivers a calibration
    pass must give a timer reading within a factor of four of the wall clock.
    """
    ctx = context()
    name = renderer(ctx).lower()
    if any(soft in name for soft in ("llvmpipe", "softpipe", "swrast", "lavapipe")):
        return "wall"
    out = GpuArray(1 << 20, 4)
    calib = Pass("calibrate", None, ["v_out"])
    query = ctx.query(time=True)
    ctx.finish()
    start = time.perf_counter()
    with query:
        for _ in range(8):
            calib.run(1 << 20, out)
    ctx.finish()
    wall_ns = (time.perf_counter() - start) * 1e9
    out.release()
    return "gpu" if 0.25 * wall_ns < query.elapsed < 4 * wall_ns else "wall"


class StageTimer:
    """Times named stages: wall clock around ``ctx.finish()`` or the GPU timer where real.

    Disabled timers cost nothing and record nothing, so a multi-step run times only the
    step the caller asks about.
    """

    def __init__(self) -> None:
        self.enabled = False
        self.ms: dict[str, float] = {}
        self.clock = clock_kind()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if not self.enabled:
            yield
            return
        ctx = context()
        if self.clock == "gpu":
            query = ctx.query(time=True)
            with query:
                yield
            ms = query.elapsed / 1e6
        else:
            ctx.finish()
            start = time.perf_counter()
            yield
            ctx.finish()
            ms = (time.perf_counter() - start) * 1e3
        # a stage that read less than the clock resolves is recorded at that resolution:
        # the harness never writes a zero
        self.ms[name] = self.ms.get(name, 0.0) + max(ms, 1e-6)


# --------------------------------------------------------------------------- compute


#: Invocations per work group of every compute kernel (shaders see it as LOCAL_SIZE).  GLES 3.1
#: guarantees only 128 (MAX_COMPUTE_WORK_GROUP_INVOCATIONS); current mobile GPUs and llvmpipe
#: take 256 or more, and the bitonic kernels' shared-memory blocks need 2 * 256 elements.
LOCAL_SIZE = 256
_MAX_GROUPS_X = 65535  # the GLES 3.1 minimum of MAX_COMPUTE_WORK_GROUP_COUNT[0]

Storage = GpuArray | moderngl.Buffer


class Kernel:
    """One compute-shader pass over ``count`` invocations (the beyond-the-report variants only).

    Arrays are bound as shader storage blocks at the given bindings; a :class:`GpuArray`'s
    buffer is bound directly (its texture is not updated: call ``sync`` where a vertex pass
    reads it next).  ``images`` binds arrays' textures as read-only images at the given units
    instead (``FETCH`` in common_inc.glsl: the reads of a neighbour loop).  Every dispatch ends
    with a memory barrier, so the next pass, compute or transform feedback, sees what this one
    wrote.  Invocations beyond ``count`` run when it is not a multiple of LOCAL_SIZE: shaders
    compare ``invocation()`` with ``u_count``.
    """

    def __init__(self, name: str, defines: Mapping[str, object] | None = None) -> None:
        self.name = name
        self.program = program(name, {"LOCAL_SIZE": LOCAL_SIZE, **(defines or {})}, compute=True)

    def set(self, **uniforms: object) -> None:
        for key, value in uniforms.items():
            if key in self.program:
                self.program[key].value = value

    def _bind(self, buffers: Mapping[int, Storage],
              images: Mapping[int, GpuArray] | None = None) -> None:
        for binding, array in buffers.items():
            buf = array.buffer if isinstance(array, GpuArray) else array
            buf.bind_to_storage_buffer(binding)
        for unit, image in (images or {}).items():
            image.texture.bind_to_image(unit, read=True, write=False)

    def run(self, count: int, buffers: Mapping[int, Storage], groups: int | None = None,
            images: Mapping[int, GpuArray] | None = None, **uniforms: object) -> None:
        """``count`` invocations, or exactly ``groups`` work groups; ``u_count`` is set to
        ``count`` unless the uniforms name it."""
        self._bind(buffers, images)
        self.set(**{"u_count": count, **uniforms})
        total = -(-count // LOCAL_SIZE) if groups is None else groups
        if total > 0:
            x = min(total, _MAX_GROUPS_X)
            self.program.run(x, -(-total // x))
        context().memory_barrier()

    def run_indirect(self, args: moderngl.Buffer, offset: int, buffers: Mapping[int, Storage],
                     **uniforms: object) -> None:
        """Work-group counts read on the GPU from ``args`` at ``offset`` (three uints): the
        size of the work follows a count the GPU computed, with no read-back."""
        self._bind(buffers)
        self.set(**uniforms)
        self.program.run_indirect(args, offset)
        context().memory_barrier()
