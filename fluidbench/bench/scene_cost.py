"""The ``scene_cost`` experiment: memory and frame time of the same scene with and without
building only what it requires.

Variants (each the same scaled scene; each adds one reduction to the one before):

    everything     the surface every step, every physics term evaluated: a zero viscosity is
                   multiplied in (viscosity = 1e-30, so USE_VISCOSITY stays on) and every
                   wall's terms run (``sph.walls = "all"``)
    inviscid       viscosity 0: the viscosity term compiled out (USE_VISCOSITY 0)
    walls          ``sph.walls = "touched"``: the walls the fluid cannot reach before the next
                   check compiled out (WALLS)
    fluid-bounds   ``[surface] bounds = "fluid"``: field samples beyond h of the fluid's box
                   skip the query
    phi-alone      ``[surface] normals = "differences"``: the field keeps phi alone (a quarter
                   of its memory), marching cubes takes normals by central differences
    every4         the surface every 4th step (``[surface] every = 4``)
    physics        no ``[surface]`` table: no field or mesh buffers, no field or mesh passes
    mirror         ``physics`` with ``sph.wall_model = "mirror"``: what the mirror walls cost
    still-water    ``mirror`` with the Wendland C2 kernel, the lattice normalisation and no-slip
                   walls: the physics the column and martin-moyce scenes run

``everything`` runs the physics inviscid too (1e-30 changes no digit a float32 holds), so
``inviscid`` against ``everything`` isolates the compiled-out term.  A repetition is E steps
(E = the surface period) and its time the mean per step, so a surface every E steps is
charged to the steps between.  ``memory`` is the bytes the simulation allocated
(:meth:`fluidbench.pipeline.Simulation.memory`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fluidbench import kernels
from fluidbench.bench import workloads
from fluidbench.pipeline import Simulation

NAME = "scene_cost"
_ALL = {"sph.viscosity": 1e-30, "sph.walls": "all", "surface.bounds": "domain",
        "surface.every": 1, "surface.normals": "gradient"}
_INVISCID = {**_ALL, "sph.viscosity": 0.0}
_WALLS = {**_INVISCID, "sph.walls": "touched"}
_BOUNDS = {**_WALLS, "surface.bounds": "fluid"}
_PHI = {**_BOUNDS, "surface.normals": "differences"}
VARIANTS: dict[str, dict[str, Any]] = {
    "everything": _ALL,
    "inviscid": _INVISCID,
    "walls": _WALLS,
    "fluid-bounds": _BOUNDS,
    "phi-alone": _PHI,
    "every4": {**_PHI, "surface.every": 4},
    "physics": {**_WALLS, "surface": None},
    "mirror": {**_WALLS, "surface": None, "sph.wall_model": "mirror"},
    "still-water": {**_WALLS, "surface": None, **kernels.STILL_WATER},
    # half-float textures for what the passes gather: half the bytes a neighbour loads,
    # a float32 texture kept beside the positions' and velocities' for the integrator
    "f16": {**_ALL, "gpu.storage": "f16"},
    "mediump": {**_ALL, "gpu.precision": "mediump"},
}

FAMILY = workloads.Family(
    NAME, "memory and per-step time of a scaled scene with and without the reductions",
    {**workloads._SIM, "S": workloads._S}, ("frame",),
    lambda p: 2 * workloads._sort_cost(p["N"]) + 100 * p["S"] ** 3, "everything")


class SceneCostWorkload(workloads.SimulationWorkload):
    """E steps a repetition (E = the surface period), timed as the mean per step."""

    def __init__(self, params: Mapping[str, Any], values: Mapping[str, Any]) -> None:
        values = dict(values)
        physics_only = "surface" in values and values.pop("surface") is None
        self.period = int(values.get("surface.every", 1))
        self.params = dict(params)
        scene = workloads.scaled_scene(params, values)
        if physics_only:
            scene = scene.without_surface()
            self.params["S"] = ""
        self.scene = scene
        self.sim = Simulation(scene)

    def run(self) -> dict[str, float]:
        ms = workloads.wall_ms(lambda: self.sim.step(self.period))
        return {"frame": ms / self.period}

    def info(self) -> dict[str, Any]:
        return {**super().info(), "memory": sum(self.sim.memory().values())}


def variant(values: Mapping[str, Any]) -> workloads.Factory:
    """The scene with :data:`VARIANTS`' settings of one variant."""
    return lambda params: SceneCostWorkload(params, values)
