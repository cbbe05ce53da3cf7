"""The one place that makes a headless GL context, loads shader files and times passes.

The report's pipeline (chapter 2) runs every pass as one vertex-shader invocation per element
with the results captured by transform feedback and the rasteriser discarded.  GLES 3.1 lets a
device offer zero vertex-shader storage blocks, so a pass reads its inputs through 2D textures
with ``texelFetch`` and writes through transform feedback into a buffer; the buffer is then copied
into the texture that the next pass reads (a GPU-side pixel-unpack copy, GLES 3.0 core).  That
pair is a :class:`GpuArray`; two of them that alternate are a :class:`PingPong`.

While a :class:`Recorder` is active (:func:`recording`), what the vertex-shader backend issues
here is also written down as the ops of a record a browser page replays
(:mod:`fluidbench.web.record`); with none active nothing else happens.
"""

from __future__ import annotations

import base64
import json
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import moderngl
import numpy as np

from fluidbench import glsl, kernels
from fluidbench.errors import DeviceError
from fluidbench.glsl import TEX_WIDTH
from fluidbench.limits import HALF_STEP

_DTYPES = {"f4": np.float32, "i4": np.int32, "u4": np.uint32}
#: GL's half-float internal formats by component count (R16F, RG16F, RGB16F, RGBA16F)
HALF_FORMATS = {1: 0x822D, 2: 0x822F, 3: 0x881B, 4: 0x881A}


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


@cache
def half_rounding(components: int) -> str:
    """How this device rounds float32 to half floats when a buffer is copied into a half
    texture of ``components`` channels (GL leaves it to the implementation, and Mesa's
    llvmpipe rounds RGBA16F toward zero, R16F, RG16F and RGB16F to nearest): the one of
    ``kernels.HALF_ROUNDINGS`` whose rounding of four values a quarter of a half step either
    side of a representable one is the device's."""
    step = HALF_STEP
    probe = np.array([1 + 0.75 * step, -(1 + 0.75 * step), 1 + 0.25 * step,
                      -(1 + 0.25 * step)], dtype=np.float32)
    with unrecorded():  # the device's own probe, never a page's
        array = GpuArray(len(probe), components, storage="f16")
        try:
            array.upload(np.repeat(probe, components))
            got = array.read_texture().reshape(len(probe), components)[:, 0]
        finally:
            array.release()
    for mode in kernels.HALF_ROUNDINGS:
        if np.array_equal(kernels.to_half(probe, mode), got):
            return mode
    raise DeviceError(f"this device's half-float conversion rounds 1 + 3/4 and 1 + 1/4 of a "
                      f"half step to {got.tolist()}: no rounding mode the reference knows")


def max_elements(ctx: moderngl.Context | None = None) -> int:
    """Most elements one array may hold: TEX_WIDTH times the device's texture height limit,
    capped by the largest buffer a transform-feedback pass writes (16 bytes an element)."""
    ctx = ctx or context()
    rows = int(ctx.info["GL_MAX_TEXTURE_SIZE"])
    by_texture = TEX_WIDTH * rows
    by_memory = (1 << 31) // 16  # buffer sizes are GLsizeiptr, but drivers cap at 2 GiB
    return min(by_texture, by_memory)


# --------------------------------------------------------------------------- programs


def set_uniforms(program: moderngl.Program | moderngl.ComputeShader,
                 uniforms: Mapping[str, object]) -> None:
    """Set the uniforms the compiled program has (the compiler drops unused ones); a matrix
    given as a (4, 4) row-major array is written column-major, as GLSL reads it."""
    for key, value in uniforms.items():
        if key not in program:
            continue
        if isinstance(value, np.ndarray) and value.ndim == 2:
            program[key].write(np.ascontiguousarray(value.T, dtype="f4").tobytes())
        else:
            program[key].value = value


class Program:
    """``shaders/<name>.glsl`` compiled for a backend (``vertex``: its graphics stages, their
    outputs captured by transform feedback; ``compute``: its compute stage) under ``defines``,
    with its declared interface (:mod:`fluidbench.glsl`): :meth:`bind` takes the arrays by the
    names the shader declares them under and puts each on its unit or binding."""

    def __init__(self, name: str, defines: Mapping[str, object] | None, backend: str,
                 capture: str = "separate") -> None:
        self.name, self.backend, self.capture = name, backend, capture
        self.defines = dict(defines or {})
        self.file = glsl.load(name)
        self.declared = {d.name: d for d in self.file.interface.on(backend)}
        stages = (["compute"] if backend == "compute" else
                  [s for s in self.file.stages if s != "compute"])
        if not stages:
            raise glsl.ShaderError(f"shaders/{name}.glsl has no {backend} stage")
        self.sources = {s: glsl.source(name, s, self.defines) for s in stages}
        self.varyings = self.file.interface.varyings() if backend == "vertex" else []
        self.glsl = _compiled(name, tuple(self.sources.items()), tuple(self.varyings), capture)
    def bind(self, arrays: Mapping[str, Array], capture: bool = False) -> list[GpuArray]:
        """Put every array on its unit or binding; returns the outputs transform feedback
        captures (``capture``: then every output must be given), in order.  An array the
        program does not declare is an error: nothing is bound by position."""
        unknown = set(arrays) - set(self.declared)
        if unknown:
            raise KeyError(f"{self.name}: {sorted(unknown)} not declared (declares "
                           f"{', '.join(self.declared)})")
        if capture:
            missing = [d.name for d in self.file.interface.outputs(self.backend)
                       if d.name not in arrays]
            if missing:
                raise KeyError(f"{self.name}: needs its outputs {', '.join(missing)}")
        captured = []
        for name, array in arrays.items():
            decl = self.declared[name]
            kind = decl.kind(self.backend)
            slot = self.file.interface.slot(self.backend, name)
            if kind == "varying":
                captured.append(array)
            elif kind == "texture":
                if isinstance(array, GpuArray):
                    if "exact" in decl.options and array.half and not array.exact:
                        raise DeviceError(f"{self.name}: {name} reads at float32 an array "
                                          "in half storage made without its float32 texture "
                                          "(GpuArray exact=True)")
                    array = array.exact_texture if "exact" in decl.options else array.texture
                array.use(slot)
                if name in self.glsl:
                    self.glsl[name].value = slot
            elif kind == "image":
                if array.half:
                    raise DeviceError(f"{self.name}: {name} is stored in half floats, which "
                                      "the compute passes' rgba32f images cannot read")
                array.texture.bind_to_image(slot, read=True, write=False)
            else:
                (array.buffer if isinstance(array, GpuArray) else array).bind_to_storage_buffer(
                    slot)
        order = {d.name: k for k, d in enumerate(self.file.interface.outputs(self.backend))}
        return [arrays[n] for n in sorted((n for n in arrays if n in order), key=order.get)]

    def set(self, **uniforms: object) -> None:
        set_uniforms(self.glsl, uniforms)


@cache
def _compiled(name: str, sources: tuple[tuple[str, str], ...], varyings: tuple[str, ...],
              capture: str) -> moderngl.Program | moderngl.ComputeShader:
    """The program compiled and linked once per distinct source; a compiler error names the
    file and line where the code is written."""
    ctx = context()
    try:
        if sources[0][0] == "compute":
            return ctx.compute_shader(sources[0][1])
        return ctx.program(**{f"{stage}_shader": text for stage, text in sources},
                           varyings=list(varyings), varyings_capture_mode=capture)
    except moderngl.Error as exc:
        raise glsl.ShaderError(f"shaders/{name}.glsl: {glsl.where(name, str(exc))}") from exc


# --------------------------------------------------------------------------- arrays


def texture_size(n: int) -> tuple[int, int]:
    """The (width, rows) of the texture of an array of ``n`` elements: TEX_WIDTH wide, or one
    row only as wide as it is long (texel(i) is (i, 0) either way)."""
    rows = max(1, -(-n // TEX_WIDTH))
    return (TEX_WIDTH if rows > 1 else max(1, n)), rows


@dataclass
class GpuArray:
    """An array of ``n`` elements of ``components`` values, as a transform-feedback target
    (``buffer``) and as a 2D texture the next pass reads with texelFetch (``texture``).

    Element i lives at texel (i % TEX_WIDTH, i / TEX_WIDTH); an array of at most TEX_WIDTH
    elements is one row of n texels.

    ``storage = "f16"``: the texture holds half floats (the copy from the float32 buffer
    rounds, as the device's pixel unpack does), so every pass that gathers the array reads
    half the bytes; ``exact``: a float32 texture of the same buffer too, for the passes that
    must read what was written (a declaration's ``exact`` option: the integrator's own state,
    the reorder's gather).  Without half storage the exact texture is the texture.
    """

    n: int
    components: int
    dtype: str = "f4"
    storage: str = "f32"
    exact: bool = False
    buffer: moderngl.Buffer = field(init=False)
    texture: moderngl.Texture = field(init=False)
    exact_texture: moderngl.Texture = field(init=False)

    def __post_init__(self) -> None:
        if not _running:
            raise NotRecordable("an array made inside a case of choose that the host did not "
                                "take (a case uses arrays that exist)")
        ctx = context()
        if self.n > max_elements(ctx):
            raise DeviceError(
                f"{self.n} elements exceed the device's limit of {max_elements(ctx)} per array"
            )
        width, rows = texture_size(self.n)
        if self.storage not in ("f32", "f16"):
            raise ValueError(f"storage must be f32 or f16, got {self.storage!r}")
        if self.storage == "f16" and self.dtype != "f4":
            raise ValueError(f"half storage is for float arrays, not {self.dtype}")
        self.buffer = ctx.buffer(reserve=width * rows * self.components * 4)
        if self.half:
            # uploads stay GL_FLOAT (moderngl's f4): the driver converts into the half texture
            self.texture = ctx.texture((width, rows), self.components, dtype="f4",
                                       internal_format=HALF_FORMATS[self.components])
        else:
            self.texture = ctx.texture((width, rows), self.components, dtype=self.dtype)
        self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.exact_texture = self.texture
        if self.half and self.exact:
            self.exact_texture = ctx.texture((width, rows), self.components, dtype="f4")
            self.exact_texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        if _recorder is not None:
            _recorder.array(self, fresh=True)

    @property
    def half(self) -> bool:
        return self.storage == "f16"

    def _textures(self) -> list[moderngl.Texture]:
        return [self.texture] + ([self.exact_texture] if self.exact_texture is not self.texture
                                 else [])

    @property
    def nbytes(self) -> int:
        texels = self.texture.width * self.texture.height * self.components
        return self.buffer.size + sum(
            texels * (2 if texture is self.texture and self.half else 4)
            for texture in self._textures())

    def upload(self, values: np.ndarray) -> None:
        flat = self._write(values)
        if _recorder is not None:
            _recorder.upload(self, flat)

    def upload_random_pairs(self, pairs: np.ndarray, n: int, keys: int) -> None:
        """Upload a sort's fresh input: ``pairs`` holds n (key, slot) pairs with keys drawn
        uniformly from 0 .. keys - 1, then pairs (0xFFFFFFFF, slot).  A record holds the op
        ``random_pairs`` instead of the bytes: the page draws keys of its own, as fresh."""
        self._write(pairs)
        if _recorder is not None:
            _recorder.random_pairs(self, n, keys)

    def _write(self, values: np.ndarray) -> np.ndarray:
        flat = np.ascontiguousarray(values, dtype=_DTYPES[self.dtype]).reshape(-1)
        if flat.size != self.n * self.components:
            raise ValueError(f"expected {self.n}x{self.components} values, got {flat.size}")
        if _running:
            self.buffer.write(flat.tobytes())
            self._copy()
        return flat

    def _copy(self) -> None:
        for texture in self._textures():
            texture.write(self.buffer)

    def sync(self) -> None:
        """Copy the buffer (what the last pass wrote) into the texture (what passes read):
        into both, with an exact texture beside a half one."""
        if _running:
            self._copy()
        if _recorder is not None:
            _recorder.sync(self)

    def read_texture(self) -> np.ndarray:
        """What the passes that gather the array read: the texture's values (half floats
        widened back, where the storage is f16), in element order."""
        raw = np.frombuffer(self.texture.read(), dtype=_DTYPES[self.dtype])
        flat = raw[: self.n * self.components]
        return flat.reshape(self.n, self.components) if self.components > 1 else flat.copy()

    def read(self) -> np.ndarray:
        raw = np.frombuffer(self.buffer.read(size=self.n * self.components * 4),
                            dtype=_DTYPES[self.dtype])
        return raw.reshape(self.n, self.components) if self.components > 1 else raw.copy()

    def release(self) -> None:
        self.buffer.release()
        for texture in self._textures():
            texture.release()


@dataclass
class PingPong:
    """Two arrays of the same shape: passes read ``front`` and write ``back``, then swap."""

    front: GpuArray
    back: GpuArray

    @classmethod
    def like(cls, n: int, components: int, dtype: str = "f4", storage: str = "f32",
             exact: bool = False) -> PingPong:
        return cls(GpuArray(n, components, dtype, storage, exact),
                   GpuArray(n, components, dtype, storage, exact))

    def swap(self) -> None:
        self.front, self.back = self.back, self.front

    @property
    def nbytes(self) -> int:
        return self.front.nbytes + self.back.nbytes

    def release(self) -> None:
        self.front.release()
        self.back.release()


#: What a program binds by name: an array (its texture, or its buffer), a texture, a buffer.
Array = GpuArray | moderngl.Texture | moderngl.Buffer


class Pass:
    """One vertex-shader-per-element pass written through transform feedback.

    ``run`` binds the program's declared inputs as textures and its outputs as
    transform-feedback buffers (separate, in declaration order), sets uniforms, draws
    ``count`` points with the rasteriser off and copies each output buffer into its texture.
    """

    def __init__(self, name: str, defines: Mapping[str, object] | None = None) -> None:
        self.program = Program(name, defines, "vertex")
        self.vao = context().vertex_array(self.program.glsl, [])

    @property
    def name(self) -> str:
        return self.program.name

    def run(self, count: int, arrays: Mapping[str, Array], **uniforms: object) -> None:
        ctx = context()
        outputs = self.program.bind(arrays, capture=True)
        self.program.set(**uniforms)
        if _running:
            ctx.enable_only(moderngl.RASTERIZER_DISCARD)
            self.vao.transform([o.buffer for o in outputs], mode=moderngl.POINTS,
                               vertices=count)
            ctx.disable(moderngl.RASTERIZER_DISCARD)
        if _recorder is not None:
            _recorder.pass_(self.program, count, arrays, outputs, uniforms)
        for out in outputs:
            out.sync()


class Draw:
    """A program that draws with the rasteriser on (the marching-cubes forms, the particles),
    or captures what it would draw (its declared outputs, interleaved into one buffer)."""

    def __init__(self, name: str, defines: Mapping[str, object] | None = None,
                 content: Sequence[tuple[moderngl.Buffer, str, str, str]] = (),
                 index_buffer: moderngl.Buffer | None = None) -> None:
        """``content``: vertex buffers with their format and attributes, for a program that
        draws stored vertices (``index_buffer``: indexed) rather than one per invocation."""
        self.program = Program(name, defines, "vertex", capture="interleaved")
        self.reads_vertices = bool(content)
        ctx = context()
        self.vao = ctx.vertex_array(self.program.glsl, list(content), index_buffer=index_buffer,
                                    index_element_size=4)

    def draw(self, mode: int, vertices: int, arrays: Mapping[str, Array], first: int = 0,
             **uniforms: object) -> None:
        """Draw into the bound frame."""
        self.program.bind(arrays)
        self.program.set(**uniforms)
        if _running:
            self.vao.render(mode, vertices=vertices, first=first)
        if _recorder is not None:
            _recorder.draw(self, mode, vertices, first, arrays, uniforms)

    def draw_indirect(self, plan: Plan, command: str, mode: int,
                      arrays: Mapping[str, Array], **uniforms: object) -> None:
        """Draw with the counts the GPU wrote into ``plan``'s ``command`` field."""
        if _recorder is not None:
            raise NotRecordable("an indirect draw (counts the GPU wrote)")
        self.program.bind(arrays)
        self.program.set(**uniforms)
        self.vao.render_indirect(plan.buffer, mode, count=1, first=plan.struct.command(command))

    def capture(self, target: moderngl.Buffer, mode: int, vertices: int,
                arrays: Mapping[str, Array], first: int = 0, **uniforms: object) -> int:
        """Write the vertices the draw would make into ``target`` (the rasteriser off);
        returns the primitives written (a geometry stage decides how many)."""
        if _recorder is not None:
            raise NotRecordable("a draw captured for the host to read")
        ctx = context()
        self.program.bind(arrays)
        self.program.set(**uniforms)
        query = ctx.query(primitives=True)
        ctx.enable_only(moderngl.RASTERIZER_DISCARD)
        with query:
            self.vao.transform(target, mode=mode, vertices=vertices, first=first)
        ctx.disable(moderngl.RASTERIZER_DISCARD)
        return int(query.primitives)

    def release(self) -> None:
        self.vao.release()  # the program is the shared cache's


class Scatter:
    """The rasteriser's scatter, which WebGL2 has where it has no atomics or storage buffers:
    an unsigned-integer framebuffer laid out as an array of ``n`` elements is (element i at
    texel (i % TEX_WIDTH, i / TEX_WIDTH)), into which :meth:`draw` draws points, each writing
    one uint at the element it lands on; :meth:`read` then copies it into an array on the
    GPU (a pixel-pack read into the array's buffer, as RGBA_INTEGER: the one integer read
    every GLES 3.0 device offers, so the array is (n, 4) uint with the value in x)."""

    def __init__(self, n: int) -> None:
        ctx = context()
        self.n, self.size = n, texture_size(n)
        self.colour = ctx.texture(self.size, 1, dtype="u4")
        self.fbo = ctx.framebuffer([self.colour])
        # glClear leaves an integer buffer undefined (the page clears with clearBufferuiv,
        # which moderngl does not offer): a copy from a buffer of zeros clears it here
        self.zeros = ctx.buffer(bytes(4 * self.size[0] * self.size[1]))
        if _recorder is not None:
            _recorder.frame(self, self.size)

    def clear(self) -> None:
        """Every element 0."""
        if _running:
            self.colour.write(self.zeros)
        if _recorder is not None:
            _recorder.clear(self, self.size, (0.0, 0.0, 0.0, 0.0))

    def draw(self, draw: Draw, count: int, arrays: Mapping[str, Array],
             **uniforms: object) -> None:
        """``count`` points of ``draw`` (its program sets ``u_size``, the framebuffer's texels,
        to place them), no depth test."""
        ctx = context()
        if _running:
            self.fbo.use()
            ctx.enable_only(moderngl.PROGRAM_POINT_SIZE)
        if _recorder is not None:
            _recorder.bind(self, self.size)
        try:
            draw.draw(moderngl.POINTS, count, arrays, u_size=self.size, **uniforms)
        finally:
            if _running:
                ctx.enable_only(moderngl.NOTHING)
                ctx.extra["null_fbo"].use()
            if _recorder is not None:
                _recorder.unbind()

    def read(self, array: GpuArray) -> None:
        """The framebuffer into ``array`` ((n, 4) uint, x the value), buffer and texture."""
        if (array.n, array.components, array.dtype) != (self.n, 4, "u4"):
            raise ValueError(f"a scatter of {self.n} elements reads into an ({self.n}, 4) u4 "
                             f"array, not ({array.n}, {array.components}) {array.dtype}")
        if _running:
            self.fbo.read_into(array.buffer, components=4, dtype="u4")
        if _recorder is not None:
            _recorder.read(self, self.size, array)
        array.sync()

    def release(self) -> None:
        self.fbo.release()
        self.colour.release()
        self.zeros.release()


# --------------------------------------------------------------------------- plans


@dataclass(frozen=True)
class Field:
    """One field of a :class:`Struct`: ``words`` uints, ``count`` times, its offset a multiple
    of ``align`` words."""

    name: str
    words: int = 1
    count: int = 1
    align: int = 1


def dispatch(name: str) -> Field:
    """An indirect dispatch's work-group counts (x, y, z)."""
    return Field(name, 3)


def draw_elements(name: str) -> Field:
    """An indexed indirect draw (count, instances, first index, base vertex, base instance),
    where moderngl's render_indirect can address it (a multiple of its 20 bytes)."""
    return Field(name, 5, align=5)


class Struct:
    """A control buffer the GPU writes (indirect draw and dispatch arguments, counters),
    declared once with named fields: the shaders get each field's word offset as a
    ``#define <PREFIX>_<FIELD>`` (:meth:`defines`), Python reads fields by name."""

    def __init__(self, prefix: str, *fields: Field) -> None:
        self.prefix, self.fields = prefix, fields
        self.offsets: dict[str, int] = {}
        words = 0
        for f in fields:
            words += -words % f.align
            self.offsets[f.name] = words
            words += f.words * f.count
        self.words = words

    def defines(self) -> dict[str, int]:
        return {f"{self.prefix}_{f.name.upper()}": self.offsets[f.name] for f in self.fields}

    def offset(self, name: str, index: int = 0) -> int:
        """Byte offset of a field (of its ``index``-th element)."""
        f = next(f for f in self.fields if f.name == name)
        return 4 * (self.offsets[name] + index * f.words)

    def command(self, name: str) -> int:
        """A draw command's index in units of its own size (how moderngl addresses it)."""
        f = next(f for f in self.fields if f.name == name)
        return self.offsets[name] // f.words

    def values(self, words: np.ndarray) -> dict[str, np.ndarray | int]:
        out: dict[str, np.ndarray | int] = {}
        for f in self.fields:
            part = words[self.offsets[f.name]:self.offsets[f.name] + f.words * f.count]
            out[f.name] = int(part[0]) if f.words * f.count == 1 else part.reshape(
                f.count, f.words).squeeze()
        return out


class Plan:
    """A :class:`Struct` in a GPU buffer (bound by name like any array)."""

    def __init__(self, struct: Struct) -> None:
        self.struct = struct
        self.buffer = context().buffer(reserve=4 * struct.words)

    def read(self) -> dict[str, np.ndarray | int]:
        """The fields' values (a read-back: for after a step)."""
        return self.struct.values(np.frombuffer(self.buffer.read(), dtype=np.uint32))

    @property
    def nbytes(self) -> int:
        return self.buffer.size

    def release(self) -> None:
        self.buffer.release()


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
    with unrecorded():  # the device's calibration, not the job's work
        out = GpuArray(1 << 20, 4)
        calib = Pass("calibrate")
        query = ctx.query(time=True)
        ctx.finish()
        start = time.perf_counter()
        with query:
            for _ in range(8):
                calib.run(1 << 20, {"value": out})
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
        if _recorder is not None:
            _recorder.stage(name)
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
        if _recorder is not None:
            _recorder.stage(None)


# --------------------------------------------------------------------------- compute


#: Invocations per work group of every compute kernel (shaders see it as LOCAL_SIZE).  GLES 3.1
#: guarantees only 128 (MAX_COMPUTE_WORK_GROUP_INVOCATIONS); current mobile GPUs and llvmpipe
#: take 256 or more, and the bitonic kernels' shared-memory blocks need 2 * 256 elements.
LOCAL_SIZE = 256
_MAX_GROUPS_X = 65535  # the GLES 3.1 minimum of MAX_COMPUTE_WORK_GROUP_COUNT[0]


class Kernel:
    """One compute-shader pass over ``count`` invocations (the beyond-the-report variants only).

    Arrays are bound by the names the shader declares them under: storage buffers (a
    :class:`GpuArray`'s buffer: its texture is not updated, call ``sync`` where a vertex pass
    reads it next), read-only images (``fetch``: the reads of a neighbour loop) or textures.
    Every dispatch ends with a memory barrier, so the next pass, compute or transform
    feedback, sees what this one wrote.  Invocations beyond ``count`` run when it is not a
    multiple of LOCAL_SIZE: shaders compare ``invocation()`` with ``u_count``.
    """

    def __init__(self, name: str, defines: Mapping[str, object] | None = None) -> None:
        self.program = Program(name, {"LOCAL_SIZE": LOCAL_SIZE, **(defines or {})}, "compute")

    @property
    def name(self) -> str:
        return self.program.name

    def run(self, count: int, arrays: Mapping[str, Array], groups: int | None = None,
            **uniforms: object) -> None:
        """``count`` invocations, or exactly ``groups`` work groups; ``u_count`` is set to
        ``count`` unless the uniforms name it."""
        if _recorder is not None:
            _recorder.compute(self.program)
        self.program.bind(arrays)
        self.program.set(**{"u_count": count, **uniforms})
        total = -(-count // LOCAL_SIZE) if groups is None else groups
        if total > 0:
            x = min(total, _MAX_GROUPS_X)
            self.program.glsl.run(x, -(-total // x))
        context().memory_barrier()

    def run_indirect(self, plan: Plan, field: str, arrays: Mapping[str, Array],
                     index: int = 0, **uniforms: object) -> None:
        """Work-group counts read on the GPU from ``plan``'s dispatch ``field`` (its
        ``index``-th): the size of the work follows a count the GPU computed, no read-back."""
        if _recorder is not None:
            _recorder.compute(self.program)
        self.program.bind(arrays)
        self.program.set(**uniforms)
        self.program.glsl.run_indirect(plan.buffer, plan.struct.offset(field, index))
        context().memory_barrier()


# --------------------------------------------------------------------------- recording


class NotRecordable(DeviceError):
    """Work a record cannot hold: what WebGL2 lacks (compute shaders, geometry shaders, draws
    the GPU sizes) or what the host reads back to use (but a count that picks among cases of
    what follows: :func:`choose`)."""


_recorder: Recorder | None = None
#: False while a recorder writes down a case of :func:`choose` that the host did not take:
#: passes and syncs are recorded, not run.
_running = True

#: GL uniform types as a record names them (sampler uniforms are a pass's inputs).
_UNIFORM_TYPES = {0x1404: "int", 0x1405: "uint", 0x1406: "float", 0x8B56: "bool",
                  0x8B51: "vec3", 0x8B53: "ivec2", 0x8B54: "ivec3", 0x8B5C: "mat4"}
_MODES = {moderngl.TRIANGLES: "TRIANGLES", moderngl.LINES: "LINES", moderngl.POINTS: "POINTS"}


@contextmanager
def recording(recorder: Recorder) -> Iterator[Recorder]:
    """Inside the block, everything issued here is also written into ``recorder``."""
    global _recorder
    if _recorder is not None:
        raise RuntimeError("a recorder is already active")
    _recorder = recorder
    try:
        yield recorder
    finally:
        _recorder = None


@contextmanager
def unrecorded() -> Iterator[None]:
    """Inside the block nothing is recorded: a preparation whose result the record uploads
    where it is used, or the device's own calibration."""
    global _recorder
    saved, _recorder = _recorder, None
    try:
        yield
    finally:
        _recorder = saved


def choose(array: GpuArray, element: int, bounds: Sequence[int],
           case: Callable[[int], None]) -> int:
    """The host's one decision from a read-back: read ``element`` of ``array`` (an integer),
    run ``case(k)`` for the first ``bounds[k]`` at least that value, and return the value.

    This is how the vertex backend sizes work by what the GPU counted, which GLES 3.0 and
    WebGL2 cannot do on the GPU (they have no indirect dispatch).  A case issues passes and
    syncs on arrays that exist already, and changes nothing on the host but what it issues.
    While recording, every case is written down (op ``choose``): the page reads the same
    element and replays the case it picks.  The case the value picks runs; the others are
    recorded without running."""
    global _running
    if not _running:
        raise NotRecordable("a choose inside a case of another")
    if array.dtype == "f4" or not 0 <= element < array.n:
        raise ValueError(f"choose reads an element of an integer array, not {element} of "
                         f"{array.n} {array.dtype}")
    bounds = [int(b) for b in bounds]
    if not bounds or bounds[0] < 0 or bounds != sorted(set(bounds)):
        raise ValueError(f"bounds must rise strictly from 0 or more, got {bounds}")
    word = np.frombuffer(array.buffer.read(size=4, offset=4 * array.components * element),
                         dtype=_DTYPES[array.dtype])
    value = int(word[0])
    chosen = next((k for k, bound in enumerate(bounds) if value <= bound), None)
    if chosen is None:
        raise DeviceError(f"read {value}, above every case ({bounds[-1]})")
    if _recorder is None:
        case(chosen)
        return value
    routines = []
    for k in range(len(bounds)):
        with _recorder.capture() as ops:
            _running = k == chosen
            try:
                case(k)
            finally:
                _running = True
        routines.append(_recorder.routine(ops))
    # took: the case the native host took (the page's choice must be the same)
    _recorder.op("choose", array=_recorder.array(array), element=int(element), took=chosen,
                 cases=[{"upTo": b, "routine": r} for b, r in zip(bounds, routines, strict=True)])
    return value


def recorder() -> Recorder | None:
    """The active recorder, for the stages that issue work outside this module (a frame's
    clear and presentation, the step control's check); None when nothing is recorded."""
    return _recorder


def _base64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


class Recorder:
    """What the vertex-shader backend issues, as the parts of a record
    (:mod:`fluidbench.web.record`): programs (their sources as GLSL ES 3.00), arrays,
    constant textures, frames, the ops of the setup and of each repetition, and the arrays
    that hold results.

    Everything is numbered where it is first met.  An array made while recording starts
    empty, as the page's do; one made before it is uploaded in the setup with what it holds
    when first met (no recorded op wrote it before, so that is what the page needs).  A
    compute or geometry program, an indirect draw or a capture raises :class:`NotRecordable`.
    """

    def __init__(self) -> None:
        self.programs: list[dict[str, Any]] = []
        self.arrays: list[dict[str, Any]] = []
        self.textures: list[dict[str, Any]] = []
        self.frames: list[dict[str, Any]] = []
        self.setup: list[dict[str, Any]] = []
        self.repetitions: list[list[dict[str, Any]]] = []
        self.routines: list[list[dict[str, Any]]] = []
        self._routine: dict[str, int] = {}  # a routine's ops as JSON -> its number
        self.results: dict[str, int] = {}
        self.ops = self.setup  # where the next op goes
        self._number: dict[int, int] = {}  # id of a recorded object -> its place in its list
        self._kept: list[object] = []  # what has a number stays alive, so no id is reused
        self._bound: list[int] = []  # frames bound, innermost last

    # ------------------------------------------------------------------ the record

    def repetition(self) -> None:
        """The ops from here on are the next repetition's."""
        self.repetitions.append([])
        self.ops = self.repetitions[-1]

    @contextmanager
    def capture(self) -> Iterator[list[dict[str, Any]]]:
        """Inside the block, ops go into the list it gives (a case of a ``choose``)."""
        saved, self.ops = self.ops, []
        try:
            yield self.ops
        finally:
            self.ops = saved

    def routine(self, ops: list[dict[str, Any]]) -> int:
        """The number of a list of ops in the record's routines, the same list once."""
        for op in ops:
            if op["op"] in ("stage", "choose", "check", "present"):
                raise NotRecordable(f"an op {op['op']} inside a case of a choose")
        key = json.dumps(ops, sort_keys=True)
        if key not in self._routine:
            self._routine[key] = len(self.routines)
            self.routines.append(ops)
        return self._routine[key]

    def result(self, name: str, array: GpuArray) -> None:
        """``array`` holds the result ``name`` at the end (what a test reads back)."""
        self.results[name] = self.array(array)

    def parts(self) -> dict[str, Any]:
        """Everything but the envelope (format, host): ``texWidth`` to ``results``."""
        arrays = [{**a, "label": a["label"] or f"array {k}"} for k, a in enumerate(self.arrays)]
        return {"texWidth": TEX_WIDTH, "programs": self.programs, "arrays": arrays,
                "textures": self.textures, "frames": self.frames, "setup": self.setup,
                "repetitions": self.repetitions, "routines": self.routines,
                "results": dict(self.results)}

    def _numbered(self, item: object, items: list[dict[str, Any]],
                  spec: Any) -> tuple[int, bool]:
        """``item``'s number, and whether it is new (``spec()`` describes it then)."""
        key = id(item)
        if key in self._number:
            return self._number[key], False
        self._number[key] = len(items)
        self._kept.append(item)
        items.append(spec())
        return len(items) - 1, True

    # ------------------------------------------------------------------ objects

    def array(self, array: GpuArray, fresh: bool = False, label: str | None = None) -> int:
        """The array's number; ``fresh``: made now (empty, as the page makes it) or about to
        be written whole, so nothing of what it holds is uploaded."""
        index, new = self._numbered(array, self.arrays, lambda: {
            "n": array.n, "components": array.components, "dtype": array.dtype,
            "width": array.texture.width, "height": array.texture.height,
            "storage": array.storage,
            "exact": array.exact_texture is not array.texture, "label": None})
        if new and not fresh:
            data = array.buffer.read(size=array.n * array.components * 4)
            self.setup.append({"op": "upload", "array": index, "data": _base64(data)})
        if label is not None and self.arrays[index]["label"] is None:
            self.arrays[index]["label"] = label
        return index

    def texture(self, texture: moderngl.Texture) -> int:
        """A constant texture's number (its bytes read once, when first met)."""
        return self._numbered(texture, self.textures, lambda: {
            "width": texture.width, "height": texture.height,
            "components": texture.components, "dtype": texture.dtype,
            "data": _base64(texture.read())})[0]

    def frame(self, frame: object, size: tuple[int, int]) -> int:
        """A framebuffer's number: ``rgba8`` colour and depth (what is drawn and shown), or
        ``r32ui`` colour alone (a :class:`Scatter`)."""
        kind = "r32ui" if isinstance(frame, Scatter) else "rgba8"
        return self._numbered(frame, self.frames, lambda: {
            "width": int(size[0]), "height": int(size[1]), "format": kind})[0]

    def program(self, program: Program) -> int:
        """A program's number, given where it is first used (a scene builds stages it never
        runs); its stages as WebGL2 compiles them (GLSL ES 3.00)."""
        if "geometry" in program.sources:
            raise NotRecordable(f"shaders/{program.name}.glsl has a geometry stage (WebGL2 has "
                                "no geometry shaders)")

        def spec() -> dict[str, Any]:
            source = {stage: glsl.source(program.name, stage, program.defines, target="webgl2")
                      for stage in program.sources}
            return {"name": program.name, "vertex": source["vertex"],
                    "fragment": source.get("fragment"), "varyings": list(program.varyings),
                    "capture": program.capture}
        return self._numbered(program.glsl, self.programs, spec)[0]

    def compute(self, program: Program) -> None:
        raise NotRecordable(f"shaders/{program.name}.glsl runs as a compute shader (WebGL2 has "
                            "no compute shaders)")

    # ------------------------------------------------------------------ ops

    def op(self, kind: str, **fields: Any) -> None:
        self.ops.append({"op": kind, **fields})

    def upload(self, array: GpuArray, flat: np.ndarray) -> None:
        self.op("upload", array=self.array(array, fresh=True), data=_base64(flat.tobytes()))

    def random_pairs(self, array: GpuArray, n: int, keys: int) -> None:
        self.op("random_pairs", array=self.array(array, fresh=True), n=int(n), keys=int(keys))

    def sync(self, array: GpuArray) -> None:
        self.op("sync", array=self.array(array))

    def stage(self, name: str | None) -> None:
        self.op("stage", name=name)

    def pass_(self, program: Program, count: int, arrays: Mapping[str, Array],
              outputs: Sequence[GpuArray], uniforms: Mapping[str, object]) -> None:
        names = {id(value): name for name, value in arrays.items()}
        self.op("pass", program=self.program(program), count=int(count),
                inputs=self._inputs(program, arrays),
                outputs=[self.array(o, label=names[id(o)]) for o in outputs],
                uniforms=self._uniforms(program, uniforms))

    def draw(self, draw: Draw, mode: int, vertices: int, first: int,
             arrays: Mapping[str, Array], uniforms: Mapping[str, object]) -> None:
        if draw.reads_vertices or first or mode not in _MODES:
            raise NotRecordable(f"a draw of {draw.program.name} from vertex buffers or a first "
                                "vertex, or in a mode other than triangles, lines and points")
        if not self._bound:
            raise NotRecordable(f"a draw of {draw.program.name} outside a frame")
        self.op("draw", program=self.program(draw.program), frame=self._bound[-1],
                mode=_MODES[mode], count=int(vertices), inputs=self._inputs(draw.program, arrays),
                uniforms=self._uniforms(draw.program, uniforms))

    def bind(self, frame: object, size: tuple[int, int]) -> None:
        self._bound.append(self.frame(frame, size))

    def unbind(self) -> None:
        self._bound.pop()

    def clear(self, frame: object, size: tuple[int, int], colour: Sequence[float]) -> None:
        self.op("clear", frame=self.frame(frame, size), colour=[float(c) for c in colour])

    def read(self, frame: object, size: tuple[int, int], array: GpuArray) -> None:
        self.op("read", frame=self.frame(frame, size), array=self.array(array, fresh=True))

    def present(self, frame: object, size: tuple[int, int]) -> None:
        self.op("present", frame=self.frame(frame, size))

    def check(self, clock: GpuArray) -> None:
        """The host reads the step control's clock (the page does too, at the same op)."""
        self.op("check", clock=self.array(clock, label="clock"))

    def _inputs(self, program: Program, arrays: Mapping[str, Array]) -> dict[str, Any]:
        inputs: dict[str, Any] = {}
        for name, value in arrays.items():
            if program.declared[name].kind("vertex") != "texture":
                continue
            if isinstance(value, GpuArray):
                inputs[name] = {"array": self.array(value, label=name)}
                if "exact" in program.declared[name].options and value.half:
                    inputs[name]["exact"] = True  # its float32 texture, not the half one
            elif isinstance(value, moderngl.Texture):
                inputs[name] = {"texture": self.texture(value)}
            else:
                raise NotRecordable(f"{program.name}: {name} is a buffer, which only compute "
                                    "shaders read")
        return inputs

    @staticmethod
    def _uniforms(program: Program, uniforms: Mapping[str, object]) -> dict[str, Any]:
        """The uniforms the compiled program has, as ``[type, value]`` (matrices
        column-major, as GLSL reads them)."""
        out: dict[str, Any] = {}
        for name, value in uniforms.items():
            if name not in program.glsl:
                continue
            kind = _UNIFORM_TYPES.get(program.glsl[name].gl_type)
            if kind is None:
                raise NotRecordable(f"{program.name}: uniform {name} has GL type "
                                    f"0x{program.glsl[name].gl_type:x}")
            if kind == "mat4":
                matrix = np.asarray(value, dtype=np.float64)
                flat = (matrix.T if matrix.ndim == 2 else matrix).reshape(-1)
                out[name] = [kind, [float(v) for v in flat]]
            elif kind in ("vec3", "ivec2", "ivec3"):
                cast = float if kind == "vec3" else int
                out[name] = [kind, [cast(v) for v in value]]  # type: ignore[attr-defined]
            elif kind == "float":
                out[name] = [kind, float(value)]  # type: ignore[arg-type]
            elif kind == "bool":
                out[name] = [kind, bool(value)]
            else:
                out[name] = [kind, int(value)]  # type: ignore[call-overload]
        return out
