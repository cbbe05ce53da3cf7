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
from typing import TYPE_CHECKING

import numpy as np

from fluidbench.errors import InputError, SceneError
from fluidbench.gl import GpuArray, StageTimer
from fluidbench.ply import write_ply
from fluidbench.scene import Scene
from fluidbench.stages.field import MAX_SAMPLES, SampleGrid, as_volume, from_volume, make_field
from fluidbench.stages.mesh import (
    METHODS,
    Mesh,
    check_iso,
    gpu_marching_cubes,
    make_mesher,
)
from fluidbench.stages.render import Renderer
from fluidbench.stages.step_control import FluidBounds

if TYPE_CHECKING:
    from fluidbench.pipeline import ParticleBuffers


class Surface:
    """``every``: run inside every E-th step; 0 runs it only when asked (``Simulation.prepare``)."""

    def __init__(self, scene: Scene, defines: dict[str, object],
                 renderer: Renderer | None = None) -> None:
        surface = scene.surface
        if surface is None:
            raise SceneError(f"{scene.source}: the scene has no [surface] table")
        if surface.method not in METHODS:
            raise SceneError(f"{scene.source}: surface.method = {surface.method!r} is not built "
                             f"yet; available: {', '.join(METHODS)}")
        self.grid = SampleGrid.of_domain(scene.domain, surface.samples)
        self.iso = surface.iso
        self.every = surface.every
        self.field_stage = make_field(scene, defines)
        # bounds = "fluid": the field skips the samples beyond h of the particles' box
        self.bounds = FluidBounds() if self.field_stage.fluid_bounds else None
        # (phi, grad phi), or phi alone with normals = "differences"
        self.field = GpuArray(self.grid.n, self.field_stage.components)
        # the domain's walls bound the fluid: its surface closes along them
        self.mesher = make_mesher(surface.method, closed=True)
        self.renderer = renderer or Renderer(scene)

    def due(self, step: int) -> bool:
        return self.every > 0 and step % self.every == 0

    def run(self, buffers: ParticleBuffers, n: int, timer: StageTimer) -> None:
        with timer.stage("field"):
            box = None
            if self.bounds is not None:
                self.bounds.run(buffers.position.front, n)
                box = self.bounds.box
            self.field_stage.run(buffers.position.front, buffers.density, buffers.cell_start,
                                 self.field, self.grid, ids=buffers.ids.front, bounds=box)
        r = self.renderer
        with timer.stage("mesh"):
            r.clear()
            self.mesher.draw(self.field, self.grid, self.iso, r.frame, r.view)
        with timer.stage("render"):
            if r.particles:
                r.draw_particles(buffers.position.front, n)

    # ------------------------------------------------------------------ read-back

    def values(self) -> np.ndarray:
        """phi as float32 (S, S, S), indexed [i, j, k] = (x, y, z)."""
        field = self.field.read()
        phi = field if field.ndim == 1 else field[:, 0]
        return as_volume(phi, self.grid.samples).astype(np.float32)

    def capture(self) -> Mesh:
        return self.mesher.capture(self.field, self.grid, self.iso)

    def image(self) -> np.ndarray:
        return self.renderer.image()

    @property
    def nbytes(self) -> int:
        return self.field.nbytes + (self.bounds.nbytes if self.bounds is not None else 0)

    def release(self) -> None:
        self.field.release()
        if self.bounds is not None:
            self.bounds.release()
        self.field_stage.release()
        self.mesher.release()
        self.renderer.release()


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


def load_volume(path: str | Path) -> np.ndarray:
    """A scalar field file: a float (S, S, S) .npy, S >= 2, finite values."""
    try:
        values = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"--field {path}: cannot read a .npy array "
                         f"({exc or 'the file is empty'})") from exc
    if not isinstance(values, np.ndarray) or values.ndim != 3:
        raise InputError(f"--field {path}: must be a 3-D array (S, S, S), got shape "
                         f"{np.shape(values)}")
    if len(set(values.shape)) != 1:
        raise InputError(f"--field {path}: must be cubic (S, S, S), got shape {values.shape}")
    if values.dtype.kind != "f":
        raise InputError(f"--field {path}: dtype must be float32 or float64, got {values.dtype}")
    if not 2 <= values.shape[0] <= MAX_SAMPLES:
        raise InputError(f"--field {path}: S = {values.shape[0]} is out of range: must be "
                         f"2..{MAX_SAMPLES}")
    if not np.all(np.isfinite(values)):
        raise InputError(f"--field {path}: holds {int(np.sum(~np.isfinite(values)))} non-finite "
                         "values")
    return values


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
                   bounds: tuple[Sequence[float], Sequence[float]] = ((0, 0, 0), (1, 1, 1))
                   ) -> Mesh:
    """Marching cubes (a GPU form) of an (S, S, S) array indexed [i, j, k]; sample (0, 0, 0)
    at ``bounds[0]``, (S-1, S-1, S-1) at ``bounds[1]``; normals from central differences.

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
    return gpu_marching_cubes(from_volume(values, spacing / spacing.min()), grid, iso, method)


def write_mesh(mesh: Mesh, path: str | Path, comment: str = "") -> None:
    """The mesh as PLY, written whole or not at all."""
    write_ply(path, mesh.vertices, mesh.normals, mesh.faces, comment)
