"""Stage 7: the scalar field (report section 2.3).

S samples per axis, node-centred over the domain: sample (i, j, k) sits at
``domain.min + extent * (i, j, k) / (S - 1)`` and has linear index ``i + S * (j + S * k)``.
One vertex-shader invocation per sample (S^3 in all) does the scene's neighbourhood query over
the sorted particles and accumulates the colour field and its gradient in one pass:

    phi(x)      = sum_j (m / rho_j) W_poly6(|x - x_j|, h)
    grad phi(x) = sum_j (m / rho_j) grad W_poly6(x - x_j, h)

The output is a (S^3, 4) array (phi, grad phi) on the GPU; :func:`field_reference` is the float64
NumPy version over the same query.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import moderngl
import numpy as np

from fluidbench import kernels
from fluidbench.errors import InputError
from fluidbench.gl import (
    Draw,
    GpuArray,
    Kernel,
    Pass,
    PingPong,
    Plan,
    Scatter,
    Struct,
    context,
    dispatch,
)
from fluidbench.gl import Field as Word
from fluidbench.grid import GridSpec, cell_start, query_pairs
from fluidbench.limits import FLOAT32_SAFE, MAX_SAMPLES
from fluidbench.stages import State

if TYPE_CHECKING:
    from fluidbench.scene import Domain, Scene


@dataclass(frozen=True)
class SampleGrid:
    """S^3 node-centred samples: sample (i, j, k) at ``origin + spacing * (i, j, k)``.

    On the GPU sample positions are relative to ``origin`` (as particle positions are relative to
    domain.min), so ``origin`` only enters when a mesh is mapped to world coordinates.
    """

    samples: int
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]

    def __post_init__(self) -> None:
        check_samples(self.samples)

    @classmethod
    def of_domain(cls, domain: Domain, samples: int) -> SampleGrid:
        return cls.from_bounds(domain.min, domain.max, samples)

    @classmethod
    def from_bounds(cls, lo: Sequence[float], hi: Sequence[float], samples: int) -> SampleGrid:
        """Sample (0, 0, 0) at ``lo`` and (S-1, S-1, S-1) at ``hi``."""
        check_samples(samples)
        lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        if lo_.shape != (3,) or hi_.shape != (3,) or not np.all(np.isfinite(lo_ + hi_)):
            raise InputError(f"bounds must be two finite 3-vectors, got {list(lo)}, {list(hi)}")
        if np.any(hi_ <= lo_):
            raise InputError(f"bounds: the upper corner {hi_.tolist()} must exceed the lower "
                             f"corner {lo_.tolist()} on every axis")
        if np.max(np.abs(np.concatenate([lo_, hi_]))) > FLOAT32_SAFE:
            raise InputError(f"bounds {lo_.tolist()}, {hi_.tolist()} are out of range: each "
                             f"coordinate within +-{FLOAT32_SAFE:g} (float32 vertices)")
        spacing = (hi_ - lo_) / (samples - 1)
        if np.any(spacing < 1.0 / FLOAT32_SAFE):
            # vertices are made relative to lo in float32, lo added back in float64
            raise InputError(f"bounds {lo_.tolist()}, {hi_.tolist()}: the sample spacing "
                             f"{spacing.tolist()} is out of range: at least "
                             f"{1.0 / FLOAT32_SAFE:g} (float32)")
        return cls(samples, tuple(lo_.tolist()), tuple(spacing.tolist()))

    @property
    def n(self) -> int:
        """Number of samples, S^3."""
        return self.samples**3

    @property
    def cells(self) -> int:
        """Number of marching-cubes cells, (S-1)^3."""
        return (self.samples - 1) ** 3

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.origin) + np.asarray(self.spacing) * (self.samples - 1)

    def local_points(self) -> np.ndarray:
        """(S^3, 3) sample positions relative to ``origin``, in linear-index order."""
        return node_coords(np.arange(self.n), self.samples) * np.asarray(self.spacing)


def node_coords(index: np.ndarray, side: int) -> np.ndarray:
    """(..., 3) coordinates (i, j, k) of linear indices ``i + side (j + side k)``: of samples
    with side S, of marching-cubes cells with side S - 1."""
    index = np.asarray(index)
    return np.stack([index % side, (index // side) % side, index // (side * side)], axis=-1)


def check_samples(samples: int) -> None:
    if (isinstance(samples, bool) or not isinstance(samples, int | np.integer)
            or not 2 <= samples <= MAX_SAMPLES):
        raise InputError(f"S (samples per axis) = {samples!r} is out of range: must be an "
                         f"integer in 2..{MAX_SAMPLES}")


def as_volume(field: np.ndarray, samples: int) -> np.ndarray:
    """(S^3, ...) in linear-index order -> (S, S, S, ...) indexed [i, j, k] = (x, y, z)."""
    field = np.asarray(field)
    return field.reshape((samples, samples, samples) + field.shape[1:], order="F")


def from_volume(values: np.ndarray, spacing: Sequence[float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """An (S, S, S) array indexed [i, j, k] as the (S^3, 4) (phi, grad phi) the stages take,
    the gradient by central differences (one-sided at the border) with the given spacing."""
    values = np.asarray(values, dtype=np.float64)
    grad = np.gradient(values, *spacing, edge_order=1)
    out = np.empty(values.shape + (4,))
    out[..., 0] = values
    for axis in range(3):
        out[..., axis + 1] = grad[axis]
    return out.reshape(-1, 4, order="F")


# --------------------------------------------------------------------------- GPU stage


#: Values a sample holds in each field layout: (phi, grad phi), or phi alone.
FIELD_COMPONENTS = (4, 1)


def layout_defines(components: int) -> dict[str, object]:
    """The shader defines of a field layout: ``PHI_ONLY`` for phi alone ([surface] normals =
    "differences"; field.glsl writes it, mc_inc.glsl reads it)."""
    return {"PHI_ONLY": 1} if components == 1 else {}


def field_components(scene: Scene) -> int:
    """The layout of the scene's field: phi alone with ``[surface] normals = "differences"``,
    else (phi, grad phi)."""
    surface = scene.surface
    return 1 if surface is not None and surface.normals == "differences" else 4


class Field:
    """S^3 invocations through transform feedback; writes (phi, grad phi) per sample into
    ``state.field``, or phi alone with the ``PHI_ONLY`` layout.

    With ``[surface] bounds = "fluid"`` the samples beyond h of the particles' box
    (``state.bounds``, :class:`~fluidbench.stages.step_control.FluidBounds`) skip the query:
    their field is exactly 0 either way, so the result is the full field."""

    kernel = False  # the vertex-shader pass; FieldCompute is its compute twin

    def __init__(self, scene: Scene, defines: dict[str, object]) -> None:
        surface = scene.surface
        self.fluid_bounds = surface is not None and surface.bounds == "fluid"
        self.components = field_components(scene)
        defines = {**defines, **layout_defines(self.components),
                   "FLUID_BOUNDS": int(self.fluid_bounds)}
        if self.kernel:
            self.program: Kernel | Pass = Kernel("field", {**defines, "SAMPLE_LIST": 0})
        else:
            self.program = Pass("field", defines)

    def run(self, state: State) -> None:
        grid, out = state.grid, state.field
        _check_out(out, grid, self.components)
        arrays = {"u_position": state.position.front, "u_density": state.density,
                  "u_cell_start": state.cell_start, "field": out}
        if self.fluid_bounds:
            arrays["u_bounds"] = state.bounds
        self.program.run(grid.n, arrays, u_samples=grid.samples, u_spacing=grid.spacing)
        if self.kernel:
            out.sync()

    def release(self) -> None:
        """A full field keeps nothing between evaluations."""


def _check_out(out: GpuArray, grid: SampleGrid, components: int) -> None:
    if out.n != grid.n or out.components != components:
        raise ValueError(f"field array must be ({grid.n}, {components}), got "
                         f"({out.n}, {out.components})")


def reuse_tolerance(scene: Scene, eps: float | None) -> float:
    """Field reuse's tolerance: ``eps``, or the scene's ``[surface] reuse``; at least 0."""
    eps = scene.surface.reuse if eps is None else eps
    if not eps >= 0.0:
        raise InputError(f"surface.reuse = {eps!r} is out of range: must be >= 0")
    return float(eps)


class FieldCompute(Field):
    """The same field as a compute kernel over the S^3 samples (the compute backend)."""

    kernel = True


#: Field reuse's plan (field_reuse.glsl): the field's work groups and the samples listed for
#: it; CLEAR's work groups and the cells listed; MARK's work groups; the counters of the cells
#: and samples being listed.
REUSE_PLAN = Struct("PLAN", dispatch("field_groups"), Word("samples"),
                    dispatch("clear_groups"), Word("cells"), dispatch("mark_groups"),
                    Word("cells_filling"), Word("samples_filling"))


class FieldReuse:
    """Field reuse (the report's conclusion, ``[surface] reuse = eps``): only the samples a
    particle that changed by more than ``eps`` (in length: its displacement, or h times its
    relative density change) can reach are recomputed, over GPU-built lists of changed cells
    and their samples with indirect dispatches, so the cost follows the change (see
    field_reuse.glsl).  Unreachable samples stay zero.  eps = 0 gives the full field exactly.
    ``updated`` (a read-back, for after the step) counts the samples the last run recomputed.
    It never evaluates a sample no particle can reach, so it needs no fluid bounds.
    """

    STAGES = ("PARTICLES", "PLAN_MARK", "MARK", "PLAN_FIELD", "CLEAR")

    def __init__(self, scene: Scene, defines: dict[str, object],
                 eps: float | None = None) -> None:
        """``eps``: the scene's ``[surface] reuse``, unless given."""
        self.eps = reuse_tolerance(scene, eps)
        self.spec = GridSpec.of(scene)
        self.components = field_components(scene)
        defines = {**defines, **layout_defines(self.components), **REUSE_PLAN.defines()}
        self.kernels = {stage: Kernel("field_reuse", {**defines, stage: 1})
                        for stage in self.STAGES}
        self.evaluate = Kernel("field", {**defines, "SAMPLE_LIST": 1})
        self.fill = Kernel("fill")
        self.shape: tuple[int, int] | None = None
        self.out: GpuArray | None = None
        self.buffers: dict[str, moderngl.Buffer] = {}

    def _allocate(self, n: int, grid: SampleGrid, out: GpuArray) -> None:
        self.release()
        ctx = context()
        keys = self.spec.n_keys
        self.plan = Plan(REUSE_PLAN)
        self.buffers = {"sample_list": ctx.buffer(reserve=4 * grid.n),
                        "reference": ctx.buffer(reserve=16 * n),
                        "cell_marked": ctx.buffer(reserve=4 * keys),
                        "sample_marked": ctx.buffer(reserve=4 * grid.n),
                        "cell_list": ctx.buffer(reserve=4 * keys)}
        # nothing computed yet: every particle counts as changed, every sample starts at zero
        far = int(np.float32(1e30).view(np.uint32))
        b = self.buffers
        self.fill.run(4 * n, {"data": b["reference"]}, u_value=far)
        for name, count in (("cell_marked", keys), ("sample_marked", grid.n)):
            self.fill.run(count, {"data": b[name]}, u_value=0)
        self.fill.run(REUSE_PLAN.words, {"data": self.plan.buffer}, u_value=0)
        self.fill.run(self.components * grid.n, {"data": out}, u_value=0)
        # samples per axis within one cell (and the 1 % margin) of a cell, either side
        reach = 3.02 * np.asarray(self.spec.cell_size) / np.asarray(grid.spacing)
        self.box = tuple(int(v) for v in np.minimum(np.floor(reach) + 2, grid.samples))
        self.shape = (n, grid.n)

    def run(self, state: State) -> None:
        grid, out, n = state.grid, state.field, state.n
        _check_out(out, grid, self.components)
        if self.shape != (n, grid.n) or out is not self.out:
            self._allocate(n, grid, out)  # (a new field array has no previous field to keep)
            self.out = out
        reads = {"u_position": state.position.front, "u_density": state.density}
        arrays = {**reads, "u_ids": state.ids.front, "plan": self.plan.buffer, **self.buffers}
        uniforms = {"u_samples": grid.samples, "u_spacing": grid.spacing, "u_eps": self.eps,
                    "u_box": self.box}
        k = self.kernels
        k["PARTICLES"].run(n, arrays, **uniforms)
        k["PLAN_MARK"].run(1, arrays, **uniforms)
        k["MARK"].run_indirect(self.plan, "mark_groups", arrays, **uniforms)
        k["PLAN_FIELD"].run(1, arrays)
        self.evaluate.run_indirect(self.plan, "field_groups", {
            **reads, "u_cell_start": state.cell_start, "field": out,
            "sample_list": self.buffers["sample_list"], "plan": self.plan.buffer}, **uniforms)
        k["CLEAR"].run_indirect(self.plan, "clear_groups", arrays)
        out.sync()

    @property
    def updated(self) -> int:
        return int(self.plan.read()["samples"]) if self.buffers else 0

    def release(self) -> None:
        for buf in self.buffers.values():
            buf.release()
        if self.buffers:
            self.plan.release()
        self.buffers = {}
        self.shape = None


class FieldReuseVertex:
    """Field reuse in vertex passes and the rasteriser, as WebGL2 can run it (no atomics,
    storage buffers or indirect dispatch): the change measure and the reach of
    :class:`FieldReuse`, so the same samples are recomputed and the rest keep their value.

    The references (each particle's position and density when it last counted as changed)
    are kept in slot order: the stage registers them in ``state.carried``, and the reorder
    gathers them with the particles every sort (one more array gathered a step).  Per
    evaluation: a pass renews the reference of every particle that changed (the one place a
    change is judged); a scatter of two points per renewed reference marks the cells the
    particle is in and was in (:class:`~fluidbench.gl.Scatter`); a pass over the cells ORs
    each one's 27 neighbours' marks; the field pass (``REUSE``) visits
    every sample, and one no changed particle can reach copies its previous value after
    reading at most eight cells, where the full field queries the particles.  So its cost
    falls with the change but never below a pass over the S^3 samples.  The first evaluation
    computes every sample.  ``updated`` (a read-back, for after the step) counts the samples
    the last run recomputed, from its marks on the host.
    """

    def __init__(self, scene: Scene, defines: dict[str, object],
                 eps: float | None = None) -> None:
        """``eps``: the scene's ``[surface] reuse``, unless given."""
        self.eps = reuse_tolerance(scene, eps)
        self.spec = GridSpec.of(scene)
        self.components = field_components(scene)
        defines = {**defines, **layout_defines(self.components)}
        self.mark = Draw("reuse_scatter", defines)
        self.near = Pass("reuse_near", defines)
        self.update = Pass("reuse_reference", defines)
        self.evaluate = Pass("field", {**defines, "REUSE": 1, "FLUID_BOUNDS": 0})
        self.shape: tuple[int, int] | None = None
        self.first = True
        self.recomputed_all = False
        self.grid: SampleGrid | None = None
        self.out: GpuArray | None = None

    def _allocate(self, state: State) -> None:
        self.release()
        cells = int(np.prod(self.spec.cells))
        self.cells = Scatter(cells)
        self.arrays = {"marks": GpuArray(cells, 4, "u4"), "near": GpuArray(cells, 1, "u4")}
        self.reference = PingPong.like(state.n, 4)
        self.carried = state.carried
        self.carried.append(self.reference)
        self.shape, self.grid, self.first = (state.n, state.grid.n), state.grid, True
        self.out = state.field

    def run(self, state: State) -> None:
        grid, out, n = state.grid, state.field, state.n
        _check_out(out, grid, self.components)
        if (self.shape != (n, grid.n) or out is not self.out
                or not any(a is self.reference for a in state.carried)):
            self._allocate(state)  # (a new field array has no previous field to keep)
        arrays, reference = self.arrays, self.reference
        self.update.run(n, {"u_position": state.position.front, "u_density": state.density,
                            "u_reference": reference.front, "reference": reference.back},
                        u_eps=self.eps, u_all=self.first)
        if not self.first:  # the particles whose reference the pass renewed mark their cells
            self.cells.clear()
            self.cells.draw(self.mark, 2 * n, {"u_reference": reference.front,
                                               "u_updated": reference.back})
            self.cells.read(arrays["marks"])
            self.near.run(arrays["near"].n, {"u_marks": arrays["marks"],
                                             "near": arrays["near"]})
        reference.swap()
        self.evaluate.run(grid.n, {"u_position": state.position.front,
                                   "u_density": state.density,
                                   "u_cell_start": state.cell_start, "u_near": arrays["near"],
                                   "u_previous": out, "field": out},
                          u_samples=grid.samples, u_spacing=grid.spacing, u_all=self.first)
        self.recomputed_all, self.first = self.first, False

    def marked(self) -> np.ndarray:
        """(C^3,) bool by linear cell index: the cells the last run marked (a read-back;
        every cell after a first evaluation, which computes every sample)."""
        if self.recomputed_all:
            return np.ones(self.arrays["marks"].n, dtype=bool)
        return self.arrays["marks"].read()[:, 0] != 0

    @property
    def updated(self) -> int:
        if self.shape is None or self.grid is None:
            return 0
        if self.recomputed_all:
            return self.grid.n
        return int(reuse_reach(self.spec, self.grid, self.marked()).sum())

    def release(self) -> None:
        if self.shape is not None:
            self.carried[:] = [a for a in self.carried if a is not self.reference]
            self.cells.release()
            for array in self.arrays.values():
                array.release()
            self.reference.release()
        self.shape = None


def gpu_field(scene: Scene, positions: np.ndarray, density: np.ndarray,
              samples: int) -> np.ndarray:
    """Run the field stage alone on NumPy inputs (domain-local positions in any order, their
    densities); returns (S^3, 4) float32.  For tests and benchmarks."""
    positions = np.asarray(positions, dtype=np.float64)
    spec = GridSpec.of(scene)
    keys = spec.keys_of(positions)
    order = np.argsort(keys, kind="stable")
    grid = SampleGrid.of_domain(scene.domain, samples)
    n = len(positions)
    pos4 = np.zeros((n, 4))
    pos4[:, :3] = positions[order]
    rho = np.zeros((n, 2))
    rho[:, 0] = np.asarray(density, dtype=np.float64)[order]
    state = State(n=n, pairs=None, position=PingPong.like(n, 4), density=GpuArray(n, 2),
                  cell_start=GpuArray(spec.n_keys + 1, 1, "i4"), field=GpuArray(grid.n, 4),
                  grid=grid)
    try:
        state.position.front.upload(pos4)
        state.density.upload(rho)
        state.cell_start.upload(cell_start(keys[order], spec.n_keys).astype(np.int32))
        Field(scene.without_surface(), kernels.shader_defines(scene)).run(state)
        return state.field.read()
    finally:
        for array in (state.position, state.density, state.cell_start, state.field):
            array.release()


# --------------------------------------------------------------------------- reference


def field_reference(scene: Scene, positions: np.ndarray, density: np.ndarray,
                    samples: int) -> np.ndarray:
    """Float64 (S^3, 4) (phi, grad phi) at domain-local positions, over the scene's query."""
    positions = np.asarray(positions, dtype=np.float64)
    density = np.asarray(density, dtype=np.float64)
    grid = SampleGrid.of_domain(scene.domain, samples)
    points = grid.local_points()
    h = scene.sph.smoothing_length
    i, j = query_pairs(GridSpec.of(scene), points, positions)
    d = points[i] - positions[j]
    keep = np.einsum("ij,ij->i", d, d) < h * h
    i, j, d = i[keep], j[keep], d[keep]
    volume = scene.particle_mass / density[j]
    out = np.zeros((grid.n, 4))
    out[:, 0] = np.bincount(i, weights=volume * kernels.poly6(np.linalg.norm(d, axis=1), h),
                            minlength=grid.n)
    grad = volume[:, None] * kernels.poly6_gradient(d, h)
    for axis in range(3):
        out[:, axis + 1] = np.bincount(i, weights=grad[:, axis], minlength=grid.n)
    return out


#: A marked cell's reach, in cells either side of it beyond its own: one, and 1 % for
#: rounding (field_reuse.glsl and field.glsl's REUSE).
REACH_MARGIN = 1.01


def reuse_reach(spec: GridSpec, grid: SampleGrid, marked: np.ndarray) -> np.ndarray:
    """(S^3,) bool: the samples field reuse recomputes when the cells ``marked`` ((C^3,) bool
    by linear index c.x + C.x (c.y + C.y c.z)) hold a change: those within one cell (and
    REACH_MARGIN) of a marked cell, c - REACH_MARGIN <= x / cell_size <= c + 1 + REACH_MARGIN
    on every axis.  Counted by a summed-volume table of the marks."""
    cells = np.asarray(spec.cells)
    volume = np.asarray(marked, dtype=np.int64).reshape(tuple(cells[::-1]))  # [z, y, x]
    table = np.zeros(tuple(cells[::-1] + 1), dtype=np.int64)
    table[1:, 1:, 1:] = volume.cumsum(0).cumsum(1).cumsum(2)
    u = grid.local_points() / np.asarray(spec.cell_size)
    p = np.clip(np.ceil(u - (1.0 + REACH_MARGIN)), 0, cells - 1).astype(np.int64)
    q = np.clip(np.floor(u + REACH_MARGIN), 0, cells - 1).astype(np.int64) + 1
    (x0, y0, z0), (x1, y1, z1) = p.T, q.T
    inside = (table[z1, y1, x1] - table[z0, y1, x1] - table[z1, y0, x1] - table[z1, y1, x0]
              + table[z0, y0, x1] + table[z0, y1, x0] + table[z1, y0, x0] - table[z0, y0, x0])
    return (inside > 0) & np.all(q > p, axis=1)


def reuse_changed(scene: Scene, positions: np.ndarray, density: np.ndarray,
                  reference: np.ndarray, eps: float) -> np.ndarray:
    """(N,) bool: the particles field reuse counts as changed since their ``reference``
    ((N, 4): x and rho when each last changed): displacement or h times the relative density
    change above ``eps`` (reuse_inc.glsl)."""
    sph = scene.sph
    moved = np.linalg.norm(np.asarray(positions, dtype=np.float64) - reference[:, :3], axis=1)
    swelled = sph.smoothing_length * np.abs(np.asarray(density) - reference[:, 3]) \
        / sph.rest_density
    return np.maximum(moved, swelled) > eps


def field_reuse_reference(scene: Scene, samples: int, previous: np.ndarray,
                          positions: np.ndarray, density: np.ndarray,
                          reference: np.ndarray | None, eps: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One evaluation of field reuse in float64, over particles by id: the field, the new
    references, the cells marked ((C^3,) bool) and the samples recomputed ((S^3,) bool).
    ``reference`` None is the first evaluation: every sample is computed and every particle's
    state becomes its reference.  The recomputed samples take the full field of the present
    state (:func:`field_reference`), the others their ``previous`` value."""
    positions = np.asarray(positions, dtype=np.float64)
    density = np.asarray(density, dtype=np.float64)
    spec = GridSpec.of(scene)
    grid = SampleGrid.of_domain(scene.domain, samples)
    now = np.column_stack([positions, density])
    full = field_reference(scene, positions, density, samples)
    if reference is None:
        return full, now, np.ones(int(np.prod(spec.cells)), dtype=bool), \
            np.ones(grid.n, dtype=bool)
    reference = np.asarray(reference, dtype=np.float64)
    changed = reuse_changed(scene, positions, density, reference, eps)
    cells = np.asarray(spec.cells)
    marked = np.zeros(int(np.prod(cells)), dtype=bool)
    for where in (positions[changed], reference[changed, :3]):
        c = spec.cell_of(where)
        marked[c[:, 0] + cells[0] * (c[:, 1] + cells[1] * c[:, 2])] = True
    reached = reuse_reach(spec, grid, marked)
    field = np.where(reached[:, None], full, np.asarray(previous, dtype=np.float64))
    return field, np.where(changed[:, None], now, reference), marked, reached
