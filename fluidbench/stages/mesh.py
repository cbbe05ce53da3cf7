"""Stage 8: marching cubes (report section 2.4) in the report's two forms, same case table.

- ``classic``: pass 1, one invocation per cell ((S-1)^3) computes the cube index; pass 2, with the
  rasteriser on, 15 vertex invocations per cell look the case table up and each emits a vertex
  or a degenerate one.
- ``geometry``: one invocation per cell; a geometry shader emits the cell's 0-5 triangles.

Both draw straight into a framebuffer (the report's formulation: marching cubes output goes to
the rasteriser) and both can instead capture their triangles through transform feedback, for
export and accuracy measurements (:meth:`MarchingCubes.capture`).  Vertices are interpolated on
cell edges at the iso value; normals are the interpolated field gradient, negated (out of the
fluid).  Every form takes the (S^3, 4) (phi, grad phi) field the field stage writes, or phi alone
(an (S^3,) array, a quarter of the bytes, what VTK's Flying Edges takes), whose gradient the
forms then compute by central differences where they interpolate a vertex.  A form made with
``closed=True`` reads the samples on the grid's boundary as empty, so a fluid resting on the
domain's walls gets a closed surface just inside them (what a scene's surface uses; the open
form is plain marching cubes, comparable with other implementations).
Every vertex carries the id of the grid edge it lies on (``3 * lower node + axis``): two
cells sharing an edge compute the same vertex, so the id welds the triangle soup into an indexed
mesh and makes "the same triangle set" an exact comparison.

:mod:`fluidbench.registry` maps a scene's ``[surface] method`` to its form;
:func:`marching_cubes_reference` is the float64 NumPy version with the same table.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Protocol

import moderngl
import numpy as np

from fluidbench import glsl
from fluidbench.errors import InputError
from fluidbench.gl import (
    TEX_WIDTH,
    Draw,
    GpuArray,
    Kernel,
    Pass,
    Plan,
    Struct,
    context,
    dispatch,
    draw_elements,
)
from fluidbench.gl import Field as Word
from fluidbench.limits import MAX_SAMPLES
from fluidbench.scan import ExclusiveScan
from fluidbench.stages import Stage, State
from fluidbench.stages.field import (
    FIELD_COMPONENTS,
    SampleGrid,
    as_volume,
    from_volume,
    layout_defines,
    node_coords,
)
from fluidbench.stages.mc_tables import (
    CORNERS,
    MAX_TRIANGLES,
    SLOTS,
    edge_axis_origin,
    triangle_counts,
    triangle_table,
)
from fluidbench.stages.render import Frame, View

if TYPE_CHECKING:
    from fluidbench.scene import Scene

#: One captured vertex, as the forms declare their outputs: local position, normal, grid
#: edge id (-1: a degenerate slot).
VERTEX = glsl.load("mc_classic").interface.dtype("vertex")
#: Largest transform-feedback buffer one capture chunk writes.
CAPTURE_BYTES = 64 << 20


# --------------------------------------------------------------------------- host mesh


@dataclass
class Mesh:
    """An indexed triangle mesh: world-space vertices, unit normals, faces, and for every
    vertex the grid edge it was interpolated on."""

    vertices: np.ndarray  # (V, 3) float64
    normals: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside the fluid
    edges: np.ndarray  # (V,) int64 grid edge ids

    @classmethod
    def from_soup(cls, positions: np.ndarray, normals: np.ndarray, edges: np.ndarray,
                  grid: SampleGrid) -> Mesh:
        """Weld 3F soup vertices (domain-local) by grid edge id."""
        edges = np.asarray(edges, dtype=np.int64)
        unique, first, inverse = np.unique(edges, return_index=True, return_inverse=True)
        local = np.asarray(positions, dtype=np.float64)[first]
        return cls(local + np.asarray(grid.origin), np.asarray(normals, dtype=np.float64)[first],
                   inverse.reshape(-1, 3).astype(np.int64), unique)

    @property
    def n_triangles(self) -> int:
        return int(len(self.faces))

    def triangle_set(self) -> np.ndarray:
        """(F, 3) edge-id triples, each rotated to start at its smallest id (winding kept),
        rows sorted: two meshes with the same triangles (up to order) give equal arrays."""
        tri = self.edges[self.faces]
        shift = np.argmin(tri, axis=1)
        rows = np.arange(len(tri))[:, None]
        rotated = tri[rows, (shift[:, None] + np.arange(3)) % 3]
        return rotated[np.lexsort(rotated.T[::-1])]

    def area(self) -> float:
        v = self.vertices[self.faces]
        return float(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]),
                                          axis=1).sum())

    def volume(self) -> float:
        """Signed enclosed volume (divergence theorem); positive for outward winding."""
        v = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)

    def edge_use(self) -> np.ndarray:
        """How many triangles use each undirected mesh edge (2 everywhere on a closed mesh)."""
        pairs = np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]],
                                self.faces[:, [2, 0]]])
        _, counts = np.unique(np.sort(pairs, axis=1), axis=0, return_counts=True)
        return counts


def _empty_mesh() -> Mesh:
    return Mesh(np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3), dtype=np.int64),
                np.empty(0, dtype=np.int64))


def outside_value(iso: float) -> float:
    """What a closed form reads on the boundary: no fluid (phi = 0), or below a non-positive iso."""
    return 0.0 if iso > 0.0 else iso - 1.0


def close_at_walls(field: np.ndarray, grid: SampleGrid, iso: float) -> np.ndarray:
    """The (S^3, 4) field as a closed form reads it: boundary samples empty (at most
    :func:`outside_value`), with a gradient of one sample step pointing into the domain."""
    s = grid.samples
    out = np.array(field, dtype=np.float64)
    nodes = node_coords(np.arange(grid.n), s)
    inward = (nodes == 0).astype(np.float64) - (nodes == s - 1)
    wall = np.any(inward != 0, axis=1)
    out[wall, 0] = np.minimum(out[wall, 0], outside_value(iso))
    out[wall, 1:] = inward[wall] / np.asarray(grid.spacing)
    return out


def check_iso(iso: float) -> float:
    value = float(iso)
    if not np.isfinite(value):
        raise InputError(f"iso = {iso!r} must be a finite number")
    return value


# --------------------------------------------------------------------------- GPU forms


@cache
def _table_texture(ctx_id: int) -> moderngl.Texture:
    table = triangle_table()
    texture = context().texture((table.shape[1], table.shape[0]), 1,
                                np.ascontiguousarray(table).tobytes(), dtype="i4")
    texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
    return texture


def table_texture() -> moderngl.Texture:
    """The case table as a 16 x 256 integer texture (one per context)."""
    return _table_texture(id(context()))


@cache
def _case_buffer(ctx_id: int) -> moderngl.Buffer:
    table = triangle_table().copy()
    table[:, SLOTS] = triangle_counts()
    return context().buffer(np.ascontiguousarray(table, dtype="<i4").tobytes())


def case_buffer() -> moderngl.Buffer:
    """The case table as a storage buffer for compute shaders: 16 ints a case, the 16th its
    triangle count (one per context)."""
    return _case_buffer(id(context()))


class Mesher(Stage, Protocol):
    """A marching-cubes form: as a stage, ``run`` draws the iso surface of ``state.field``
    into ``state.frame``; ``draw`` does so for any field, frame and view, ``capture`` returns
    the triangles of a field as a :class:`Mesh`.  ``closed``: the grid's boundary samples
    read as empty (see :func:`close_at_walls`)."""

    closed: bool
    iso: float
    triangles: int  # of the last capture

    def draw(self, field: GpuArray, grid: SampleGrid, iso: float, frame: Frame,
             view: View) -> None: ...

    def capture(self, field: GpuArray, grid: SampleGrid, iso: float) -> Mesh: ...


class _Form:
    """What the forms share: the iso value and closure a scene gives them, their uniforms,
    their capture chunks and how they weld a capture."""

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 closed: bool | None = None) -> None:
        """A scene's surface closes along the domain's walls (``closed`` unless given)."""
        surface = scene.surface if scene is not None else None
        self.iso = surface.iso if surface is not None else 0.5
        self.closed = (scene is not None) if closed is None else closed
        self.triangles = 0

    def run(self, state: State) -> None:
        with state.frame.bound():
            self.draw(state.field, state.grid, self.iso, state.frame, state.view)

    def _grid_uniforms(self, grid: SampleGrid, iso: float) -> dict[str, object]:
        return {"u_iso": float(iso), "u_samples": grid.samples, "u_spacing": grid.spacing,
                "u_closed": self.closed, "u_outside": outside_value(iso)}

    @staticmethod
    def _view_uniforms(view: View) -> dict[str, object]:
        return {"u_mvp": view.mvp, "u_eye": tuple(view.eye), "u_light": tuple(view.light),
                "u_colour": SURFACE_COLOUR}

    def _chunks(self, grid: SampleGrid, vertices_per_cell: int) -> list[tuple[int, int]]:
        per_chunk = max(1, CAPTURE_BYTES // (vertices_per_cell * VERTEX.itemsize))
        return [(c, min(per_chunk, grid.cells - c)) for c in range(0, grid.cells, per_chunk)]

    def _weld(self, parts: list[np.ndarray], grid: SampleGrid) -> Mesh:
        soup = np.concatenate(parts) if parts else np.empty(0, VERTEX)
        self.triangles = len(soup) // 3
        if len(soup) == 0:
            return _empty_mesh()
        return Mesh.from_soup(soup["position"], soup["normal"], soup["edge"], grid)


SURFACE_COLOUR = (0.25, 0.55, 0.85)


def _check_field(field: GpuArray, grid: SampleGrid) -> None:
    if field.n != grid.n or field.components not in FIELD_COMPONENTS:
        raise ValueError(f"field array must be ({grid.n}, 4) or ({grid.n}, 1) for "
                         f"S = {grid.samples}, got ({field.n}, {field.components})")


class _GraphicsForm(_Form):
    """A form drawn by a graphics program (one per field layout) that can capture what it
    draws through transform feedback (its declared outputs, one VERTEX each)."""

    shader = ""

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 closed: bool | None = None) -> None:
        super().__init__(scene, defines, closed)
        self.programs = {c: Draw(self.shader, layout_defines(c) or None)
                         for c in FIELD_COMPONENTS}

    def _inputs(self, field: GpuArray, grid: SampleGrid) -> dict[str, object]:
        _check_field(field, grid)
        return {"u_field": field, "u_triangles": table_texture()}

    def release(self) -> None:
        for draw in self.programs.values():
            draw.release()


class ClassicMarchingCubes(_GraphicsForm):
    """The report's classic form: classify pass + 15 vertex invocations per cell."""

    shader = "mc_classic"

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 closed: bool | None = None) -> None:
        super().__init__(scene, defines, closed)
        self.classify = Pass("mc_classify")  # reads phi alone, from either layout
        self.cubes: GpuArray | None = None

    def _classify(self, field: GpuArray, grid: SampleGrid, iso: float) -> dict[str, object]:
        inputs = self._inputs(field, grid)
        if self.cubes is None or self.cubes.n != grid.cells:
            if self.cubes is not None:
                self.cubes.release()
            self.cubes = GpuArray(grid.cells, 1, "i4")
        self.classify.run(grid.cells, {"u_field": field, "cube": self.cubes},
                          **self._grid_uniforms(grid, iso))
        return {**inputs, "u_cubes": self.cubes}

    def draw(self, field: GpuArray, grid: SampleGrid, iso: float, frame: Frame,
             view: View) -> None:
        inputs = self._classify(field, grid, iso)
        with frame.bound():
            self.programs[field.components].draw(
                moderngl.TRIANGLES, SLOTS * grid.cells, inputs,
                **self._grid_uniforms(grid, iso), **self._view_uniforms(view))

    def capture(self, field: GpuArray, grid: SampleGrid, iso: float) -> Mesh:
        iso = check_iso(iso)
        inputs = self._classify(field, grid, iso)
        draw = self.programs[field.components]
        parts = []
        chunks = self._chunks(grid, SLOTS)
        buffer = context().buffer(reserve=chunks[0][1] * SLOTS * VERTEX.itemsize)
        try:
            for first, count in chunks:
                draw.capture(buffer, moderngl.TRIANGLES, SLOTS * count, inputs,
                             first=SLOTS * first, u_mvp=np.eye(4),
                             **self._grid_uniforms(grid, iso))
                soup = np.frombuffer(buffer.read(size=SLOTS * count * VERTEX.itemsize), VERTEX)
                parts.append(soup[soup["edge"] >= 0])
        finally:
            buffer.release()
        return self._weld(parts, grid)

    def release(self) -> None:
        super().release()
        if self.cubes is not None:
            self.cubes.release()
            self.cubes = None


class GeometryMarchingCubes(_GraphicsForm):
    """The report's geometry-shader form: one invocation per cell emits its triangles."""

    shader = "mc_geometry"

    def draw(self, field: GpuArray, grid: SampleGrid, iso: float, frame: Frame,
             view: View) -> None:
        with frame.bound():
            self.programs[field.components].draw(
                moderngl.POINTS, grid.cells, self._inputs(field, grid),
                **self._grid_uniforms(grid, iso), **self._view_uniforms(view))

    def capture(self, field: GpuArray, grid: SampleGrid, iso: float) -> Mesh:
        iso = check_iso(iso)
        inputs = self._inputs(field, grid)
        draw = self.programs[field.components]
        chunks = self._chunks(grid, SLOTS)
        buffer = context().buffer(reserve=chunks[0][1] * SLOTS * VERTEX.itemsize)
        parts = []
        try:
            for first, count in chunks:
                written = 3 * draw.capture(buffer, moderngl.POINTS, count, inputs, first=first,
                                           u_mvp=np.eye(4), **self._grid_uniforms(grid, iso))
                if written:  # a zero-size read cannot map the buffer
                    parts.append(np.frombuffer(buffer.read(size=written * VERTEX.itemsize),
                                               VERTEX))
        finally:
            buffer.release()
        return self._weld(parts, grid)


def _inside_words(grid: SampleGrid) -> int:
    """Words of inside bits INSIDE writes: 32 nodes a word, over whole pairs of the field
    texture's rows (a gather reads two)."""
    rows = -(-grid.n // TEX_WIDTH)
    return (rows + rows % 2) * (TEX_WIDTH // 32)


#: The compact form's plan (mc_compact.glsl): the indexed indirect draw, GENERATE's and
#: VERTICES's work groups, and the cells with triangles, the triangles and the vertices.
COMPACT_PLAN = Struct("PLAN", draw_elements("draw"), dispatch("generate"), Word("cells"),
                      Word("triangles"), Word("vertices"), dispatch("place"))


class CompactMarchingCubes(_Form):
    """Marching cubes with stream compaction (compute shaders, beyond the report), in the
    manner of Flying Edges: an inside bit per node, then by rows of nodes along x the crossed
    grid edges (one vertex each, shared by the triangles around the edge) and the triangle
    counts of the cells, a scan, the vertices and one entry per triangle, and one invocation
    per triangle writing its three vertex indices (mc_compact.glsl), drawn with an indexed
    indirect draw.  :meth:`generate` is the extraction alone, into those GPU buffers;
    :meth:`draw` adds the draw.  The counts never leave the GPU in either; the buffers hold
    ``capacity`` triangles and three times as many vertices (what does not fit is not drawn,
    and :meth:`capture`, which reads the counts back, grows them and runs again)."""

    VERTEX_FORMAT = "3f 3f 4x"  # the edge id is for capture only
    PASSES = ("INSIDE", "COUNT", "LIST", "VERTICES", "GENERATE")

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 closed: bool | None = None) -> None:
        super().__init__(scene, defines, closed)
        plan = COMPACT_PLAN.defines()
        # VERTICES alone reads a sample's gradient, so it is built for each field layout;
        # INSIDE gathers phi from either
        self.kernels = {stage: Kernel("mc_compact", {stage: 1, **plan}) for stage in self.PASSES
                        if stage != "VERTICES"}
        self.vertices = {c: Kernel("mc_compact", {"VERTICES": 1, **layout_defines(c), **plan})
                         for c in FIELD_COMPONENTS}
        self.cells = -1
        self.capacity = 0
        self.buffers: dict[str, moderngl.Buffer] = {}
        self.draw_program: Draw | None = None

    def _allocate(self, grid: SampleGrid, capacity: int | None = None) -> None:
        self._release_buffers()
        ctx = context()
        cells = grid.cells
        # a surface crosses far fewer cells than the grid has; capture grows this when not
        self.capacity = capacity or min(MAX_TRIANGLES * cells, max(1 << 16, cells // 4))
        self.cells = cells
        s = grid.samples
        if s > MAX_SAMPLES:
            raise ValueError(f"the compact form packs node coordinates in 10 bits: S = {s} "
                             f"exceeds {MAX_SAMPLES}")
        rows = s * s  # of nodes along x
        self.scan = ExclusiveScan(rows + 1)
        self.plan = Plan(COMPACT_PLAN)
        self.buffers = {"inside": ctx.buffer(reserve=4 * (_inside_words(grid) + 2)),
                        "triangles": ctx.buffer(reserve=4 * (rows + 1)),
                        "row_vertices": ctx.buffer(reserve=4 * (rows + 1)),
                        "edge_words": ctx.buffer(reserve=8 * 3 * rows * -(-s // 32)),
                        "entries": ctx.buffer(reserve=8 * self.capacity),
                        "indices": ctx.buffer(reserve=4 * 3 * self.capacity),
                        "edge_entries": ctx.buffer(reserve=4 * 3 * self.capacity),
                        "vertices": ctx.buffer(reserve=3 * self.capacity * VERTEX.itemsize)}
        self.draw_program = Draw(
            "mc_compact", content=[(self.buffers["vertices"], self.VERTEX_FORMAT,
                                    "in_position", "in_normal")],
            index_buffer=self.buffers["indices"])

    def generate(self, field: GpuArray, grid: SampleGrid, iso: float) -> None:
        """Extract the triangles into the vertex and index buffers, on the GPU alone (no draw,
        no read-back): the work a CPU marching cubes that returns an indexed mesh does."""
        for _ in self.passes(field, grid, iso):
            pass

    def passes(self, field: GpuArray, grid: SampleGrid, iso: float) -> Iterator[str]:
        """Run the passes of :meth:`generate` in order, yielding each one's name after its
        dispatch (a profiler finishes the context there)."""
        _check_field(field, grid)
        iso = check_iso(iso)
        if self.cells != grid.cells:
            self._allocate(grid)
        arrays = {"u_field": field, "case_table": case_buffer(), "plan": self.plan.buffer,
                  **self.buffers}
        rows = grid.samples ** 2
        uniforms = {**self._grid_uniforms(grid, iso), "u_rows": rows,
                    "u_capacity": self.capacity}
        k = self.kernels
        k["INSIDE"].run(_inside_words(grid) // 2, arrays, **uniforms)
        yield "inside"
        k["COUNT"].run(rows, arrays, **uniforms)
        yield "count"
        self.scan.run(self.buffers["triangles"], rows + 1)
        self.scan.run(self.buffers["row_vertices"], rows + 1)
        yield "scan"
        k["LIST"].run(rows, arrays, **uniforms)
        yield "list"
        self.vertices[field.components].run_indirect(self.plan, "place", arrays, **uniforms)
        yield "vertices"
        k["GENERATE"].run_indirect(self.plan, "generate", arrays, **uniforms)
        yield "generate"

    def draw(self, field: GpuArray, grid: SampleGrid, iso: float, frame: Frame,
             view: View) -> None:
        self.generate(field, grid, iso)
        assert self.draw_program is not None
        with frame.bound():
            self.draw_program.draw_indirect(self.plan, "draw", moderngl.TRIANGLES, {},
                                            **self._view_uniforms(view))

    @property
    def active_cells(self) -> int:
        """Cells with triangles in the last run (a read-back)."""
        return int(self.plan.read()["cells"])

    def capture(self, field: GpuArray, grid: SampleGrid, iso: float) -> Mesh:
        self.generate(field, grid, iso)
        plan = self.plan.read()
        triangles, vertices = int(plan["triangles"]), int(plan["vertices"])
        if triangles > self.capacity or vertices > 3 * self.capacity:
            self._allocate(grid, capacity=max(triangles, -(-vertices // 3)))
            self.generate(field, grid, iso)
        parts = []
        if triangles:
            soup = np.frombuffer(self.buffers["vertices"].read(size=vertices * VERTEX.itemsize),
                                 VERTEX)
            index = np.frombuffer(self.buffers["indices"].read(size=3 * triangles * 4),
                                  np.uint32)
            parts.append(soup[index])
        return self._weld(parts, grid)

    def _release_buffers(self) -> None:
        if self.draw_program is not None:
            self.draw_program.release()
            self.draw_program = None
        for buf in self.buffers.values():
            buf.release()
        if self.buffers:
            self.scan.release()
            self.plan.release()
        self.buffers = {}
        self.cells = -1

    def release(self) -> None:
        self._release_buffers()


def draw_surface(mesher: Mesher, field: GpuArray, grid: SampleGrid, iso: float,
                 frame: Frame) -> None:
    """The iso surface of any field drawn as the report times marching cubes: into the
    cleared frame, seen by the scenes' default camera framing the grid."""
    view = View.of_box(grid.origin, grid.upper, frame.aspect, origin=grid.origin)
    with frame.bound():
        frame.clear()
        mesher.draw(field, grid, check_iso(iso), frame, view)


def gpu_marching_cubes(field: np.ndarray, grid: SampleGrid, iso: float,
                       form: type[Mesher] = GeometryMarchingCubes,
                       closed: bool = False) -> Mesh:
    """Capture one form's mesh of a NumPy (S^3, 4) field (for tests, export, benchmarks)."""
    mesher = form(closed=closed)
    array = upload_field(field, grid)
    try:
        return mesher.capture(array, grid, iso)
    finally:
        array.release()
        mesher.release()


def upload_field(field: np.ndarray, grid: SampleGrid) -> GpuArray:
    """A (S^3, 4) (phi, grad phi) field, or phi alone ((S^3,) or (S^3, 1)), on the GPU."""
    field = _field_array(field, grid)
    array = GpuArray(grid.n, field.shape[1])
    array.upload(field)
    return array


def _field_array(field: np.ndarray, grid: SampleGrid) -> np.ndarray:
    field = np.asarray(field)
    if field.shape == (grid.n,):
        field = field[:, None]
    if field.shape not in {(grid.n, c) for c in FIELD_COMPONENTS}:
        raise InputError(f"field must have shape ({grid.n}, 4), or ({grid.n},) for phi alone, "
                         f"for S = {grid.samples}, got {field.shape}")
    return field


# --------------------------------------------------------------------------- reference


def cube_indices(values: np.ndarray) -> np.ndarray:
    """(S-1, S-1, S-1) cube index of every cell of an (S, S, S) volume indexed [i, j, k]."""
    s = values.shape[0]
    inside = values > 0  # values already shifted by iso
    cube = np.zeros((s - 1,) * 3, dtype=np.int64)
    for c, (dx, dy, dz) in enumerate(CORNERS):
        cube |= inside[dx:s - 1 + dx, dy:s - 1 + dy, dz:s - 1 + dz].astype(np.int64) << c
    return cube


def marching_cubes_reference(field: np.ndarray, grid: SampleGrid, iso: float,
                             closed: bool = False) -> Mesh:
    """Float64 marching cubes of a (S^3, 4) (phi, grad phi) field with the same table; of phi
    alone, with the gradient by central differences (:func:`from_volume`'s) as the forms
    compute it then."""
    iso = check_iso(iso)
    s = grid.samples
    field = np.asarray(_field_array(field, grid), dtype=np.float64)
    if field.shape[1] == 1:
        field = from_volume(as_volume(field[:, 0], s), grid.spacing)
    if closed:
        field = close_at_walls(field, grid, iso)
    cube = cube_indices(as_volume(field[:, 0], s) - iso).reshape(-1, order="F")
    rows = triangle_table()[cube][:, :SLOTS]
    cell, slot = np.nonzero(rows >= 0)
    if len(cell) == 0:
        return _empty_mesh()
    local = rows[cell, slot]
    axis, origin = edge_axis_origin()
    c = s - 1
    coords = node_coords(cell, c)
    node = coords + origin[local]
    node_id = node[:, 0] + s * (node[:, 1] + s * node[:, 2])
    edge = 3 * node_id + axis[local]
    unique, inverse = np.unique(edge, return_inverse=True)
    n0, ax = unique // 3, unique % 3
    unit = np.eye(3, dtype=np.int64)[ax]
    coords0 = node_coords(n0, s)
    n1 = n0 + np.array([1, s, s * s])[ax]
    a, b = field[n0], field[n1]
    t = (iso - a[:, 0]) / (b[:, 0] - a[:, 0])
    position = (coords0 + t[:, None] * unit) * np.asarray(grid.spacing) + np.asarray(grid.origin)
    g = a[:, 1:] + t[:, None] * (b[:, 1:] - a[:, 1:])
    length = np.linalg.norm(g, axis=1, keepdims=True)
    normal = np.where(length > 0, -g / np.where(length > 0, length, 1.0), 0.0)
    return Mesh(position, normal, inverse.reshape(-1, 3).astype(np.int64), unique)
