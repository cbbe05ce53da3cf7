"""Simulation: builds the stages a scene needs and runs them on GPU buffers.

One step, in the report's order (chapter 2):

    sort     cell keys -> sort of (key, slot) -> reorder particles into sorted order
    index    cell_start by binary search
    density  rho and Tait pressure
    force    pressure + viscosity + gravity, semi-implicit Euler, walls

A scene with a ``[surface]`` table also runs, every E-th step right after density (where the
particles, their index and their densities describe one state), the surface half:

    field    the S^3 colour field and its gradient
    mesh     marching cubes, drawn into the offscreen frame
    render   the particles as points, when the camera asks for them

State stays on the GPU between passes and steps; nothing is read back inside a step.  Particles
live in the order of the last sort (which is what lets an incremental sort exploit temporal
coherence); ``ids`` maps slots back to particle ids for :meth:`Simulation.state`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fluidbench import kernels
from fluidbench.errors import DeviceError, SceneError
from fluidbench.gl import GpuArray, PingPong, StageTimer, max_elements
from fluidbench.grid import GridSpec
from fluidbench.scene import Scene
from fluidbench.stages.density import Density, DensityCompute, NeighbourList
from fluidbench.stages.force import ForceIntegrate, ForceIntegrateCompute
from fluidbench.stages.index import CellStart, CellStartCompute
from fluidbench.stages.mesh import Mesh
from fluidbench.stages.sort import (
    CellKeys,
    CellKeysCompute,
    Reorder,
    ReorderCompute,
    make_sort,
    next_pow2,
)
from fluidbench.stages.step_control import CHECK_EVERY, FluidBounds, StepControl
from fluidbench.surface import Surface

STAGES = ("sort", "index", "density", "force", "field", "mesh", "render")


@dataclass
class ParticleBuffers:
    """The GPU state of the particles and their grid."""

    position: PingPong  # (N, 4) xyz relative to domain.min
    velocity: PingPong  # (N, 4)
    ids: PingPong  # (N,) particle id of each slot
    pairs: PingPong  # (P, 2) (cell key, slot), P = next power of two >= N
    cell_start: GpuArray  # (keys + 1,)
    density: GpuArray  # (N, 2) rho, pressure
    neighbours: NeighbourList | None  # the compute backend's, from density to force

    @classmethod
    def allocate(cls, n: int, n_keys: int, neighbour_list: bool = False) -> ParticleBuffers:
        return cls(PingPong.like(n, 4), PingPong.like(n, 4), PingPong.like(n, 1, "i4"),
                   PingPong.like(next_pow2(n), 2, "u4"), GpuArray(n_keys + 1, 1, "i4"),
                   GpuArray(n, 2), NeighbourList(n) if neighbour_list else None)

    def arrays(self) -> list[GpuArray | PingPong | NeighbourList]:
        arrays = [self.position, self.velocity, self.ids, self.pairs, self.cell_start,
                  self.density]
        return arrays + ([self.neighbours] if self.neighbours is not None else [])

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.arrays())

    def release(self) -> None:
        for array in self.arrays():
            array.release()


@dataclass(frozen=True)
class Backend:
    """The implementations of the particle stages for one ``backend`` of the scene: the
    report's vertex shaders with transform feedback, or their compute-shader twins."""

    cell_keys: type[CellKeys] | type[CellKeysCompute]
    reorder: type[Reorder] | type[ReorderCompute]
    index: type[CellStart] | type[CellStartCompute]
    density: type[Density] | type[DensityCompute]
    force: type[ForceIntegrate] | type[ForceIntegrateCompute]
    neighbour_list: bool = False  # density hands force a NeighbourList


BACKENDS = {
    "vertex": Backend(CellKeys, Reorder, CellStart, Density, ForceIntegrate),
    "compute": Backend(CellKeysCompute, ReorderCompute, CellStartCompute, DensityCompute,
                       ForceIntegrateCompute, neighbour_list=True),
}


def variant_name(name: str, backend: str) -> str:
    """The CSV ``variant`` of a stage implementation: ``bitonic``, ``counting-compute`` ..."""
    return name if backend == "vertex" else f"{name}-{backend}"


def check_capacity(n: int, n_keys: int = 1) -> None:
    """Refuse, before allocating anything, a scene whose arrays the device cannot hold."""
    limit = max_elements()
    if next_pow2(n) > limit:
        raise DeviceError(f"N = {n} particles (padded to {next_pow2(n)} for the sort) exceed this "
                          f"device's limit of {limit} elements per array")
    if n_keys + 1 > limit:
        raise DeviceError(f"grid.cells gives {n_keys} cell keys, more than this device's limit "
                          f"of {limit - 1} (cell_start holds one entry per key plus one)")


class Simulation:
    """Runs a scene on the GPU.  ``step(k)`` advances k steps; ``state()`` reads back.

    A context manager: ``with Simulation(scene) as sim: ...`` releases its GPU memory on
    exit (a simulation dropped without :meth:`release` frees it when Python collects it)."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.n = scene.n
        self.spec = GridSpec.of(scene)
        check_capacity(self.n, self.spec.n_keys)
        defines = kernels.shader_defines(scene)
        stages = BACKENDS[scene.backend]
        self.buffers = ParticleBuffers.allocate(self.n, self.spec.n_keys, stages.neighbour_list)
        self.cell_keys = stages.cell_keys(defines)
        self.sorter = make_sort(scene.grid.sort, self.spec.n_keys, scene.backend)
        self.reorder = stages.reorder()
        self.index = stages.index()
        # the density and force passes for each mask of walls the fluid can reach (WALLS)
        self._wall_stages: dict[int, tuple[Density | DensityCompute,
                                           ForceIntegrate | ForceIntegrateCompute]] = {}
        self._defines, self._stages = defines, stages
        self.bounds = FluidBounds() if scene.sph.walls == "touched" else None
        local = scene.positions - scene.domain.lo
        self._use_walls(self._reachable_walls(local.min(axis=0), local.max(axis=0)))
        self.control = StepControl(scene, defines, self.n)
        self.timer = StageTimer()
        self.surface = Surface(scene, defines) if scene.surface is not None else None
        self.steps = 0
        self._upload(scene.positions, scene.velocities)

    def _upload(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        local = np.zeros((self.n, 4), dtype=np.float64)
        local[:, :3] = positions - self.scene.domain.lo
        vel = np.zeros((self.n, 4), dtype=np.float64)
        vel[:, :3] = velocities
        b = self.buffers
        b.position.front.upload(local)
        b.velocity.front.upload(vel)
        b.ids.front.upload(np.arange(self.n, dtype=np.int32))

    # ------------------------------------------------------------------ stages

    def bin(self) -> None:
        """Sort and index: the spatial data structure (report section 2.1)."""
        b, n = self.buffers, self.n
        with self.timer.stage("sort"):
            self.cell_keys.run(b.position.front, b.pairs.front, n)
            self.sorter.sort(b.pairs, n, b.cell_start)
            self.reorder.run(b.pairs.front, b.position, b.velocity, b.ids, n)
        with self.timer.stage("index"):
            if self.sorter.writes_cell_start:
                # the counting sort's scan is cell_start: what is left is its texture copy
                b.cell_start.sync()
            else:
                self.index.run(b.pairs.front, b.cell_start, n)

    def update_density(self) -> None:
        b = self.buffers
        with self.timer.stage("density"):
            self.density.run(b.position.front, b.cell_start, b.density, self.n, b.neighbours)

    def integrate(self, dt: float) -> None:
        """Forces and integration, then the step control's speed reduction (timed with it)."""
        b = self.buffers
        with self.timer.stage("force"):
            clock = self.control.clock.front if self.scene.sph.adaptive_dt else None
            self.force.run(b.position, b.velocity, b.density, b.cell_start, self.n, dt, clock,
                           b.neighbours)
            self.control.after_step(b.velocity.front, self.steps + 1)

    def step(self, k: int = 1) -> None:
        """Advance k steps; the per-stage timings (``timings``) are those of the last one."""
        for s in range(k):
            self.timer.enabled = s == k - 1
            if self.timer.enabled:
                self.timer.ms = {}
            self.bin()
            self.update_density()
            if self.surface is not None and self.surface.due(self.steps):
                self.surface.run(self.buffers, self.n, self.timer)
            self.integrate(self.scene.sph.dt)
            self.steps += 1
            if self.steps % CHECK_EVERY == 0:
                self.control.check()
                self._narrow_walls()
        self.timer.enabled = False

    # ------------------------------------------------------------------ walls

    def _reachable_walls(self, lo: np.ndarray, hi: np.ndarray) -> int:
        """The walls the particles in [lo, hi] can reach in the next CHECK_EVERY steps."""
        if self.bounds is None:
            return kernels.ALL_WALLS
        sph = self.scene.sph
        reach = kernels.wall_reach(sph.smoothing_length, sph.cfl, CHECK_EVERY)
        return kernels.walls_within(lo, hi, self.scene.domain.extent, reach)

    def _use_walls(self, mask: int) -> None:
        """Density and force compiled with only the walls in ``mask`` (``sph.walls``)."""
        if mask not in self._wall_stages:
            defines = {**self._defines, "WALLS": mask}
            self._wall_stages[mask] = (self._stages.density(defines), self._stages.force(defines))
        self.walls = mask
        self.density, self.force = self._wall_stages[mask]

    def _narrow_walls(self) -> None:
        """At a check, where the host reads the GPU anyway: the fluid's box decides the walls
        of the next CHECK_EVERY steps (a wall beyond h of every particle adds nothing)."""
        if self.bounds is not None:
            self.bounds.run(self.buffers.position.front, self.n)
            self._use_walls(self._reachable_walls(*self.bounds.read()))

    @property
    def time(self) -> float:
        """Simulated time: steps x dt, or the GPU clock's sum of the adaptive steps."""
        if self.scene.sph.adaptive_dt:
            return float(self.control.read()[1])
        return self.steps * self.scene.sph.dt

    def memory(self) -> dict[str, int]:
        """Bytes of GPU memory allocated, by owner (buffer plus texture of every array)."""
        memory = {"particles": self.buffers.nbytes, "step_control": self.control.nbytes
                  + (self.bounds.nbytes if self.bounds is not None else 0)}
        if self.surface is not None:
            memory["surface"] = self.surface.nbytes
        return memory

    def prepare(self) -> None:
        """Sort, index and density without moving anything (``--steps 0``), and the surface of
        that state when the scene has one."""
        self.timer.enabled, self.timer.ms = True, {}
        self.bin()
        self.update_density()
        if self.surface is not None:
            self.surface.run(self.buffers, self.n, self.timer)
        self.timer.enabled = False

    @property
    def timings(self) -> dict[str, float]:
        return dict(self.timer.ms)

    # ------------------------------------------------------------------ read-back
    #
    # Every result that leaves the GPU passes the step check first: a run that broke the CFL
    # bound raises DivergedError instead of handing out a state, a field, a mesh or a frame.

    def check(self) -> None:
        """Raise :class:`DivergedError` if any step so far broke the CFL bound (one texel is
        read back; the steps check it themselves only every CHECK_EVERY steps)."""
        self.control.check()

    def state(self) -> dict[str, np.ndarray]:
        """Arrays in particle-id order, positions in domain coordinates.

        Positions are float64: float32 domain-local positions plus domain.min in float64, so
        a domain far from the origin keeps float32's resolution of its extent.  Raises
        :class:`DivergedError` rather than return a state the CFL bound no longer holds for.
        """
        self.check()
        b = self.buffers
        ids = b.ids.front.read()
        order = np.empty(self.n, dtype=np.int64)
        order[ids] = np.arange(self.n)
        pos = b.position.front.read()[order, :3].astype(np.float64) + self.scene.domain.lo
        vel = b.velocity.front.read()[order, :3]
        dens = b.density.read()[order]
        return {"position": pos, "velocity": vel.astype(np.float32),
                "density": dens[:, 0].astype(np.float32), "pressure": dens[:, 1].astype(np.float32)}

    def field(self) -> np.ndarray:
        """The last surface evaluation's phi, float32 (S, S, S) indexed [i, j, k]."""
        self.check()
        return self._surface().values()

    def mesh(self) -> Mesh:
        """The iso surface of the last field, as an indexed mesh."""
        self.check()
        return self._surface().capture()

    def image(self) -> np.ndarray:
        """The last frame drawn, (height, width, 3) uint8."""
        self.check()
        return self._surface().image()

    def _surface(self) -> Surface:
        if self.surface is None:
            raise SceneError(f"{self.scene.source}: the scene has no [surface] table")
        return self.surface

    def local_state(self) -> dict[str, np.ndarray]:
        """Slot-order arrays as the GPU holds them (positions relative to domain.min)."""
        self.check()
        b = self.buffers
        return {"position": b.position.front.read()[:, :3],
                "velocity": b.velocity.front.read()[:, :3], "ids": b.ids.front.read(),
                "density": b.density.read()}

    def damp(self) -> None:
        """Every velocity to zero, between steps (dynamic relaxation: the way to a static
        state, as :func:`fluidbench.accuracy.settle_column` settles a column)."""
        velocity = self.buffers.velocity.front
        velocity.upload(np.zeros((self.n, 4)))

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def release(self) -> None:
        self.buffers.release()
        self.sorter.release()
        self.control.release()
        if self.bounds is not None:
            self.bounds.release()
        if self.surface is not None:
            self.surface.release()
