"""scikit-image's ``measure.marching_cubes``, both of its methods, on the shared field."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from fluidbench.bench.peers.work import mesh_metrics, mesh_work


class SkimageMarchingCubes:
    def __init__(self, params: Mapping[str, Any], method: str) -> None:
        import skimage
        from skimage.measure import marching_cubes

        self.version, self.extract, self.method = skimage.__version__, marching_cubes, method
        self.work = mesh_work(int(params["S"]), int(params.get("seed", 0)))
        self.mesh: tuple[Any, Any] | None = None

    def setup(self) -> None:
        self.mesh = None

    def run(self) -> dict[str, float]:
        w = self.work
        start = time.perf_counter()
        vertices, faces, _, _ = self.extract(w.field, w.iso, spacing=(w.spacing,) * 3,
                                             method=self.method)
        ms = (time.perf_counter() - start) * 1e3
        self.mesh = (vertices, faces)
        return {"mesh": ms}

    def info(self) -> dict[str, Any]:
        return {"S": self.work.samples, "renderer": f"scikit-image {self.version}",
                "threads": 1, **mesh_metrics(*self.mesh)}


PEERS = {
    "skimage-lewiner": lambda params: SkimageMarchingCubes(params, "lewiner"),
    "skimage-lorensen": lambda params: SkimageMarchingCubes(params, "lorensen"),
}
