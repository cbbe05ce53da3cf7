"""PyMCubes (``mcubes.marching_cubes``), a C++ marching cubes with a NumPy interface."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from fluidbench.bench.peers.work import mesh_metrics, mesh_work


class PyMCubes:
    def __init__(self, params: Mapping[str, Any]) -> None:
        import mcubes

        self.extract = mcubes.marching_cubes
        self.work = mesh_work(int(params["S"]), int(params.get("seed", 0)))
        self.mesh: tuple[Any, Any] | None = None

    def setup(self) -> None:
        self.mesh = None

    def run(self) -> dict[str, float]:
        w = self.work
        start = time.perf_counter()
        vertices, faces = self.extract(w.field, w.iso)
        ms = (time.perf_counter() - start) * 1e3
        # PyMCubes returns sample-index coordinates; scale (untimed) to the unit cube.
        self.mesh = (vertices * w.spacing, faces)
        return {"mesh": ms}

    def info(self) -> dict[str, Any]:
        from importlib.metadata import version

        return {"S": self.work.samples, "renderer": f"PyMCubes {version('pymcubes')}",
                "threads": 1, **mesh_metrics(*self.mesh)}


PEERS = {"pymcubes": PyMCubes}
