"""The pipeline's stages in order (report chapter 2): sort (cell keys, bitonic sort, reorder),
index (cell start), density, force (and integrate), field, mesh, render.

Every stage has one shape (:class:`Stage`): it is built from the scene (and its shader
defines) and its ``run`` reads and writes named arrays of one :class:`State`, the GPU state of a
frame; the variants of a stage are implementations of the same shape, chosen by name
(:mod:`fluidbench.registry`).  Each module holds the GPU stages and their float64 NumPy
reference side by side.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from fluidbench.gl import GpuArray, PingPong

if TYPE_CHECKING:
    from fluidbench.stages.density import NeighbourList
    from fluidbench.stages.field import SampleGrid
    from fluidbench.stages.render import Frame, View


@dataclass
class State:
    """The named arrays of one frame on the GPU.  Particles live in the order of the last sort
    (what lets an incremental sort exploit temporal coherence); ``ids`` maps slots back to
    particle ids.  A stage reads the arrays it needs and writes its own; the ones a scene does
    not need are None."""

    n: int  # particles
    pairs: PingPong  # (P, 2) (cell key, slot), P = next power of two >= N
    position: PingPong | None = None  # (N, 4) xyz relative to domain.min
    velocity: PingPong | None = None  # (N, 4); w: the speed before the walls (step control)
    ids: PingPong | None = None  # (N,) particle id of each slot
    cell_start: GpuArray | None = None  # (keys + 1,)
    density: GpuArray | None = None  # (N, 2) rho, pressure
    neighbours: NeighbourList | None = None  # the compute backend's, from density to force
    clock: PingPong | None = None  # (1, 4) dt of the next step, time, first bad step, speed
    bounds: GpuArray | None = None  # (2, 4) the particles' box: min xyz, max xyz
    field: GpuArray | None = None  # (S^3, 4) (phi, grad phi) or (S^3, 1) phi alone
    grid: SampleGrid | None = None  # where the field's samples lie
    frame: Frame | None = None  # what the surface and the particles are drawn into
    view: View | None = None  # the camera over domain-local coordinates
    step: int = 0  # steps taken
    #: (N, 4) arrays other stages keep per particle in slot order (field reuse's references):
    #: the reorder gathers each with the particles; their stages own them (a copy of the state
    #: shares the list, so a stage that registers on a copy registers on the frame's state)
    carried: list[PingPong] = dataclasses.field(default_factory=list)

    def arrays(self) -> dict[str, GpuArray | PingPong | NeighbourList]:
        """Every array the state holds, by name."""
        names = ("pairs", "position", "velocity", "ids", "cell_start", "density", "neighbours",
                 "clock", "bounds", "field")
        return {name: a for name in names if (a := getattr(self, name)) is not None}

    def nbytes(self, *names: str) -> int:
        """Bytes of GPU memory of the named arrays (buffer plus texture)."""
        arrays = self.arrays()
        return sum(arrays[name].nbytes for name in names if name in arrays)

    def release(self) -> None:
        for array in self.arrays().values():
            array.release()


class Stage(Protocol):
    """A stage: built from the scene, run on a frame's state."""

    def run(self, state: State) -> None:
        """Read the state's arrays this stage needs and write its own (no read-back)."""

    def release(self) -> None:
        """Free what the stage allocated itself (the state's arrays are not its own)."""
