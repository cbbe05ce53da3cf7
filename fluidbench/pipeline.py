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

``Simulation(scene, upto=...)`` builds the stages up to the one named and no further: ``"force"``
the physics alone (what ``fluidbench simulate`` writes), ``"field"``, ``"mesh"`` (made only
when captured: nothing is drawn) or ``"render"`` (all, the default).

State stays on the GPU between passes and steps; nothing is read back inside a step.  Particles
live in the order of the last sort (which is what lets an incremental sort exploit temporal
coherence); ``ids`` maps slots back to particle ids for :meth:`Simulation.state`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from fluidbench import kernels, registry
from fluidbench.errors import DeviceError, DivergedError, SceneError
from fluidbench.gl import GpuArray, PingPong, StageTimer, max_elements
from fluidbench.grid import GridSpec
from fluidbench.scene import Scene
from fluidbench.stages import State
from fluidbench.stages.density import NeighbourList
from fluidbench.stages.mesh import Mesh
from fluidbench.stages.render import Renderer
from fluidbench.stages.sort import next_pow2
from fluidbench.stages.step_control import CHECK_EVERY, FluidBounds, StepControl
from fluidbench.surface import Surface

STAGES = ("sort", "index", "density", "force", "field", "mesh", "render")
#: What ``Simulation(upto=...)`` takes: the physics alone, or the surface up to that stage.
UPTO = ("force", "field", "mesh", "render")


def variant_name(name: str, backend: str) -> str:
    """The CSV ``variant`` of a stage implementation: ``bitonic``, ``counting-compute`` ..."""
    return name if backend == "vertex" else f"{name}-{backend}"


def check_capacity(n: int, n_keys: int = 1, source: str = "") -> None:
    """Refuse, before allocating anything, a scene (from ``source``) whose arrays the device
    cannot hold."""
    limit = max_elements()
    where = f"{source}: " if source else ""
    if next_pow2(n) > limit:
        raise DeviceError(f"{where}N = {n} particles (padded to {next_pow2(n)} for the sort) "
                          f"exceed this device's limit of {limit} elements per array")
    if n_keys + 1 > limit:
        raise DeviceError(f"{where}grid.cells gives {n_keys} cell keys, more than this "
                          f"device's limit of {limit - 1} (cell_start holds one entry per key "
                          "plus one)")


def allocate_state(scene: Scene, n_keys: int, neighbour_list: bool, bounds: bool) -> State:
    """The particle arrays of a scene on the GPU (the surface adds its own)."""
    n, storage = scene.n, scene.gpu.storage
    # gpu.storage: the gathered arrays' textures; positions and velocities keep a float32
    # texture beside a half one, for the integrator and the reorder (exact declarations)
    return State(n=n, pairs=PingPong.like(next_pow2(n), 2, "u4"),
                 position=PingPong.like(n, 4, storage=storage, exact=True),
                 velocity=PingPong.like(n, 4, storage=storage, exact=True),
                 ids=PingPong.like(n, 1, "i4"), cell_start=GpuArray(n_keys + 1, 1, "i4"),
                 density=GpuArray(n, 2, storage=storage),
                 neighbours=NeighbourList(n) if neighbour_list else None,
                 clock=PingPong.like(1, 4), bounds=GpuArray(2, 4) if bounds else None)


class Simulation:
    """Runs a scene on the GPU.  ``step(k)`` advances k steps; ``state()`` reads back.

    A context manager: ``with Simulation(scene) as sim: ...`` releases its GPU memory on
    exit (a simulation dropped without :meth:`release` frees it when Python collects it).

    ``upto``: the last stage to build (:data:`UPTO`); a scene's ``[surface]`` costs its field
    and marching cubes inside every ``every``-th step, which ``upto="force"`` leaves out.  The
    frame (the render stage) is built for a scene with a surface, or whose camera asks for its
    particles."""

    def __init__(self, scene: Scene, upto: str = "render") -> None:
        if upto not in UPTO:
            raise ValueError(f"upto = {upto!r}: must be one of {', '.join(UPTO)}")
        self.scene = scene
        self.upto = upto
        self.n = scene.n
        self.spec = GridSpec.of(scene)
        check_capacity(self.n, self.spec.n_keys, scene.source)
        defines = kernels.shader_defines(scene)
        backend = registry.BACKENDS[scene.backend]
        # the spatial index (keys, sort, reorder, index) on [grid] backend, the particle
        # passes on the scene's: each reads what the other wrote (both keep textures in step)
        grid = registry.BACKENDS[scene.grid.backend]
        surface = scene.surface if upto != "force" else None
        fluid_bounds = surface is not None and surface.bounds == "fluid" and surface.reuse == 0
        self.walls_touched = scene.sph.walls == "touched"
        # one box of the particles serves both: the walls the fluid can reach, the field's
        self.fluid_bounds = (backend.bounds(scene) if self.walls_touched or fluid_bounds
                             else None)
        self.gpu = allocate_state(scene, self.spec.n_keys, backend.neighbour_list,
                                  self.fluid_bounds is not None)
        self.cell_keys = grid.keys(scene, defines)
        self.sorter = registry.sort_stage(scene, defines)
        self.reorder = grid.reorder(scene, defines)
        self.index = registry.index_stage(scene, self.sorter)
        # the density and force passes for each mask of walls the fluid can reach (WALLS)
        self._wall_stages: dict[int, tuple[object, object]] = {}
        self._defines, self._backend = defines, backend
        local = scene.positions - scene.domain.lo
        self._use_walls(self._reachable_walls(local.min(axis=0), local.max(axis=0)))
        self.control = StepControl(scene, defines)
        self.timer = StageTimer()
        self.renderer = (Renderer(scene) if upto == "render"
                         and (surface is not None or scene.camera.particles) else None)
        if self.renderer is not None:
            self.gpu.frame, self.gpu.view = self.renderer.frame, self.renderer.view
        self.surface = (Surface(scene, defines, self.gpu,
                                self.fluid_bounds if fluid_bounds else None, self.renderer,
                                mesh=upto != "field") if surface is not None else None)
        self._upload(scene.positions, scene.velocities)

    def use_renderer(self, renderer: Renderer) -> None:
        """Draw into this frame and camera (a size or camera of the command line's)."""
        if self.renderer is not None and renderer is not self.renderer:
            self.renderer.release()
        self.renderer = renderer
        self.gpu.frame, self.gpu.view = renderer.frame, renderer.view
        if self.surface is not None:
            self.surface.renderer = renderer

    def _upload(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        local = np.zeros((self.n, 4), dtype=np.float64)
        local[:, :3] = positions - self.scene.domain.lo
        vel = np.zeros((self.n, 4), dtype=np.float64)
        vel[:, :3] = velocities
        g = self.gpu
        g.position.front.upload(local)
        g.velocity.front.upload(vel)
        g.ids.front.upload(np.arange(self.n, dtype=np.int32))
        StepControl.start(self.scene, g.clock)

    # ------------------------------------------------------------------ stages

    def bin(self) -> None:
        """Sort and index: the spatial data structure (report section 2.1)."""
        with self.timer.stage("sort"):
            self.cell_keys.run(self.gpu)
            self.sorter.run(self.gpu)
            self.reorder.run(self.gpu)
        with self.timer.stage("index"):
            self.index.run(self.gpu)

    def update_density(self) -> None:
        with self.timer.stage("density"):
            self.density.run(self.gpu)

    def integrate(self) -> None:
        """Forces and integration, then the step control's speed reduction (timed with it)."""
        with self.timer.stage("force"):
            self.force.run(self.gpu)
            self.gpu.step = self.steps + 1
            self.control.run(self.gpu)

    def step(self, k: int = 1) -> None:
        """Advance k steps; the per-stage timings (``timings``) are those of the last one."""
        for s in range(k):
            self.timer.enabled = s == k - 1
            if self.timer.enabled:
                self.timer.ms = {}
            self.bin()
            self.update_density()
            if self.surface is not None and self.surface.due(self.steps):
                self.surface.run(self.gpu, self.timer)
            self.integrate()
            if self.steps % CHECK_EVERY == 0:
                self.check()
                self._narrow_walls()
        self.timer.enabled = False

    @property
    def steps(self) -> int:
        """Steps taken."""
        return self.gpu.step

    # ------------------------------------------------------------------ walls

    def _reachable_walls(self, lo: np.ndarray, hi: np.ndarray) -> int:
        """The walls the particles in [lo, hi] can reach in the next CHECK_EVERY steps."""
        if not self.walls_touched:
            return kernels.ALL_WALLS
        sph = self.scene.sph
        reach = kernels.wall_reach(sph.smoothing_length, sph.cfl, CHECK_EVERY)
        return kernels.walls_within(lo, hi, self.scene.domain.extent, reach)

    def _use_walls(self, mask: int) -> None:
        """Density and force compiled with only the walls in ``mask`` (``sph.walls``)."""
        if mask not in self._wall_stages:
            defines = {**self._defines, "WALLS": mask}
            self._wall_stages[mask] = (self._backend.density(self.scene, defines),
                                       self._backend.force(self.scene, defines))
        self.walls = mask
        self.density, self.force = self._wall_stages[mask]

    def _narrow_walls(self) -> None:
        """At a check, where the host reads the GPU anyway: the fluid's box decides the walls
        of the next CHECK_EVERY steps (a wall beyond h of every particle adds nothing)."""
        if self.walls_touched:
            self.fluid_bounds.run(self.gpu)
            self._use_walls(self._reachable_walls(*FluidBounds.read(self.gpu)))

    @property
    def time(self) -> float:
        """Simulated time: steps x dt, or the GPU clock's sum of the adaptive steps."""
        if self.scene.sph.adaptive_dt:
            return float(StepControl.read(self.gpu)[1])
        return self.steps * self.scene.sph.dt

    @property
    def dt(self) -> float:
        """The next step's dt: the scene's, or with ``dt = "cfl"`` the one the GPU chose."""
        if self.scene.sph.adaptive_dt:
            return float(StepControl.read(self.gpu)[0])
        return self.scene.sph.dt

    def memory(self) -> dict[str, int]:
        """Bytes of GPU memory allocated, by owner (buffer plus texture of every array)."""
        g = self.gpu
        memory = {"particles": g.nbytes("position", "velocity", "ids", "pairs", "cell_start",
                                        "density", "neighbours"),
                  "step_control": self.control.nbytes + g.nbytes("clock", "bounds")
                  + (self.fluid_bounds.nbytes if self.fluid_bounds is not None else 0)}
        if self.surface is not None:
            memory["surface"] = g.nbytes("field")
        return memory

    def prepare(self) -> None:
        """Sort, index and density without moving anything (``--steps 0``), and the surface
        of that state (or the particles alone, drawn) as far as this simulation builds it."""
        self.timer.enabled, self.timer.ms = True, {}
        self.bin()
        self.update_density()
        if self.surface is not None:
            self.surface.run(self.gpu, self.timer)
        elif self.renderer is not None:
            with self.timer.stage("render"):
                self.renderer.clear()
                self.renderer.run(self.gpu)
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
        self.control.check(self.gpu)

    def state(self) -> dict[str, np.ndarray]:
        """Arrays in particle-id order, positions in domain coordinates.

        Positions are float64: float32 domain-local positions plus domain.min in float64, so
        a domain far from the origin keeps float32's resolution of its extent.  Raises
        :class:`DivergedError` rather than return a state the CFL bound no longer holds for.
        """
        self.check()
        g = self.gpu
        ids = g.ids.front.read()
        order = np.empty(self.n, dtype=np.int64)
        order[ids] = np.arange(self.n)
        pos = g.position.front.read()[order, :3].astype(np.float64) + self.scene.domain.lo
        vel = g.velocity.front.read()[order, :3]
        dens = g.density.read()[order]
        out = {"position": pos, "velocity": vel.astype(np.float32),
               "density": dens[:, 0].astype(np.float32),
               "pressure": dens[:, 1].astype(np.float32)}
        for name, values in out.items():
            _require_finite(f"the particles' {name}", values, "particle")
        return out

    def field(self) -> np.ndarray:
        """The last surface evaluation's phi, float32 (S, S, S) indexed [i, j, k]."""
        self.check()
        values = self._surface().values(self.gpu)
        _require_finite("the scalar field", values, "sample")
        return values

    def mesh(self) -> Mesh:
        """The iso surface of the last field, as an indexed mesh."""
        self.check()
        mesh = self._surface().capture(self.gpu)
        _require_finite("the mesh's vertices", mesh.vertices, "vertex")
        _require_finite("the mesh's normals", mesh.normals, "vertex")
        return mesh

    def image(self) -> np.ndarray:
        """The last frame drawn, (height, width, 3) uint8."""
        self.check()
        if self.renderer is None:
            raise SceneError(f"{self.scene.source}: this simulation draws no frame (upto = "
                             f"{self.upto!r}, or a scene without [surface] whose camera shows "
                             "no particles)")
        return self.renderer.image()

    def _surface(self) -> Surface:
        if self.surface is None:
            raise SceneError(f"{self.scene.source}: the scene has no [surface] table")
        return self.surface

    def local_state(self) -> dict[str, np.ndarray]:
        """Slot-order arrays as the GPU holds them (positions relative to domain.min)."""
        self.check()
        g = self.gpu
        return {"position": g.position.front.read()[:, :3],
                "velocity": g.velocity.front.read()[:, :3], "ids": g.ids.front.read(),
                "density": g.density.read()}

    def snapshot(self) -> dict[str, np.ndarray]:
        """What continues this run exactly (:meth:`restore`): the GPU's particle arrays in
        their slots (the order of the last sort, which the next step's sums follow), its
        clock (dt, time), the walls compiled in and the step."""
        self.check()
        g = self.gpu
        return {"position": g.position.front.read()[:, :3], "velocity":
                g.velocity.front.read()[:, :3], "ids": g.ids.front.read(),
                "clock": g.clock.front.read().reshape(-1)[:4],
                "walls": np.asarray(self.walls), "step": np.asarray(self.steps)}

    def restore(self, snapshot: Mapping[str, np.ndarray]) -> None:
        """Continue from a :meth:`snapshot` of a simulation of the same scene: the steps that
        follow are those the snapshotted run would have taken, bit for bit."""
        n = np.shape(snapshot["position"])[0]
        if n != self.n:
            raise SceneError(f"{self.scene.source}: the saved state has {n} particles, the "
                             f"scene {self.n}")
        g = self.gpu
        for name in ("position", "velocity"):
            padded = np.zeros((self.n, 4), dtype=np.float32)
            padded[:, :3] = snapshot[name]
            getattr(g, name).front.upload(padded)
        g.ids.front.upload(np.asarray(snapshot["ids"], dtype=np.int32))
        g.clock.front.upload(np.asarray(snapshot["clock"], dtype=np.float32)[None])
        g.step = int(snapshot["step"])
        self._use_walls(int(snapshot["walls"]))
        # what other stages carried per slot belongs to the slots before: field reuse starts
        # over (its next field is computed in full)
        g.carried.clear()

    def damp(self) -> None:
        """Every velocity to zero, between steps (dynamic relaxation: the way to a static
        state, as :func:`fluidbench.accuracy.settle_column` settles a column)."""
        self.gpu.velocity.front.upload(np.zeros((self.n, 4)))

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def release(self) -> None:
        for density, force in self._wall_stages.values():
            density.release()
            force.release()
        for stage in (self.cell_keys, self.sorter, self.reorder, self.index, self.control):
            stage.release()
        if self.fluid_bounds is not None:
            self.fluid_bounds.release()
        if self.surface is not None:
            self.surface.release()
        if self.renderer is not None:
            self.renderer.release()
        self.gpu.release()


def _require_finite(what: str, values: np.ndarray, item: str) -> None:
    """Raise :class:`DivergedError` naming the first non-finite value of a read-back: a
    pressure that overflowed float32 (the Tait law's ratio^7 of particles piled on each other)
    is not a result, whatever step it came from."""
    bad = ~np.isfinite(values)
    if bad.any():
        first = np.unravel_index(int(np.argmax(bad)), values.shape)
        index = first[0] if values.ndim <= 2 else first
        raise DivergedError(f"{what}: {int(bad.sum())} values are not finite, the first at "
                            f"{item} {index} ({values[first]}); lower sph.dt or "
                            "sph.speed_of_sound, or start the particles further apart")
