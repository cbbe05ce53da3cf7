"""SPlisHSPlasH (``pysplishsplash``): WCSPH and DFSPH steps of the same dam-break.

The scene is written from the fluidbench scene as SPlisHSPlasH's JSON: particle radius
r = spacing / 2, so its support radius 4r equals h when h = 2 spacing (the shipped scenes; the
row records the support radius either way); the fluid block yields exactly fluidbench's
cell-centred lattice; the box walls sit r outside the domain, which puts the outermost particles
one diameter from the boundary particles (Akinci et al. 2012), SPlisHSPlasH's own spacing; a
fixed time step dt (no CFL); the scene's kernels (poly6 density and spiky gradient, or Wendland
C2 for both: SPlisHSPlasH has the same two); WCSPH with the Tait stiffness B = rho0 c^2 / gamma
and exponent gamma; standard viscosity, whose coefficient is a kinematic viscosity (m^2/s), so
it gets fluidbench's mu / rho0 (fluidbench's viscosity is a dynamic one, Pa s: the same number
would be a thousand times as viscous).

:class:`SPlisHSPlasHRun` runs one whole validation scene (a resting column, a dam-break) in
the same way and measures it with fluidbench's own metrics (:mod:`fluidbench.accuracy`), for
the validation experiment's SPlisHSPlasH rows.  It starts from fluidbench's own initial state
(the hydrostatic lattice, fluidbench's particle mass) and puts the boundary particles where a
flat wall of them completes the outermost layer's density to rest (:func:`wall_gap`).  At
SPlisHSPlasH's own one diameter its Akinci walls over-fill the outermost layers: with the
scene's mass a flat wall adds 4.7 % to that layer's density, and from its own lattice the
box's edges and corners reached 1191 kg/m^3 in the first step, which its Tait law turns
into a blast of the start (measured at 8000 particles: a quarter of them faster than 1 m/s
after the first step).

SPlisHSPlasH owns the main loop (``runSimulation``) and calls back into Python after every step;
the callback answers the parent's commands, and a step is timed from the callback's return to
its next call.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fluidbench import kernels
from fluidbench.bench.peers.process import Channel, handle
from fluidbench.bench.peers.work import step_scene

METHODS = {"wcsph": 0, "dfsph": 4}  # SPlisHSPlasH's simulationMethod enum
AKINCI2012 = 0
WENDLAND, POLY6, SPIKY = 1, 2, 3  # kernel / gradKernel enums
#: SPlisHSPlasH's (kernel, gradient kernel) for each of fluidbench's ``[sph] kernel``
KERNELS = {"mueller": (POLY6, SPIKY), "wendland": (WENDLAND, WENDLAND)}
STANDARD_VISCOSITY = 1
NEIGHBOUR_SAMPLE = 4096


def _import_pysplishsplash() -> Any:
    """``pysplishsplash``, imported where the system has its own GL dispatch library.

    The wheel bundles libglvnd (libGLdispatch, libGLX, libOpenGL under renamed sonames) but
    also links the system's libGL.so.1, which brings the system's libGLX: that one's
    initialiser binds ``__glDispatchInit`` to the bundled copy and the import dies in it
    (a segfault at address 0, seen with Debian 12's libglvnd 1.6).  With the system's
    libGLdispatch loaded first, globally, the system's libGLX finds its own."""
    import ctypes
    import ctypes.util

    system = ctypes.util.find_library("GLdispatch")
    if system is not None:
        ctypes.CDLL(system, mode=ctypes.RTLD_GLOBAL)
    import pysplishsplash

    return pysplishsplash

_BOX_OBJ = """v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 4 7 3
f 4 8 7
f 1 5 8
f 1 8 4
f 2 3 7
f 2 7 6
"""


def kinematic_viscosity(sph: Any, artificial: bool = False) -> float:
    """The standard viscosity (m^2/s) SPlisHSPlasH gets for a fluidbench scene: mu / rho0,
    plus with ``artificial`` the kinematic viscosity that Monaghan's artificial viscosity
    stands for in three dimensions, alpha c h / 10 (nu = alpha h c / (2 (d + 2)), the term's
    equivalent when it acts on every pair: an upper bound, since fluidbench's acts on
    approaching pairs alone, about half of that in a shear flow), since SPlisHSPlasH has no
    artificial viscosity and the scenes' own is the dissipation that holds them (the
    column's alpha = 1 is 400 times its physical viscosity)."""
    nu = sph.viscosity / sph.rest_density
    if artificial:
        nu += sph.artificial_viscosity * sph.speed_of_sound * sph.smoothing_length / 10.0
    return float(nu)


def wall_gap(scene: Any) -> float:
    """The distance (m) from a flat wall of Akinci boundary particles to the fluid's outermost
    lattice layer at which the wall completes that layer's density to the interior's.

    The layer's own share is its half of the lattice's kernel sum (the layer itself and every
    layer on the fluid's side); Akinci's boundary particles, each of volume
    1 / sum_k W(x_b - x_k) over its wall, add rho0 P(g) / P(0) at a distance g, where
    P(g) = 2 pi int_g^h W(r) r dr is the kernel's integral over a plane at g (the limit of
    a dense sampling: SPlisHSPlasH's, 0.74 spacings here, gives the layer's density within
    0.1 % of rho0 of it)."""
    h, dx, kernel = scene.sph.smoothing_length, scene.spacing, scene.sph.kernel
    offsets = kernels._lattice_offsets(h, dx)
    w = kernels.density_kernel(np.linalg.norm(offsets, axis=1), h, kernel)
    missing = float(w[offsets[:, 2] < -0.5 * dx].sum() / w.sum())
    r = np.linspace(0.0, h, 4097)
    integrand = kernels.density_kernel(r, h, kernel) * r
    # P(r_k) / P(0) on the grid: the trapezoid rule's integral from r_k to h
    plane = np.concatenate([np.cumsum(((integrand[1:] + integrand[:-1]) / 2)[::-1])[::-1],
                            [0.0]])
    share = plane / plane[0]
    # share falls from 1 at g = 0 to 0 at g = h: the g where it is the missing part
    return float(np.interp(-missing, -share, r))


def scene_json(scene: Any, method: str, box: str, artificial: bool = False,
               gap: float | None = None) -> dict[str, Any]:
    """SPlisHSPlasH's scene for a fluidbench scene (see the module docstring); ``artificial``:
    its viscosity carries the artificial viscosity's too (:func:`kinematic_viscosity`);
    ``gap``: the distance (m) from the boundary particles to the outermost lattice layer
    (default one spacing, SPlisHSPlasH's own; a hydrostatic lattice's floor layer sits a few
    thousandths of a spacing nearer, compressed by the water above)."""
    sph = scene.sph
    r = scene.spacing / 2.0
    beyond = (scene.spacing if gap is None else gap) - r  # the walls beyond the domain
    lo, extent = scene.domain.lo, scene.domain.extent
    blocks = []
    for fluid in scene.fluid:
        # SPlisHSPlasH puts round((end - start) / 2r) - 1 particles per axis at start + 2r (i + 1):
        # this start and end give fluidbench's lattice, min + spacing (i + 1/2), count for count.
        start = np.asarray(fluid.min) - r
        counts = np.floor((np.asarray(fluid.max) - np.asarray(fluid.min)) / scene.spacing + 1e-9)
        blocks.append({"denseMode": 0, "start": start.tolist(),
                       "end": (start + (counts + 1) * scene.spacing).tolist(),
                       "initialVelocity": list(fluid.velocity)})
    return {
        "Configuration": {
            "particleRadius": r, "simulationMethod": METHODS[method],
            "gravitation": list(sph.gravity), "timeStepSize": sph.dt, "cflMethod": 0,
            "boundaryHandlingMethod": AKINCI2012,
            "WCSPH": {"stiffness": kernels.tait_b(sph.rest_density, sph.speed_of_sound),
                      "exponent": kernels.GAMMA},
        },
        "Materials": [{"id": "Fluid", "density0": sph.rest_density,
                       "viscosityMethod": STANDARD_VISCOSITY,
                       "Standard viscosity": {"viscosity": kinematic_viscosity(sph, artificial)}}],
        "RigidBodies": [{"geometryFile": box, "translation": [float(v) - beyond for v in lo],
                         "scale": [float(v) + 2 * beyond for v in extent], "isDynamic": False,
                         "isWall": True}],
        "FluidBlocks": blocks,
    }


class SPlisHSPlasHStep:
    #: whether SPlisHSPlasH's viscosity carries the scene's artificial viscosity too (the
    #: step timings measure the same operator either way; the whole runs need its dissipation)
    artificial = False
    #: whether the run starts from fluidbench's initial state, with the walls at
    #: :func:`wall_gap` (the step timings start from SPlisHSPlasH's own lattice and walls)
    same_start = False

    def __init__(self, params: Mapping[str, Any], method: str, scene: Any = None) -> None:
        import json

        sph = _import_pysplishsplash()
        self.sph, self.method = sph, method
        self.threads = int(params.get("threads", 1))
        self.scene = scene if scene is not None else step_scene(int(params["N"]))
        self.folder = Path(tempfile.mkdtemp(prefix="fluidbench-splishsplash-"))
        (self.folder / "box.obj").write_text(_BOX_OBJ)
        scene_file = self.folder / "scene.json"
        self.gap = wall_gap(self.scene) if self.same_start else None
        scene_file.write_text(json.dumps(scene_json(self.scene, method, "box.obj",
                                                      self.artificial, self.gap), indent=1))
        self.base = sph.Exec.SimulatorBase()
        # Without a GUI SPlisHSPlasH insists on a stop time; the parent's close ends it instead.
        self.base.init([sys.argv[0], "--no-gui", "--no-cache", "--no-initial-pause",
                        "--stopAt", "1e9",
                        "--output-dir", str(self.folder / "output"), str(scene_file)],
                       "fluidbench peers")
        self.base.setUseParticleCaching(False)
        self.base.initSimulation()
        # The scene file's kernel keys are overwritten by Simulation::init; set them after.
        # setKernel recomputes the boundary volumes, which are built later in runSimulation.
        self.sim = sph.Simulation.getCurrent()
        kernel, gradient = KERNELS[self.scene.sph.kernel]
        self.sim.setKernel(kernel)
        self.sim.setGradKernel(gradient)
        if self.same_start:
            self._start_from_scene()
        self.lattice_error = self._lattice_error()
        self.channel: Channel | None = None
        self.resumed: float | None = None

    def _start_from_scene(self) -> None:
        """Start from the scene's own initial state: its positions (the hydrostatic lattice
        where the scene asks for it) and its particle mass, times the scene's density
        normalisation, so SPlisHSPlasH's kernel sums give fluidbench's densities (it has no
        normalisation of its own; the pressure gradient's is not carried)."""
        fluid = self.sim.getFluidModel(0)
        positions = self.scene.positions
        if fluid.numActiveParticles() != len(positions):
            raise RuntimeError(f"SPlisHSPlasH laid out {fluid.numActiveParticles()} particles, "
                               f"the scene has {len(positions)}")
        density_norm, _ = kernels.normalization(self.scene.sph, self.scene.spacing)
        mass = float(self.scene.particle_mass * density_norm)
        for i, p in enumerate(positions.astype(np.float64)):
            fluid.setPosition(i, p)
            fluid.setPosition0(i, p)
            fluid.setMass(i, mass)

    def _lattice_error(self) -> float:
        """Largest distance between SPlisHSPlasH's initial particles and fluidbench's (both
        sorted by position): zero when both start from the same particles."""
        fluid = self.sim.getFluidModel(0)
        n = fluid.numActiveParticles()
        ours = self.scene.positions
        if n != len(ours):
            return float("inf")
        theirs = np.array([fluid.getPosition(i) for i in range(n)], dtype=np.float64)

        def by_position(p: np.ndarray) -> np.ndarray:
            return p[np.lexsort(np.floor(p / self.scene.spacing).T)]

        return float(np.abs(by_position(theirs) - by_position(ours)).max())

    # The parent's commands, answered from the time-step callback.

    def setup(self) -> None:
        """The next step starts from the state the previous one left."""

    def run(self) -> dict[str, float]:
        raise RuntimeError("answered by the time-step callback")

    def info(self) -> dict[str, Any]:
        sim = self.sim
        fluid = sim.getFluidModel(0)
        n = fluid.numActiveParticles()
        picks = np.random.default_rng(0).choice(n, min(NEIGHBOUR_SAMPLE, n), replace=False)
        neighbours = float(np.mean([sim.numberOfNeighbors(0, 0, int(i)) for i in picks]))
        boundary = sum(sim.getBoundaryModel(b).numberOfParticles()
                       for b in range(sim.numberOfBoundaryModels()))
        from importlib.metadata import version

        return {"N": n, "C": "", "h": sim.getSupportRadius(), "neighbours": round(neighbours, 3),
                "renderer": f"SPlisHSPlasH {version('pysplishsplash')} "
                            f"({self.method.upper()}, OpenMP)",
                "threads": self.threads, "boundary_particles": boundary,
                "lattice_error": f"{self.lattice_error:.2g}",
                "kernel": f"{sim.getValueInt(sim.KERNEL_METHOD)}/"
                          f"{sim.getValueInt(sim.GRAD_KERNEL_METHOD)}"}

    def serve(self, channel: Channel) -> None:
        self.channel = channel
        self.base.setTimeStepCB(self._after_step)
        channel.reply(ready=True)
        self.base.runSimulation()
        channel.reply(error="SPlisHSPlasH stopped stepping (stopAt reached)")

    def _after_step(self) -> None:
        now = time.perf_counter()
        channel = self.channel
        if self.resumed is not None:
            channel.reply(ms={"step": (now - self.resumed) * 1e3})
            self.resumed = None
        while True:
            command = channel.read()
            if command == "run":
                self.resumed = time.perf_counter()
                return
            if command == "close":
                channel.reply(ok=True)
                shutil.rmtree(self.folder, ignore_errors=True)
                # Tearing SPlisHSPlasH down from inside its own loop is not supported; the
                # process is ours alone, so leave at once.
                os._exit(0)
            handle(self, command, channel)


class SPlisHSPlasHRun(SPlisHSPlasHStep):
    """One whole run of a validation scene (``params["scene"]``, a fluidbench scene's table)
    by SPlisHSPlasH WCSPH, answered as one repetition: ``time`` s from its own initial state,
    the state read every ``sample`` s.  ``kind`` "column": how still (speeds at the end, the
    rise above the initial surface) and how hydrostatic (the pressure, from its density by the
    same Tait law, averaged over the last ``hold`` s, per region); "front": the surge front
    (the farthest particle plus its radius) against Martin & Moyce.  It starts from the
    scene's own particles and mass (SPlisHSPlasH's own lattice is never compressed to
    hydrostatic and carries 0.8 of the mass: "mass is slightly reduced to prevent pressure at
    the beginning"), with its walls at :func:`wall_gap`.  Its standard viscosity carries the
    scene's artificial viscosity as well (alpha c h / 10)."""

    artificial = True
    same_start = True

    def __init__(self, params: Mapping[str, Any]) -> None:
        from fluidbench.scene import Scene

        scene = Scene.from_dict(params["scene"])
        super().__init__(params, "wcsph", scene)
        self.kind = str(params["kind"])
        dt = scene.sph.dt
        self.every = max(1, round(float(params["sample"]) / dt))
        self.samples = max(1, round(float(params["time"]) / dt / self.every))
        self.held = max(1, min(self.samples, round(float(params.get("hold", 0.2)) / dt
                                                   / self.every)))
        self.remaining = 0
        self.done = 0
        self.initial: dict[str, np.ndarray] = {}
        self.records: list[dict[str, np.ndarray]] = []
        self.metrics: dict[str, Any] = {}
        self.started = 0.0

    def _state(self) -> dict[str, np.ndarray]:
        fluid = self.sim.getFluidModel(0)
        n = fluid.numActiveParticles()
        return {"position": np.array([fluid.getPosition(i) for i in range(n)]),
                "velocity": np.array([fluid.getVelocity(i) for i in range(n)]),
                "density": np.array([fluid.getDensity(i) for i in range(n)])}

    def _after_step(self) -> None:
        if self.remaining > 0:
            self.done += 1
            self.remaining -= 1
            if self.done % self.every == 0:
                self.records.append({"time": np.asarray(self.done * self.scene.sph.dt),
                                     **self._state()})
            if self.remaining > 0:
                return
            elapsed = time.perf_counter() - self.started
            self.metrics = self._measure()
            self.channel.reply(ms={"step": elapsed * 1e3 / max(1, self.done)})
        while True:
            command = self.channel.read()
            if command == "run":
                # the first callback came after one step, before the parent asked
                self.initial = self.initial or self._state()
                self.done = 1
                self.remaining = self.samples * self.every - 1
                self.records = []
                self.started = time.perf_counter()
                return
            if command == "close":
                self.channel.reply(ok=True)
                shutil.rmtree(self.folder, ignore_errors=True)
                os._exit(0)
            handle(self, command, channel=self.channel)

    def info(self) -> dict[str, Any]:
        base = super().info()
        return {"N": base["N"], "dt": self.scene.sph.dt, "renderer": base["renderer"],
                "config": f"boundary_particles={base['boundary_particles']} "
                          f"kernel={base['kernel']} viscosity="
                          f"{kinematic_viscosity(self.scene.sph, self.artificial):.3g}m2/s "
                          f"wall_gap={self.gap / self.scene.spacing:.3f}spacing "
                          f"lattice_error={base['lattice_error']} "
                          f"mass={self.sim.getFluidModel(0).getMass(0):.7g}kg",
                **self.metrics}

    def _measure(self) -> dict[str, Any]:
        from fluidbench import accuracy

        scene, sph = self.scene, self.scene.sph
        if self.kind == "front":
            times = np.array([0.0] + [float(r["time"]) for r in self.records])
            radius = scene.spacing / 2.0
            lo = float(scene.domain.lo[0])
            fronts = [float(self.initial["position"][:, 0].max()) - lo + radius] + [
                float(r["position"][:, 0].max()) - lo + radius for r in self.records]
            front = accuracy.surge_front(scene, times, np.array(fronts))
            return {"bound_ratio": round(front.shallow_water_ratio, 4), "fronts": ";".join(
                f"{a:g} {t:g} {e:.4f}" for a, t, e in accuracy.front_errors(front)),
                    "curve": ";".join(f"{t:.5g} {z:.5g}" for t, z in zip(front.T, front.Z,
                                                                           strict=True))}
        up = -np.asarray(sph.gravity) / float(np.linalg.norm(sph.gravity))
        surface = float((self.initial["position"] @ up).max())
        rise = max(float((r["position"] @ up).max()) for r in self.records) - surface
        held = self.records[-self.held:]
        # SPlisHSPlasH reorders its particles (z-sort), so the held states are pooled, not
        # averaged particle by particle: one fit over every (position, pressure) they hold
        position = np.concatenate([r["position"] for r in held])
        pressure = np.concatenate([kernels.tait_pressure(
            np.maximum(r["density"], sph.rest_density), sph.rest_density, sph.speed_of_sound)
            for r in held])
        speed = np.linalg.norm(held[-1]["velocity"], axis=1)
        peak = max(float(np.linalg.norm(r["velocity"], axis=1).max()) for r in held)
        fit = accuracy.hydrostatic_error(scene, position, pressure)
        regions = accuracy.hydrostatic_regions(scene, position, pressure)
        depth, head = accuracy.pressure_profile(scene, position, pressure)
        return {"slope_ratio": round(fit.slope_ratio, 4), "hydro_error": round(fit.error, 4),
                "speed": round(float(speed.mean()), 5), "max_speed": round(peak, 5),
                "rise": round(rise / scene.spacing, 4),
                "regions": ";".join(f"{name} {r.slope_ratio:.4f} {r.error:.4f}"
                                    for name, r in regions.items()),
                "curve": ";".join(f"{d:.5g} {h:.5g}" for d, h in zip(depth, head, strict=True))}


PEERS = {
    "splishsplash-wcsph": lambda params: SPlisHSPlasHStep(params, "wcsph"),
    "splishsplash-dfsph": lambda params: SPlisHSPlasHStep(params, "dfsph"),
    "splishsplash-run": SPlisHSPlasHRun,
}
