"""SPlisHSPlasH (``pysplishsplash``): WCSPH and DFSPH steps of the same dam-break.

The scene is written from the fluidbench scene as SPlisHSPlasH's JSON: particle radius
r = spacing / 2, so its support radius 4r equals h when h = 2 spacing (the shipped scenes; the
row records the support radius either way); the fluid block yields exactly fluidbench's
cell-centred lattice; the box walls sit r outside the domain, which puts the outermost particles
one diameter from the boundary particles (Akinci et al. 2012), SPlisHSPlasH's own spacing; a
fixed time step dt (no CFL); poly6 density and spiky gradient, fluidbench's kernels; WCSPH with
the Tait stiffness B = rho0 c^2 / gamma and exponent gamma; standard viscosity.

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
POLY6, SPIKY = 2, 3  # kernel / gradKernel enums
STANDARD_VISCOSITY = 1
NEIGHBOUR_SAMPLE = 4096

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


def scene_json(scene: Any, method: str, box: str) -> dict[str, Any]:
    """SPlisHSPlasH's scene for a fluidbench scene (see the module docstring)."""
    sph = scene.sph
    r = scene.spacing / 2.0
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
                       "Standard viscosity": {"viscosity": sph.viscosity}}],
        "RigidBodies": [{"geometryFile": box, "translation": [float(v) - r for v in lo],
                         "scale": [float(v) + 2 * r for v in extent], "isDynamic": False,
                         "isWall": True}],
        "FluidBlocks": blocks,
    }


class SPlisHSPlasHStep:
    def __init__(self, params: Mapping[str, Any], method: str) -> None:
        import json

        import pysplishsplash as sph

        self.sph, self.method = sph, method
        self.threads = int(params.get("threads", 1))
        self.scene = step_scene(int(params["N"]))
        self.folder = Path(tempfile.mkdtemp(prefix="fluidbench-splishsplash-"))
        (self.folder / "box.obj").write_text(_BOX_OBJ)
        scene_file = self.folder / "scene.json"
        scene_file.write_text(json.dumps(scene_json(self.scene, method, "box.obj"), indent=1))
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
        self.sim.setKernel(POLY6)
        self.sim.setGradKernel(SPIKY)
        self.lattice_error = self._lattice_error()
        self.channel: Channel | None = None
        self.resumed: float | None = None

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


PEERS = {
    "splishsplash-wcsph": lambda params: SPlisHSPlasHStep(params, "wcsph"),
    "splishsplash-dfsph": lambda params: SPlisHSPlasHStep(params, "dfsph"),
}
