"""The variants beyond the report, and their two experiments' workloads.

Under the CSV's variant names (:mod:`fluidbench.bench.catalog` lists them): sorts ``bitonic``
(the report's), ``counting``, ``incremental`` with a ``-compute`` suffix for the compute-shader
backend; marching cubes ``compact``; field ``full`` and ``reuse``; whole frames ``best``
(compute backend, counting sort, compacted marching cubes) and ``best-reuse`` (the same with
field reuse).

Two workload families are new: ``coherent_sort`` (the sort stage of the steps of a running
simulation as the per-step displacement grows with dt: what an incremental sort exploits) and
``field_reuse`` (the field with reuse at a tolerance eps, its error against the full field).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from fluidbench import accuracy, gl, kernels, registry, tune
from fluidbench.bench.workloads import (
    _S,
    _SIM,
    Factory,
    Family,
    FrameWorkload,
    Param,
    SimulationWorkload,
    SurfaceWorkload,
    _sort_cost,
    scaled_scene,
)
from fluidbench.gl import GpuArray
from fluidbench.pipeline import Simulation
from fluidbench.stages.field import FieldCompute, FieldReuse, FieldReuseVertex

#: Field reuse's tolerance in the frame and field families, as a fraction of h (the scaled
#: scenes' h shrinks with N); the ``field_reuse`` experiment sweeps it.
REUSE_EPS_PER_H = 0.01


COHERENT_SORT = Family(
    "coherent_sort", "the sort stage (keys, sort, reorder) of the steps of a running simulation",
    {**_SIM, "dt_scale": Param("dt_scale", float, "time step as a multiple of the scene's dt",
                               0, 1000),
     "warm_steps": Param("warm_steps", int, "steps run (untimed) before the measured ones",
                         0, 100000),
     "warm_time": Param("warm_time", float, "simulated seconds (untimed, by the fastest "
                        "pipeline) the fluid runs before that", 0, 10)},
    # the progress bar's weight: the warm run counted as steps of about 1e-4 s
    ("sort",), lambda p: _sort_cost(p["N"]) * (1 + p["warm_steps"] + p.get("warm_time", 0) / 1e-4),
    "bitonic")

FIELD_REUSE = Family(
    "field_reuse", "the field with reuse at tolerance eps, and its error against the full field",
    {**_SIM, "S": _S, "eps_h": Param("eps_h", float, "reuse tolerance as a fraction of h",
                                     0, 1)},
    ("field",), lambda p: _sort_cost(p["N"]) + 60 * p["S"] ** 3, "full")


# --------------------------------------------------------------------------- sorts


#: States of scaled scenes run to a simulated time, by (scene, N, C, query, time): every
#: variant and dt of a sweep starts from the same fluid in motion, simulated once a process.
_WARM: dict[tuple[Any, ...], dict[str, np.ndarray]] = {}


def warm_state(params: Mapping[str, Any], time: float) -> dict[str, np.ndarray]:
    """The scaled scene's particles after ``time`` simulated seconds at its own dt, run by the
    fastest pipeline (counting sort, compute backend: the same physics to float32 rounding)
    without a surface; domain coordinates."""
    key = (params["scene"], int(params["N"]), int(params["C"]), params["query"], float(time))
    if key not in _WARM:
        scene = scaled_scene(params, {"grid.sort": "counting", "backend": "compute"})
        # a preparation, not the measured work: a record uploads the state it leaves
        with gl.unrecorded():
            sim = Simulation(scene.without_surface())
            try:
                sim.step(max(0, round(time / scene.sph.dt)))
                _WARM[key] = sim.state()
            finally:
                sim.release()
    return _WARM[key]


def coherent_dt(params: Mapping[str, Any]) -> float:
    """The coherent sort's time step: ``dt_scale`` times the scaled scene's."""
    return scaled_scene(params).sph.dt * float(params["dt_scale"])


class CoherentSortWorkload(SimulationWorkload):
    """Steps of a scaled scene at ``dt`` times its time step; only the sort stage is recorded.
    The fluid first runs ``warm_time`` simulated seconds at the scene's own dt (untimed, see
    :func:`warm_state`): a dam-break that has not started to fall moves no key between cells,
    whatever the dt.  Then ``warm_steps`` steps with the measured sort give it a previous
    order; each repetition is the next step, its keys in the order of the last sort.
    ``moved`` is the median of the keys the repetitions' sorts found changed."""

    def __init__(self, params: Mapping[str, Any], sort: str, backend: str) -> None:
        scene = scaled_scene(params, {"grid.sort": sort, "backend": backend,
                                      "sph.dt": coherent_dt(params)})
        warm_time = float(params.get("warm_time", 0.0))
        if warm_time > 0.0:
            state = warm_state(params, warm_time)
            scene = accuracy.scene_at(scene, state["position"], state["velocity"])
        super().__init__(params, scene=scene)
        self.sim.step(int(params["warm_steps"]))
        self.moved: list[int] = []

    def run(self) -> dict[str, float]:
        self.sim.step(1)
        timings = {"sort": self.sim.timings["sort"]}
        if hasattr(self.sim.sorter, "moved"):
            self.moved.append(self.sim.sorter.moved)  # a read-back, after the timed step
        return timings

    def info(self) -> dict[str, Any]:
        sorter = self.sim.sorter
        return {**super().info(), "dt": self.scene.sph.dt, "passes": sorter.passes,
                "moved": int(np.median(self.moved)) if self.moved else ""}


def coherent_sort(sort: str, backend: str = "vertex") -> Factory:
    return lambda params: CoherentSortWorkload(params, sort, backend)


# --------------------------------------------------------------------------- field reuse


def mesh_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two meshes' vertex sets (0 when both empty)."""
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else float("inf")
    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


#: Field reuse's forms by variant: vertex passes and the rasteriser's scatter (WebGL2's),
#: compute kernels over GPU-built lists with indirect dispatch.
REUSE_FORMS = {"reuse": FieldReuseVertex, "reuse-compute": FieldReuse}


class FieldReuseWorkload(SurfaceWorkload):
    """The field of a stepped scene with reuse at eps * h (``reuse``: in vertex passes;
    ``reuse-compute``: compute kernels) or in full (``full``: the scene's field pass).
    After each timed evaluation the full field of the same state is computed untimed; the
    largest |delta phi| over the repetitions and the last meshes' distance are recorded."""

    def __init__(self, params: Mapping[str, Any], form: str | None) -> None:
        super().__init__(params, None, "field")
        defines = kernels.shader_defines(self.scene)
        eps = float(params["eps_h"]) * self.scene.sph.smoothing_length
        if form is not None:
            self.surface.field_stage.release()
            self.surface.field_stage = REUSE_FORMS[form](self.scene, defines, eps=eps)
        self.full = FieldCompute(self.scene, defines)
        # the full field of the same state, into an array of its own
        with gl.unrecorded():  # the reference's own array: the page never makes it
            self.full_state = dataclasses.replace(self.sim.gpu,
                                                  field=GpuArray(self.sim.gpu.grid.n, 4))
        self.dphi = 0.0
        self.eps = eps

    def run(self) -> dict[str, float]:
        timings = super().run()
        with gl.unrecorded():  # the error's reference, not the measured work (compute)
            self.full.run(self.full_state)
        delta = self.sim.gpu.field.read()[:, 0] - self.full_state.field.read()[:, 0]
        self.dphi = max(self.dphi, float(np.abs(delta).max()))
        return timings

    def info(self) -> dict[str, Any]:
        surface, gpu = self.surface, self.sim.gpu
        mesher = registry.mesher("compact", closed=True)
        try:
            got = mesher.capture(gpu.field, gpu.grid, surface.iso)
            want = mesher.capture(self.full_state.field, gpu.grid, surface.iso)
        finally:
            mesher.release()
        stage = surface.field_stage
        reused = isinstance(stage, tuple(REUSE_FORMS.values()))
        return {**super().info(), "eps": self.eps if reused else "", "dphi": self.dphi,
                "updated": stage.updated if reused else gpu.grid.n,
                "mesh_distance": mesh_distance(got.vertices, want.vertices)}

    def close(self) -> None:
        self.full_state.field.release()
        super().close()


def _reuse_values(params: Mapping[str, Any]) -> dict[str, Any]:
    h = scaled_scene(params).sph.smoothing_length
    return {"surface.reuse": REUSE_EPS_PER_H * h}


def reused_field() -> Factory:
    """The field family's ``reuse``: the field with reuse at REUSE_EPS_PER_H * h."""
    return lambda params: SurfaceWorkload(params, _reuse_values(params), "field")


class BestFrameWorkload(FrameWorkload):
    """Whole frames of the ``best`` pipeline on this device (:func:`fluidbench.tune.best`:
    the tuned choice, else the default), or of the ``choice`` given with its ``source`` (a
    browser's own tuning); ``config`` says which, and where it came from."""

    def __init__(self, params: Mapping[str, Any], reuse: bool,
                 choice: Mapping[str, str] | None = None, source: str = "") -> None:
        if choice is None:
            choice, source = tune.best()
        self.choice, self.source = dict(choice), source
        super().__init__(params, {**choice, **(_reuse_values(params) if reuse else {})})

    def info(self) -> dict[str, Any]:
        return {**super().info(), "config": f"{self.source}: {tune.describe(self.choice)}"}


def best_frame(reuse: bool = False) -> Factory:
    """Whole frames of the best pipeline on this device, with field reuse when ``reuse``."""
    return lambda params: BestFrameWorkload(params, reuse)


def field_reuse(form: str | None) -> Factory:
    """``form``: a variant of :data:`REUSE_FORMS`, or None for the full field."""
    return lambda params: FieldReuseWorkload(params, form)
