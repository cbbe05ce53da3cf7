"""The neighbour grid as NumPy and scipy users build it: an argsort grid and a k-d tree.

``numpy-argsort`` does what fluidbench's sort and index stages do, on the CPU: cell keys, a
stable argsort, the particles gathered into key order and ``cell_start`` by ``searchsorted``.
``scipy-ckdtree`` builds ``cKDTree`` (the usual answer to "find my neighbours"); its build is
the comparable cost, queries come later in both.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from fluidbench.bench.peers.work import grid_keys, grid_work


class ArgsortGrid:
    def __init__(self, params: Mapping[str, Any]) -> None:
        self.work = grid_work(int(params["N"]), int(params.get("seed", 0)))
        self.cell_start = np.empty(0)
        self.sorted_positions = np.empty(0)

    def setup(self) -> None:
        """The input is the same shuffled array every repetition; nothing is cached."""

    def run(self) -> dict[str, float]:
        w = self.work
        start = time.perf_counter()
        keys = grid_keys(w.positions, w.cells)
        order = np.argsort(keys, kind="stable")
        self.sorted_positions = w.positions[order]
        self.cell_start = np.searchsorted(keys[order], np.arange(w.cells**3 + 1))
        return {"grid": (time.perf_counter() - start) * 1e3}

    def info(self) -> dict[str, Any]:
        return {"N": self.work.n, "C": self.work.cells, "renderer": f"NumPy {np.__version__}",
                "threads": 1, "occupied": int(np.count_nonzero(np.diff(self.cell_start)))}


class KDTreeBuild:
    def __init__(self, params: Mapping[str, Any]) -> None:
        from scipy import __version__
        from scipy.spatial import cKDTree

        self.version, self.tree_type = __version__, cKDTree
        self.work = grid_work(int(params["N"]), int(params.get("seed", 0)))
        self.tree = None

    def setup(self) -> None:
        self.tree = None

    def run(self) -> dict[str, float]:
        start = time.perf_counter()
        self.tree = self.tree_type(self.work.positions)
        return {"grid": (time.perf_counter() - start) * 1e3}

    def info(self) -> dict[str, Any]:
        return {"N": self.work.n, "C": self.work.cells, "renderer": f"scipy {self.version}",
                "threads": 1}


PEERS = {"numpy-argsort": ArgsortGrid, "scipy-ckdtree": KDTreeBuild}
