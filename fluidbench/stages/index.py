"""Stage 3: the cell-start index (report section 2.1).

One invocation per cell key, each a binary search of the sorted keys; a cell's particles are
``cell_start[c] .. cell_start[c + 1]``.  The reference is ``np.searchsorted``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fluidbench.gl import GpuArray, Kernel, Pass, PingPong
from fluidbench.grid import cell_start as cell_start_reference
from fluidbench.stages import State
from fluidbench.stages.sort import pairs_for

if TYPE_CHECKING:
    from fluidbench.scene import Scene

__all__ = ["CellStart", "CellStartCompute", "CellStartOfSort", "cell_start_reference",
           "gpu_cell_start"]


class CellStart:
    """``state.cell_start`` (one entry per key, plus one which comes out as N) from
    ``state.pairs``, by binary searches; a vertex pass, or with ``kernel`` its compute twin
    (the compute backend)."""

    kernel = False

    def __init__(self, scene: Scene | None = None, defines: object = None) -> None:
        self.program = Kernel("cell_start") if self.kernel else Pass("cell_start")

    def run(self, state: State) -> None:
        start = state.cell_start
        self.program.run(start.n, {"u_pairs": state.pairs.front, "cell_start": start},
                         u_count=state.n, u_keys=start.n)
        if self.kernel:
            start.sync()

    def release(self) -> None:
        """A pass holds no buffers."""


class CellStartCompute(CellStart):
    kernel = True


class CellStartOfSort:
    """The index after a sort that wrote it (the counting sort's scan is the index): what is
    left is its texture copy."""

    def __init__(self, scene: Scene | None = None, defines: object = None) -> None:
        pass

    def run(self, state: State) -> None:
        state.cell_start.sync()

    def release(self) -> None:
        """It holds nothing."""


def gpu_cell_start(sorted_keys: np.ndarray, n_keys: int, backend: str = "vertex") -> np.ndarray:
    """Run the index pass alone on already sorted keys (for tests and benchmarks)."""
    host = pairs_for(sorted_keys)
    state = State(n=len(sorted_keys), pairs=PingPong.like(len(host), 2, "u4"),
                  cell_start=GpuArray(n_keys + 1, 1, "i4"))
    try:
        state.pairs.front.upload(host)
        stage = CellStartCompute() if backend == "compute" else CellStart()
        stage.run(state)
        return state.cell_start.read().astype(np.int64)
    finally:
        state.pairs.release()
        state.cell_start.release()
