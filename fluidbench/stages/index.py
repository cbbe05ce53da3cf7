"""Stage 3: the cell-start index (report section 2.1).

One invocation per cell key, each a binary search of the sorted keys; a cell's particles are
``cell_start[c] .. cell_start[c + 1]``.  The reference is ``np.searchsorted``.
"""

from __future__ import annotations

import numpy as np

from fluidbench.gl import GpuArray, Kernel, Pass
from fluidbench.grid import cell_start as cell_start_reference
from fluidbench.stages.sort import pairs_for

__all__ = ["CellStart", "CellStartCompute", "cell_start_reference", "gpu_cell_start"]


class CellStart:
    def __init__(self) -> None:
        self.pass_ = Pass("cell_start", None, ["v_start"])

    def run(self, pairs: GpuArray, cell_start: GpuArray, n: int) -> None:
        """``cell_start`` has one entry per key plus one (which comes out as n)."""
        self.pass_.run(cell_start.n, cell_start, {"u_pairs": pairs}, u_count=n)


class CellStartCompute:
    """The same binary searches as a compute kernel (the compute backend)."""

    def __init__(self) -> None:
        self.kernel = Kernel("cell_start")

    def run(self, pairs: GpuArray, cell_start: GpuArray, n: int) -> None:
        self.kernel.run(cell_start.n, {0: pairs, 1: cell_start}, u_count=n, u_keys=cell_start.n)
        cell_start.sync()


def gpu_cell_start(sorted_keys: np.ndarray, n_keys: int, backend: str = "vertex") -> np.ndarray:
    """Run the index pass alone on already sorted keys (for tests and benchmarks)."""
    host = pairs_for(sorted_keys)
    pairs = GpuArray(len(host), 2, "u4")
    out = GpuArray(n_keys + 1, 1, "i4")
    try:
        pairs.upload(host)
        stage = CellStartCompute() if backend == "compute" else CellStart()
        stage.run(pairs, out, len(sorted_keys))
        return out.read().astype(np.int64)
    finally:
        pairs.release()
        out.release()
