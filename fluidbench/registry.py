"""The names a user writes, in a scene file, on the command line or in an experiment, and what
each one chooses, in one table: scene validation, the CLI's choices, the pipeline and the
benchmark harness all read it, so every name exists in exactly one place.

A new variant of a stage is a shader (or a define of one), an implementation of the stage's
shape (:class:`fluidbench.stages.Stage`) and one line here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fluidbench.errors import InputError
from fluidbench.stages.density import Density, DensityCompute
from fluidbench.stages.field import Field, FieldCompute, FieldReuse, FieldReuseVertex
from fluidbench.stages.force import ForceIntegrate, ForceIntegrateCompute
from fluidbench.stages.index import CellStart, CellStartCompute, CellStartOfSort
from fluidbench.stages.mesh import (
    ClassicMarchingCubes,
    CompactMarchingCubes,
    GeometryMarchingCubes,
    Mesher,
)
from fluidbench.stages.sort import (
    BitonicSort,
    BitonicSortCompute,
    CellKeys,
    CellKeysCompute,
    CountingSort,
    IncrementalSort,
    IncrementalSortVertex,
    Reorder,
    ReorderCompute,
)
from fluidbench.stages.step_control import FluidBounds, FluidBoundsCompute

if TYPE_CHECKING:
    from fluidbench.scene import Scene
    from fluidbench.stages import Stage


@dataclass(frozen=True)
class Choice:
    """A name a user writes, what it means, and its implementation on each backend (the
    vertex-shader passes of the report, or their compute-shader twins); ``webgl2``: it runs
    in a browser, whose WebGL2 has vertex passes and transform feedback alone."""

    name: str
    help: str
    vertex: type | None = None
    compute: type | None = None
    webgl2: bool = False

    def on(self, backend: str) -> type:
        impl = self.vertex if backend == "vertex" else self.compute
        if impl is None:
            raise ValueError(f"{self.name} has no {backend} implementation")
        return impl


def _table(*choices: Choice) -> dict[str, Choice]:
    return {c.name: c for c in choices}


def names(table: Mapping[str, Choice]) -> tuple[str, ...]:
    return tuple(table)


SORTS = _table(
    Choice("bitonic", "the report's bitonic network, every step in full", BitonicSort,
           BitonicSortCompute, webgl2=True),
    Choice("counting", "atomic counts per cell, a scan, a scatter: current GPU codes' binning",
           CountingSort, CountingSort),
    Choice("incremental", "the report's proposal: sort only the keys that changed, then merge",
           IncrementalSortVertex, IncrementalSort, webgl2=True),
)
QUERIES = _table(
    Choice("corner8", "the report's 8 cells around the nearest cell corner: sees h <= cell / 2",
           webgl2=True),
    Choice("cell27", "the 27 cells around a particle's own: sees h <= cell", webgl2=True),
)
KEYS = _table(
    Choice("linear", "cell keys x + C (y + C z): a row of cells is one span", webgl2=True),
    Choice("morton", "Z-order cell keys", webgl2=True),
)


@dataclass(frozen=True)
class Backend:
    """The implementations of the particle stages for one ``backend`` of the scene."""

    name: str
    help: str
    keys: type[CellKeys]
    reorder: type[Reorder]
    index: type[CellStart]
    density: type[Density] | type[DensityCompute]
    force: type[ForceIntegrate]
    field: type[Field]
    bounds: type[FluidBounds]  # the particles' box, for the walls and bounds = "fluid"
    webgl2: bool = False
    neighbour_list: bool = False  # density hands force a NeighbourList


BACKENDS = {b.name: b for b in (
    Backend("vertex", "the report's vertex-shader passes, their outputs captured by transform "
            "feedback (GLES 3.0, WebGL2)", CellKeys, Reorder, CellStart, Density,
            ForceIntegrate, Field, FluidBounds, webgl2=True),
    Backend("compute", "their compute-shader twins (GLES 3.1), with neighbour lists",
            CellKeysCompute, ReorderCompute, CellStartCompute, DensityCompute,
            ForceIntegrateCompute, FieldCompute, FluidBoundsCompute, neighbour_list=True),
)}
MESH_METHODS = _table(
    Choice("classic", "the report's classify pass, then 15 vertex invocations a cell",
           ClassicMarchingCubes, ClassicMarchingCubes, webgl2=True),
    Choice("geometry", "the report's geometry shader: one invocation a cell emits its triangles",
           GeometryMarchingCubes, GeometryMarchingCubes),
    Choice("compact", "stream compaction in compute shaders, one vertex per crossed edge",
           CompactMarchingCubes, CompactMarchingCubes),
)
#: How the field is evaluated: in full every time, or reusing the last one ([surface] reuse).
FIELD_MODES = _table(
    Choice("full", "every sample, every evaluation", Field, FieldCompute, webgl2=True),
    Choice("reuse", "the report's proposal: only the samples a changed particle reaches are "
           "computed (vertex passes and the rasteriser's scatter; compute kernels over lists "
           "of the changed cells and samples, with indirect dispatch)",
           FieldReuseVertex, FieldReuse, webgl2=True),
)
SURFACE_BOUNDS = _table(
    Choice("domain", "every sample of the domain is evaluated", webgl2=True),
    Choice("fluid", "samples beyond h of the fluid's box skip the query (the same field)",
           webgl2=True),
)
SURFACE_NORMALS = _table(
    Choice("gradient", "the field's SPH gradient, summed with phi", webgl2=True),
    Choice("differences", "phi alone (a quarter of the memory), normals by differences",
           webgl2=True),
)
KERNELS = _table(
    Choice("mueller", "Mueller et al. 2003: poly6 density, spiky pressure gradient (the "
           "report's)", webgl2=True),
    Choice("wendland", "Wendland C2 (Dehnen & Aly 2012) for the density and, as its own "
           "gradient, the pressure force: stable against pairing under pressure", webgl2=True),
)
NORMALIZATIONS = _table(
    Choice("continuum", "each kernel integrates to 1 over its support, as published",
           webgl2=True),
    Choice("lattice", "rescaled so the scene's own lattice sums to rest density and its "
           "pressure gradient's first moment is the identity", webgl2=True),
)
WALL_MODELS = _table(
    Choice("continuum", "a half-space of fluid at rest density beyond each wall, integrated "
           "analytically", webgl2=True),
    Choice("mirror", "the fluid's own mirror images across each wall (two or three at edges "
           "and corners)", webgl2=True),
)
WALL_CONDITIONS = _table(
    Choice("free-slip", "a mirror image moves as its particle, its normal velocity reversed",
           webgl2=True),
    Choice("no-slip", "a mirror image moves against its particle in both viscosities: the "
           "artificial one gives the wall a friction of up to alpha c h / 10 (m^2/s, the term's "
           "equivalent over all pairs), not the fluid's, and it fades as h shrinks", webgl2=True),
    Choice("no-slip-viscous", "a mirror image moves against its particle in the physical "
           "viscosity alone (Adami et al. 2012), the artificial one sees the free-slip image: "
           "the wall's friction is the fluid's viscosity", webgl2=True),
)
WALL_TERMS = _table(
    Choice("touched", "the walls the fluid cannot reach before the next check compiled out",
           webgl2=True),
    Choice("all", "every wall's terms evaluated", webgl2=True),
)
PRECISIONS = _table(
    Choice("highp", "float32 arithmetic in every pass", webgl2=True),
    # the particle passes stay highp: the spiky gradient's coefficient (5.6e6 at h = 0.04)
    # and a pair's pressure force leave fp16's range (65504), and Tait's (rho / rho0)^7 turns
    # fp16's 1e-3 steps of density into 400 Pa steps of pressure (measured on llvmpipe, which
    # lowers mediump to fp16: 1400 Pa in one density pass, inf forces in the first step)
    Choice("mediump", "the scalar field and marching cubes at mediump: fp16 on Mali, Adreno "
                      "and Apple GPUs, and on llvmpipe; sample positions and the particle "
                      "passes stay highp", webgl2=True),
)
STORAGES = _table(
    Choice("f32", "every array the passes read holds float32", webgl2=True),
    Choice("f16", "positions, velocities, densities and the field are read from half-float "
                  "textures (half the bytes a neighbour gather loads); the integrator keeps "
                  "its own state at float32. The vertex backend's", webgl2=True),
)
PROFILES = _table(
    Choice("quick", "tiny sizes: every experiment in about four minutes on a 2-core CPU, "
                    "the browser's included (the tests' profile)"),
    Choice("default", "every experiment in about 35 minutes on a 2-core CPU (llvmpipe), "
                      "the browser's part about five more"),
    Choice("full", "the report's sizes and beyond, for GPUs"),
)


# --------------------------------------------------------------------------- stages by name


def sort_stage(scene: Scene, defines: Mapping[str, object]) -> Stage:
    """The scene's ``[grid] sort`` on ``[grid] backend`` (the scene's unless given)."""
    return SORTS[scene.grid.sort].on(scene.grid.backend)(scene, defines)


def index_stage(scene: Scene, sort: Stage) -> Stage:
    """The index after ``sort``: only a texture copy where the sort wrote it."""
    if getattr(sort, "writes_cell_start", False):
        return CellStartOfSort(scene)
    return BACKENDS[scene.grid.backend].index(scene)


def field_stage(scene: Scene, defines: Mapping[str, object]) -> Stage:
    """``reuse`` when ``[surface] reuse`` > 0, else the full field on ``[surface] backend``
    (the scene's backend unless given: the field reads what either backend's passes wrote)."""
    surface = scene.surface
    mode = "reuse" if surface is not None and surface.reuse > 0.0 else "full"
    backend = surface.backend if surface is not None else scene.backend
    return FIELD_MODES[mode].on(backend)(scene, dict(defines))


def mesh_stage(scene: Scene, defines: Mapping[str, object] | None = None,
               closed: bool | None = None) -> Mesher:
    """The scene's ``[surface] method`` (its surface closes along the domain's walls)."""
    return MESH_METHODS[scene.surface.method].on(scene.backend)(scene, defines, closed)


def mesher(method: str, closed: bool = False) -> Mesher:
    """A marching-cubes form by name, for any field (not a scene's)."""
    if method not in MESH_METHODS:
        raise InputError(f"marching-cubes method {method!r} is not one of "
                         f"{', '.join(MESH_METHODS)}")
    return MESH_METHODS[method].on("vertex")(closed=closed)


def sort_class(name: str, backend: str = "vertex") -> type:
    """A sort's implementation by name (for a sort run on its own, without a scene)."""
    if name not in SORTS:
        raise ValueError(f"unknown sort {name!r}; expected one of {', '.join(SORTS)}")
    return SORTS[name].on(backend)
