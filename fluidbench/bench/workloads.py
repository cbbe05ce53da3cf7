"""How each stage is timed from the library: the workload protocol, the sweep parameters, the
report's six workload families and the workloads they time.

A workload family (``sort``, ``index``, ``update``, ``field``, ``mesh``, ``frame``) declares its
parameters and the stages it times; each of its variants is a factory from a sweep point's
parameters to a :class:`Workload`.  Which variants a family has is declared in one place,
:mod:`fluidbench.bench.catalog`; a new implementation of a stage joins an experiment by a line
there (a factory under a new variant name) and is then chosen with ``fluidbench run sorting
--variants bitonic,counting``.

GPU objects are built once per point; a repetition's :meth:`Workload.setup` makes fresh inputs
(untimed) where reusing them would flatter a method, and :meth:`Workload.run` times only the
passes, with :class:`fluidbench.gl.StageTimer`.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fluidbench import gl, registry
from fluidbench.errors import InputError, PointError, SceneError
from fluidbench.gl import GpuArray, PingPong, StageTimer
from fluidbench.grid import GridSpec, neighbours_seen, query_pairs
from fluidbench.limits import MAX_CELLS, MAX_SAMPLES
from fluidbench.pipeline import Simulation
from fluidbench.scene import QueryCoverageWarning, Scene, shipped_scenes
from fluidbench.stages import State
from fluidbench.stages.index import CellStart
from fluidbench.stages.sort import CountingSort, next_pow2, pairs_for


class Workload(Protocol):
    def setup(self) -> None:
        """Fresh inputs for the next repetition (not timed)."""

    def run(self) -> dict[str, float]:
        """One repetition: milliseconds per timed stage."""

    def info(self) -> dict[str, Any]:
        """Columns that describe the point as measured (actual N, triangles, passes, ...)."""

    def close(self) -> None:
        """Release the GPU objects."""


Factory = Callable[[Mapping[str, Any]], Workload]


@dataclass(frozen=True)
class Param:
    """A sweep parameter: its type, its allowed range and what it means."""

    name: str
    kind: type
    help: str
    minimum: int | None = None
    maximum: int | None = None
    choices: Callable[[], list[str]] | None = None
    #: what else a string may be besides ``choices`` (its description, and the test)
    otherwise: tuple[str, Callable[[str], bool]] | None = None
    #: a check of the value beyond its kind and range (raising InputError), before any point
    check: Callable[[Any, str], None] | None = None

    def parse(self, value: Any, experiment: str) -> Any:
        where = f"{experiment}: parameter {self.name}"
        if self.kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"{where} must be an integer, got {value!r}")
            if (self.minimum is not None and value < self.minimum) or (
                    self.maximum is not None and value > self.maximum):
                raise InputError(f"{where} = {value} is out of range: must be in "
                                 f"{self.minimum}..{self.maximum}")
        elif self.kind is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"{where} must be a number, got {value!r}")
            value = float(value)
            if (self.minimum is not None and value < self.minimum) or (
                    self.maximum is not None and value > self.maximum):
                raise InputError(f"{where} = {value} is out of range: must be in "
                                 f"{self.minimum}..{self.maximum}")
        elif self.kind is str:
            value = str(value)
            if (self.choices is not None and value not in self.choices()
                    and not (self.otherwise and self.otherwise[1](value))):
                also = f", or {self.otherwise[0]}" if self.otherwise else ""
                raise InputError(f"{where} = {value!r} is not one of "
                                 f"{', '.join(self.choices())}{also}")
        if self.check is not None:
            self.check(value, where)
        return value


@dataclass
class Family:
    name: str
    help: str
    params: dict[str, Param]
    stages: tuple[str, ...]
    cost: Callable[[Mapping[str, Any]], float]
    default_variant: str
    variants: dict[str, Factory] = field(default_factory=dict)


def _sort_cost(n: int) -> float:
    size = next_pow2(n)
    return size * math.log2(max(size, 2)) ** 2


_N = Param("N", int, "number of particles (a scaled scene gets about N)", 2, 1 << 26)
_C = Param("C", int, "space cells per axis (C^3 cells)", 1, MAX_CELLS)
_S = Param("S", int, "scalar-field samples per axis (S^3 samples)", 2, MAX_SAMPLES)


@functools.lru_cache(maxsize=64)
def _scene_problem(path: str, stamp: float) -> str | None:
    """What keeps the scene file at ``path`` (as of its mtime ``stamp``) from a sweep: its
    validation's message, or that it cannot be scaled; None if it can run."""
    try:
        with warnings.catch_warnings():  # the run itself says them, once a point
            warnings.simplefilter("ignore")
            scene = Scene.load(path)
    except SceneError as exc:
        return str(exc)
    if scene.raw.get("particles"):
        return (f"{path} places particles one by one ([[particles]]); only [[fluid]] boxes "
                "can be scaled to N")
    return None


def _check_scene(value: str, where: str) -> None:
    """A scene file given to a sweep, read and validated before its first point: a scene
    that cannot run is bad input (one line, exit 2), not a sweep of rows without a time."""
    if value in shipped_scenes():
        return
    problem = _scene_problem(value, Path(value).stat().st_mtime)
    if problem is not None:
        raise InputError(f"{where} = {value!r}: {problem}")


_SCENE = Param("scene", str, "shipped scene, or a scene .toml file of [[fluid]] boxes, scaled "
               "to N (spacing, h and dt shrink together)", choices=shipped_scenes,
               otherwise=("a scene .toml file", lambda v: v.endswith(".toml")
                          and Path(v).is_file()), check=_check_scene)
_QUERY = Param("query", str, "neighbourhood query: the report's corner8 or cell27",
               choices=lambda: ["corner8", "cell27"])
_C_SIM = Param("C", int, "space cells per axis (C^3 cells); 0 keeps the scene's own grid "
               "scaled with N", 0, MAX_CELLS)
_SIM = {"scene": _SCENE, "N": _N, "C": _C_SIM, "query": _QUERY}

SORT = Family("sort", "the sort network alone on N (cell key, slot) pairs, keys drawn at "
              "random from C^3 cells anew every repetition", {"N": _N, "C": _C},
              ("sort",), lambda p: _sort_cost(p["N"]), "bitonic")
INDEX = Family("index", "the sort, then the cell-start index (C^3 binary searches), of N "
               "random cell keys drawn anew every repetition",
               {"N": _N, "C": _C}, ("sort", "index"),
               lambda p: _sort_cost(p["N"]) + p["C"] ** 3 * math.log2(p["N"]), "binary-search")
UPDATE = Family("update", "simulation steps of a shipped scene scaled to N particles "
                "(h, spacing and dt shrink together), each repetition the next step",
                dict(_SIM), ("sort", "index", "density", "force"),
                lambda p: _sort_cost(p["N"]) + 50 * p["N"], "vertex")
FIELD = Family("field", "the S^3-sample scalar field of a scaled scene, "
               "recomputed after a step every repetition",
               {**_SIM, "S": _S}, ("field",),
               lambda p: _sort_cost(p["N"]) + 30 * p["S"] ** 3, "full")
MESH = Family("mesh", "marching cubes, drawn through the rasteriser, "
              "of the field of a scaled scene, a new field every repetition",
              {**_SIM, "S": _S}, ("mesh",),
              lambda p: _sort_cost(p["N"]) + 40 * p["S"] ** 3, "classic")
FRAME = Family("frame", "whole frames of a scaled scene: step, field, "
               "mesh and render, each stage and the whole frame timed",
               {**_SIM, "S": _S}, ("sort", "index", "density", "force", "field", "mesh",
                                   "render", "frame"),
               lambda p: 2 * _sort_cost(p["N"]) + 100 * p["S"] ** 3, "report")


def _timer() -> StageTimer:
    timer = StageTimer()
    timer.enabled = True
    return timer


# --------------------------------------------------------------------------- sort and index


def random_keys(rng: np.random.Generator, n: int, cells: int) -> np.ndarray:
    """Cell keys of N particles spread uniformly over C^3 cells (no coherence to exploit)."""
    return rng.integers(0, cells**3, n, dtype=np.int64)


class SortWorkload:
    """A sort of N (cell key, slot) pairs; new random keys every repetition."""

    index = False  # the sort alone: a cell-start index only where the sort writes one

    def __init__(self, params: Mapping[str, Any], sort: str = "bitonic",
                 backend: str = "vertex") -> None:
        self.n, self.cells = int(params["N"]), int(params["C"])
        keys = self.cells**3
        sort_class = registry.sort_class(sort, backend)
        self.sorter = (sort_class(keys=keys) if sort_class is CountingSort else sort_class())
        start = self.index or self.sorter.writes_cell_start
        self.state = State(n=self.n, pairs=PingPong.like(next_pow2(self.n), 2, "u4"),
                           cell_start=GpuArray(keys + 1, 1, "i4") if start else None)
        self.rng = np.random.default_rng()

    def setup(self) -> None:
        pairs = pairs_for(random_keys(self.rng, self.n, self.cells))
        self.state.pairs.front.upload_random_pairs(pairs, self.n, self.cells**3)

    def run(self) -> dict[str, float]:
        timer = _timer()
        with timer.stage("sort"):
            self.sorter.run(self.state)
        return timer.ms

    def info(self) -> dict[str, Any]:
        return {"N": self.n, "C": self.cells, "passes": getattr(self.sorter, "passes", "")}

    def close(self) -> None:
        self.sorter.release()
        self.state.release()


class IndexWorkload(SortWorkload):
    """The spatial data structure: sort, then the cell-start index (C^3 binary searches)."""

    index = True

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        self.cell_start = CellStart()

    def run(self) -> dict[str, float]:
        timer = _timer()
        with timer.stage("sort"):
            self.sorter.run(self.state)
        with timer.stage("index"):
            self.cell_start.run(self.state)
        return timer.ms


def random_sort(method: str = "bitonic", backend: str = "vertex") -> Factory:
    """A sort of random keys every repetition, by ``method`` on ``backend``."""
    return lambda params: SortWorkload(params, method, backend)


def binary_search_index() -> Factory:
    """The report's index: the bitonic sort, then the cell-start binary searches."""
    return IndexWorkload


# --------------------------------------------------------------------------- simulation


def scaled_scene(params: Mapping[str, Any], values: Mapping[str, Any] | None = None) -> Scene:
    """The shipped scene with about N particles and C cells per axis (and S samples).

    The query is chosen per point; its coverage warning is the report's trade, measured
    here as the ``coverage`` column rather than printed once per point.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        changes: dict[str, Any] = {"grid.query": params["query"]}
        if params["C"]:
            changes["grid.cells"] = int(params["C"])
        if "S" in params:
            changes["surface.samples"] = int(params["S"])
        changes.update(values or {})
        try:
            return Scene.load(params["scene"]).scaled(int(params["N"])).with_values(changes)
        except SceneError as exc:
            raise PointError(f"parameters {dict(params)}: {exc}") from exc


def query_coverage(scene: Scene, sample: int = 1024, seed: int = 0) -> float:
    """Share of the true neighbour pairs (|x_i - x_j| < h) that the scene's query visits,
    over a fixed random sample of particles: the accuracy the report trades for speed."""
    spec = GridSpec.of(scene)
    h = scene.sph.smoothing_length
    local = scene.positions - scene.domain.lo
    rng = np.random.default_rng(seed)
    points = local[rng.choice(len(local), min(sample, len(local)), replace=False)]

    def within(i: np.ndarray, j: np.ndarray) -> int:
        d = points[i] - local[j]
        return int(np.count_nonzero(np.einsum("ij,ij->i", d, d) < h * h))

    seen = within(*query_pairs(spec, points, local))
    true = within(*query_pairs(spec, points, local, radius=h))
    return seen / true if true else 1.0


def point_columns(params: Mapping[str, Any], scene: Scene) -> dict[str, Any]:
    """The columns that describe a simulation point before it runs (its rows' from this
    harness and from the browser alike): the actual N, the sweep's C, S, scene and query, h,
    the neighbours a particle's density sum sees (over a fixed sample of the initial
    particles) and the query's coverage."""
    local = scene.positions - scene.domain.lo
    columns = {"N": scene.n, "C": params["C"], "scene": params["scene"],
               "query": params["query"], "h": scene.sph.smoothing_length,
               "neighbours": round(neighbours_seen(scene, local, complete=False), 3),
               "coverage": round(query_coverage(scene), 5)}
    if "S" in params:
        columns["S"] = params["S"]
    return columns


class SimulationWorkload:
    """Whole steps of a scaled scene; each repetition is the next step, so the particles have
    moved and nothing computed for the previous one can be reused for free."""

    #: Steps between surface evaluations inside a step; 0: the steps leave the surface out
    #: (only the particle update is measured) and :meth:`run` decides.
    surface_every = 0

    def __init__(self, params: Mapping[str, Any], values: Mapping[str, Any] | None = None,
                 scene: Scene | None = None) -> None:
        """``scene``, when given, replaces the scaled scene of ``params`` and ``values``."""
        self.params = dict(params)
        self.scene = scene if scene is not None else scaled_scene(params, values)
        self.sim = Simulation(self.scene)
        if self.sim.surface is not None:
            self.sim.surface.every = self.surface_every

    def setup(self) -> None:
        """The step itself supplies fresh positions."""

    def run(self) -> dict[str, float]:
        self.sim.step(1)
        return self.sim.timings

    def info(self) -> dict[str, Any]:
        self.sim.check()  # no row of a run past the CFL bound
        return point_columns(self.params, self.scene)

    def close(self) -> None:
        self.sim.release()


class SurfaceWorkload(SimulationWorkload):
    """One surface stage (``field`` or ``mesh``) of a scaled scene with a ``[surface]`` table.

    A repetition first steps the simulation and rebuilds the index and densities (not timed)
    so the field is computed for particles that have moved, as in a running simulation; a mesh
    repetition also computes that field untimed.  Only the named stage is timed.
    """

    def __init__(self, params: Mapping[str, Any], values: Mapping[str, Any] | None,
                 stage: str) -> None:
        super().__init__(params, values)
        if self.sim.surface is None:
            raise InputError(f"scene {params['scene']}: has no [surface] table to time "
                             f"the {stage} stage on")
        self.surface = self.sim.surface
        self.stage = stage

    def setup(self) -> None:
        self.sim.step(1)
        self.sim.bin()
        self.sim.update_density()
        if self.stage == "mesh":
            self.surface.run_field(self.sim.gpu)

    def run(self) -> dict[str, float]:
        timer = _timer()
        with timer.stage(self.stage):
            if self.stage == "field":
                self.surface.run_field(self.sim.gpu)
            else:
                self.surface.run_mesh(self.sim.gpu)
        return timer.ms

    def info(self) -> dict[str, Any]:
        info = super().info()
        if self.stage == "mesh":
            info["triangles"] = self.sim.mesh().n_triangles
        return info


class FrameWorkload(SimulationWorkload):
    """Whole frames: a step with the surface inside it (field, mesh, render), every stage timed
    and the whole frame by the wall clock around it."""

    surface_every = 1

    def run(self) -> dict[str, float]:
        frame = wall_ms(lambda: self.sim.step(1))
        return {**self.sim.timings, "frame": frame}

    def info(self) -> dict[str, Any]:
        return {**super().info(),
                "triangles": self.sim.mesh().n_triangles if self.sim.surface else ""}


def scene_with(family: str, values: Mapping[str, Any] | None = None) -> Factory:
    """A variant of a simulation family that is the same scene with some keys changed
    (``{"backend": "compute"}``, ``{"grid.sort": "counting"}``, ``{"surface.method": ...}``)."""
    factories: dict[str, Factory] = {
        "update": lambda params: SimulationWorkload(params, values),
        "field": lambda params: SurfaceWorkload(params, values, "field"),
        "mesh": lambda params: SurfaceWorkload(params, values, "mesh"),
        "frame": lambda params: FrameWorkload(params, values),
    }
    return factories[family]


def wall_ms(fn: Callable[[], None]) -> float:
    """Wall clock around ``fn`` bracketed by ``ctx.finish()`` (the whole-frame clock)."""
    ctx = gl.context()
    ctx.finish()
    start = time.perf_counter()
    fn()
    ctx.finish()
    return (time.perf_counter() - start) * 1e3

