"""The surface half of a frame, owned by a :class:`~fluidbench.pipeline.Simulation` whose scene
has a ``[surface]`` table: field -> mesh -> render on the simulation's GPU buffers.

It runs right after the density stage, where the particles, their grid index and their densities
all describe the same state (the force stage moves the particles but not their index).
Timed stages: ``field`` (the S^3 samples), ``mesh`` (clearing the frame and the marching-cubes
passes, which rasterise the surface themselves), ``render`` (the particles as points, when the
camera asks for them).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fluidbench import registry
from fluidbench.errors import SceneError
from fluidbench.gl import GpuArray, StageTimer
from fluidbench.ply import write_ply
from fluidbench.scene import Scene
from fluidbench.stages import State
from fluidbench.stages.field import (
    SampleGrid,
    as_volume,
    field_components,
    from_volume,
)
from fluidbench.stages.mesh import Mesh, check_iso, gpu_marching_cubes
from fluidbench.stages.render import Renderer
from fluidbench.stages.step_control import FluidBounds


class Surface:
    """The field and mesh stages of a scene with a ``[surface]`` table, on the simulation's
    state: ``run`` inside every E-th step (``every``; 0 runs it only when asked,
    ``Simulation.prepare``).  It adds the field and its sample grid to the state.

    It builds what its caller needs: the field alone (``mesh=False``: ``fluidbench field``),
    or the marching-cubes form too; the mesh is drawn each time only with a ``renderer`` (the
    simulation's, whose frame it clears first), and otherwise made only when captured."""

    def __init__(self, scene: Scene, defines: dict[str, object], state: State,
                 bounds: FluidBounds | None = None, renderer: Renderer | None = None,
                 mesh: bool = True) -> None:
        """``bounds``: the stage that fills ``state.bounds`` first, for a field that skips the
        samples beyond h of the fluid's box (``[surface] bounds = "fluid"``)."""
        surface = scene.surface
        if surface is None:
            raise SceneError(f"{scene.source}: the scene has no [surface] table")
        if renderer is not None and not mesh:
            raise ValueError("a surface drawn into a frame needs its mesh stage")
        self.every = surface.every
        self.field_stage = registry.field_stage(scene, defines)
        self.mesher = registry.mesh_stage(scene, defines) if mesh else None
        self.renderer = renderer
        self.bounds = bounds
        self._iso = surface.iso
        state.grid = SampleGrid.of_domain(scene.domain, surface.samples)
        # (phi, grad phi), or phi alone with normals = "differences"
        state.field = GpuArray(state.grid.n, field_components(scene),
                               storage=scene.gpu.storage)

    @property
    def iso(self) -> float:
        return self.mesher.iso if self.mesher is not None else self._iso

    @iso.setter
    def iso(self, value: float) -> None:
        self._iso = check_iso(value)
        if self.mesher is not None:
            self.mesher.iso = self._iso

    def due(self, step: int) -> bool:
        return self.every > 0 and step % self.every == 0

    def run(self, state: State, timer: StageTimer) -> None:
        with timer.stage("field"):
            self.run_field(state)
        if self.renderer is None:  # nothing to draw into: the mesh waits for capture
            return
        with timer.stage("mesh"):
            self.run_mesh(state)
        with timer.stage("render"):
            self.renderer.run(state)
        state.frame.present()

    def run_field(self, state: State) -> None:
        """The field of the state's particles (their box first, where the field needs it)."""
        if self.bounds is not None:
            self.bounds.run(state)
        self.field_stage.run(state)

    def run_mesh(self, state: State) -> None:
        """The frame cleared and the iso surface drawn into it."""
        self.renderer.clear()
        self.mesher.run(state)

    # ------------------------------------------------------------------ read-back

    @staticmethod
    def values(state: State) -> np.ndarray:
        """phi as float32 (S, S, S), indexed [i, j, k] = (x, y, z)."""
        field = state.field.read()
        phi = field if field.ndim == 1 else field[:, 0]
        return as_volume(phi, state.grid.samples).astype(np.float32)

    def capture(self, state: State) -> Mesh:
        if self.mesher is None:
            raise ValueError("this surface was built without its mesh stage (mesh=False)")
        return self.mesher.capture(state.field, state.grid, self.iso)

    def release(self) -> None:
        """The field and mesh stages (the renderer is its simulation's)."""
        self.field_stage.release()
        if self.mesher is not None:
            self.mesher.release()


# --------------------------------------------------------------------------- standalone use


def surface_scene(scene: Scene, samples: int | None = None, method: str | None = None) -> Scene:
    """The scene with ``[surface]`` samples/method overridden; a scene without the table needs
    ``samples`` (the table is then created with its defaults)."""
    values: dict[str, object] = {}
    if samples is not None:
        values["surface.samples"] = samples
    if method is not None:
        values["surface.method"] = method
    if scene.surface is None and samples is None:
        raise SceneError(f"{scene.source}: the scene has no [surface] table; add one "
                         "(samples = S, iso, method) or pass --samples S")
    return scene.with_values(values) if values else scene


class EmptySurfaceWarning(UserWarning):
    """The iso value does not cross the field: the mesh is empty."""


def warn_if_empty(mesh: Mesh, values: np.ndarray, iso: float) -> None:
    """Say why a mesh came out empty: the iso value outside the field's range, or a constant
    field (an empty PLY is written either way)."""
    if mesh.n_triangles:
        return
    lo, hi = float(np.min(values)), float(np.max(values))
    why = (f"the field is constant ({lo:.4g})" if lo == hi else
           f"iso {iso:.4g} lies outside the field's range [{lo:.4g}, {hi:.4g}]"
           if not lo <= iso <= hi else f"iso {iso:.4g} crosses no cell's edge")
    warnings.warn(f"the iso surface is empty: {why}", EmptySurfaceWarning, stacklevel=2)


def mesh_of_volume(values: np.ndarray, iso: float, method: str,
                   bounds: tuple[Sequence[float], Sequence[float]] = ((0, 0, 0), (1, 1, 1)),
                   closed: bool = False) -> Mesh:
    """Marching cubes (a GPU form) of an (S, S, S) array indexed [i, j, k]; sample (0, 0, 0)
    at ``bounds[0]``, (S-1, S-1, S-1) at ``bounds[1]``; normals from central differences.
    ``closed``: the border samples read as outside, so a surface that reaches the border
    (fluid resting on a wall) is closed just inside it, as a scene's surface is.

    The field and the iso value are divided by their largest magnitude, and the differences
    taken in units of the finest sample spacing, before anything reaches float32: marching
    cubes and unit normals are the same for any positive scale, and a field of 1e300 (or of
    1e-300) would otherwise overflow (or underflow) there."""
    iso = check_iso(iso)
    grid = SampleGrid.from_bounds(bounds[0], bounds[1], int(values.shape[0]))
    values = np.asarray(values, dtype=np.float64)
    scale = max(float(np.max(np.abs(values))), abs(iso))
    if scale > 0.0:
        values, iso = values / scale, iso / scale
    spacing = np.asarray(grid.spacing)
    return gpu_marching_cubes(from_volume(values, spacing / spacing.min()), grid, iso,
                              registry.MESH_METHODS[method].on("vertex"), closed)


def write_mesh(mesh: Mesh, path: str | Path, comment: str = "") -> None:
    """The mesh as PLY, written whole or not at all."""
    write_ply(path, mesh.vertices, mesh.normals, mesh.faces, comment)
