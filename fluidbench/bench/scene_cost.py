"""The ``scene_cost`` experiment: memory and frame time of the same scene with and without
building only what it requires.

Variants (each the same scaled scene):

    everything     the surface every step, every physics term evaluated: a zero viscosity is
                   multiplied in (viscosity = 1e-30, so USE_VISCOSITY stays on)
    inviscid       viscosity 0: the viscosity term compiled out (USE_VISCOSITY 0)
    every4         the surface every 4th step (``[surface] every = 4``)
    physics        no ``[surface]`` table: no field or mesh buffers, no field or mesh passes

``everything`` runs the physics inviscid too (1e-30 changes no digit a float32 holds), so
``inviscid`` against ``everything`` isolates the compiled-out term.  A repetition is E steps
(E = the surface period) and its time the mean per step, so a surface every E steps is
charged to the steps between.  ``memory`` is the bytes the simulation allocated
(:meth:`fluidbench.pipeline.Simulation.memory`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

from fluidbench.bench import workloads
from fluidbench.scene import QueryCoverageWarning, Scene

NAME = "scene_cost"
VARIANTS: dict[str, dict[str, Any]] = {
    "everything": {"sph.viscosity": 1e-30, "surface.every": 1},
    "inviscid": {"sph.viscosity": 0.0, "surface.every": 1},
    "every4": {"sph.viscosity": 0.0, "surface.every": 4},
    "physics": {"sph.viscosity": 0.0, "surface": None},
}

workloads.FAMILIES[NAME] = workloads.Family(
    NAME, "memory and per-step time of a scaled scene with and without the reductions",
    {**workloads._SIM, "S": workloads._S}, ("frame",),
    lambda p: 2 * workloads._sort_cost(p["N"]) + 100 * p["S"] ** 3, "everything")


class SceneCostWorkload(workloads.SimulationWorkload):
    """E steps a repetition (E = the surface period), timed as the mean per step."""

    def __init__(self, params: Mapping[str, Any], values: Mapping[str, Any]) -> None:
        from fluidbench.pipeline import Simulation

        values = dict(values)
        physics_only = "surface" in values and values.pop("surface") is None
        self.period = int(values.get("surface.every", 1))
        self.params = dict(params)
        scene = workloads.scaled_scene(params, values)
        if physics_only:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", QueryCoverageWarning)
                scene = Scene.from_dict({k: v for k, v in scene.raw.items() if k != "surface"},
                                        scene.source)
            self.params["S"] = ""
        self.scene = scene
        self.sim = Simulation(scene)

    def run(self) -> dict[str, float]:
        ms = workloads.wall_ms(lambda: self.sim.step(self.period))
        return {"frame": ms / self.period}

    def info(self) -> dict[str, Any]:
        return {"N": self.scene.n, "C": self.params["C"], "S": self.params["S"],
                "scene": self.params["scene"], "query": self.params["query"],
                "memory": sum(self.sim.memory().values())}


def _factory(values: dict[str, Any]) -> workloads.Factory:
    return lambda params: SceneCostWorkload(params, values)


for _variant, _values in VARIANTS.items():
    workloads.register(NAME, _variant)(_factory(_values))
