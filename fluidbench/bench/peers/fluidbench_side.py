"""fluidbench's side of the comparison, in a subprocess of its own like every peer.

``grid``  the spatial data structure of one step (:meth:`Simulation.bin`: cell keys, sort,
          reorder, cell_start) over the shared points, one variant per sort in ``SORTS``.  Every
          repetition starts from the same shuffled input, as the peers' do, so the incremental
          sort has no previous order to repair here (it is measured where it has one, in the
          ``step`` work).
``step``  one whole step of the scaled dam-break: ``report`` is the scene as shipped (the
          report's bitonic sort, corner8 query, vertex shaders and transform feedback); ``best``
          is the fastest combination this checkout offers that sees every neighbour (see
          :func:`best_values`).
``mesh``  each marching-cubes form on the shared field; triangles and area come from a
          capture of the same form.  ``compact`` is timed extracting its indexed mesh into GPU
          buffers (``generate``, finished; no draw, no read-back): the work the peers do, which
          return vertices and triangles in memory.  Its time drawn into a 640x480 frame (the
          report's stage) is recorded beside it as ``drawn_ms``.  ``classic`` and ``geometry``
          have no such form (their triangles exist only on the way to the rasteriser) and are
          timed drawn, as the report's stage.  Every form takes phi alone, the input the peers
          take, and computes its normals by central differences where it makes a vertex (VTK's
          row computes none; skimage's computes them from the same differences); the row's
          ``field`` says so.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from fluidbench.bench.peers.work import grid_work, mesh_metrics, mesh_work
from fluidbench.bench.peers.work import step_scene as shared_step_scene
from fluidbench.grid import neighbours_seen


def _renderer() -> dict[str, Any]:
    from fluidbench import gl

    return {"renderer": gl.renderer(), "clock": gl.clock_kind(),
            "threads": int(os.environ.get("LP_NUM_THREADS", os.cpu_count() or 1))}


def _wall_ms(fn: Any) -> float:
    from fluidbench.bench.workloads import wall_ms

    return wall_ms(fn)


# --------------------------------------------------------------------------- grid


def grid_scene(n: int, sort: str, seed: int = 0):  # -> Scene
    """The shared grid points as a scene: unit cube, C^3 cells of size h, the given sort."""
    from fluidbench.scene import Scene

    work = grid_work(n, seed)
    h = work.h
    raw = {"name": f"peers-grid-{n}",
           "domain": {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]},
           "sph": {"smoothing_length": h, "dt": 1e-4},
           "grid": {"cells": work.cells, "query": "cell27", "sort": sort},
           "particles": [{"position": work.positions.astype(np.float64), "spacing": h / 2}]}
    return Scene.from_dict(raw, source="peers grid")


class GridBuild:
    def __init__(self, params: Mapping[str, Any], sort: str) -> None:
        from fluidbench.pipeline import Simulation

        self.scene = grid_scene(int(params["N"]), sort, int(params.get("seed", 0)))
        self.make = Simulation
        self.sim = None

    def setup(self) -> None:
        """A fresh simulation: the shuffled input again, and no order left from the last sort."""
        if self.sim is not None:
            self.sim.release()
        self.sim = self.make(self.scene)

    def run(self) -> dict[str, float]:
        return {"grid": _wall_ms(self.sim.bin)}

    def info(self) -> dict[str, Any]:
        cells = int(self.scene.grid.cells[0])
        return {"N": self.scene.n, "C": cells, "h": self.scene.sph.smoothing_length,
                "passes": getattr(self.sim.sorter, "passes", ""), **_renderer()}


# --------------------------------------------------------------------------- step


def best_values() -> dict[str, Any]:
    """The fastest step on this device (:func:`fluidbench.tune.best`: the tuned sort and
    backend, else the counting sort on the compute-shader backend), and the cell27 query
    (every neighbour within h, as the peers see)."""
    from fluidbench import tune

    choice, _ = tune.best()
    step = {k: v for k, v in choice.items()
            if k in ("grid.sort", "grid.backend", "backend", "grid.keys")}
    return {"grid.query": "cell27", **step}


class SimulationStep:
    def __init__(self, params: Mapping[str, Any], best: bool) -> None:
        from fluidbench.pipeline import Simulation

        self.values = best_values() if best else {}
        self.scene = shared_step_scene(int(params["N"]), self.values)
        self.sim = Simulation(self.scene)

    def setup(self) -> None:
        """The next step starts from the state the previous one left."""

    def run(self) -> dict[str, float]:
        return {"step": _wall_ms(lambda: self.sim.step(1))}

    def info(self) -> dict[str, Any]:
        local = self.sim.state()["position"].astype(np.float64) - self.scene.domain.lo
        if not np.all(np.isfinite(local)):
            raise FloatingPointError("fluidbench step produced non-finite positions")
        config = " ".join(f"{k.split('.')[-1]}={v}" for k, v in self.values.items())
        return {"N": self.scene.n, "C": int(self.scene.grid.cells[0]),
                "h": self.scene.sph.smoothing_length, "query": self.scene.grid.query,
                "neighbours": round(neighbours_seen(self.scene, local, complete=False), 3),
                "config": config or "as shipped", **_renderer()}


# --------------------------------------------------------------------------- mesh


class MarchingCubesForm:
    def __init__(self, params: Mapping[str, Any], method: str) -> None:
        from fluidbench import registry
        from fluidbench.stages.field import SampleGrid
        from fluidbench.stages.mesh import upload_field
        from fluidbench.stages.render import Frame

        self.work = w = mesh_work(int(params["S"]), int(params.get("seed", 0)))
        self.grid = SampleGrid.from_bounds((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), w.samples)
        # phi alone, node x fastest (the stages' linear order, and VTK's)
        self.field = upload_field(np.ravel(w.field, order="F"), self.grid)
        self.mesher = registry.mesher(method)
        self.frame = Frame((640, 480))

    def setup(self) -> None:
        """The field is an input, unchanged between repetitions, as the peers' is."""

    def _drawn(self) -> None:
        from fluidbench.stages.mesh import draw_surface

        draw_surface(self.mesher, self.field, self.grid, self.work.iso, self.frame)

    def _timed(self) -> Any:
        """What the mesh row times: the extraction alone where the form has one."""
        generate = getattr(self.mesher, "generate", None)
        if generate is None:
            return self._drawn
        return lambda: generate(self.field, self.grid, self.work.iso)

    def run(self) -> dict[str, float]:
        return {"mesh": _wall_ms(self._timed())}

    def info(self) -> dict[str, Any]:
        mesh = self.mesher.capture(self.field, self.grid, self.work.iso)
        extra: dict[str, Any] = {}
        if hasattr(self.mesher, "generate"):
            self._drawn()  # warm-up
            drawn = sorted(_wall_ms(self._drawn) for _ in range(3))
            extra = {"timed": "generate", "drawn_ms": round(drawn[1], 2)}
        return {"S": self.work.samples, **mesh_metrics(mesh.vertices, mesh.faces),
                "field": "phi alone, normals by central differences", **extra, **_renderer()}


PEERS: dict[str, Any] = {
    "fluidbench-report": lambda params: SimulationStep(params, best=False),
    "fluidbench-best": lambda params: SimulationStep(params, best=True),
}


def _register() -> None:
    from fluidbench.registry import MESH_METHODS, SORTS

    for sort in SORTS:
        PEERS[f"fluidbench-{sort}"] = lambda params, sort=sort: GridBuild(params, sort)
    for method in MESH_METHODS:
        PEERS[f"fluidbench-{method}"] = lambda params, m=method: MarchingCubesForm(params, m)


_register()
