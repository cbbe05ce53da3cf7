"""Stage 5: SPH density and Tait pressure (report section 2.2, first pass)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fluidbench import kernels
from fluidbench.gl import Kernel, Pass, context
from fluidbench.grid import GridSpec, query_pairs
from fluidbench.stages import State

if TYPE_CHECKING:
    from fluidbench.scene import Scene

#: Neighbours a neighbour list holds per particle (query_inc.glsl): about 33 lie within h of a
#: particle at rest density with h = 2 spacings; one with more takes every candidate again.
NEAR_CAP = 64


class NeighbourList:
    """What the compute density pass finds for the force pass: per particle i, at
    ``i (NEAR_CAP + 1)``, the number of particles j != i within h, then the first NEAR_CAP of
    them in the order the query visits them (one storage buffer of ints)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.buffer = context().buffer(reserve=max(1, n) * (NEAR_CAP + 1) * 4)

    @property
    def nbytes(self) -> int:
        return self.buffer.size

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(count, neighbours): (N,) and (N, NEAR_CAP), -1 past each count."""
        raw = np.frombuffer(self.buffer.read(), dtype=np.int32).reshape(self.n, NEAR_CAP + 1)
        count = raw[:, 0].copy()
        near = np.where(np.arange(NEAR_CAP) < count[:, None], raw[:, 1:], -1)
        return count, near

    def release(self) -> None:
        self.buffer.release()


class Density:
    """N invocations over the sorted particles; writes (rho, p) per sorted slot into
    ``state.density`` (the vertex force pass lists each particle's neighbours itself)."""

    def __init__(self, scene: Scene | None, defines: dict[str, object]) -> None:
        self.pass_ = Pass("density", defines)

    def run(self, state: State) -> None:
        self.pass_.run(state.n, {"u_position": state.position.front,
                                 "u_cell_start": state.cell_start, "density": state.density})

    def release(self) -> None:
        """A pass holds no buffers."""


class DensityCompute:
    """The same pass as a compute kernel (the compute backend), from the same shader file;
    it reads the positions through their texture, as an image (``fetch``), and writes the
    neighbour lists (``state.neighbours``) the compute force pass runs its pair terms over."""

    def __init__(self, scene: Scene | None, defines: dict[str, object]) -> None:
        self.kernel = Kernel("density", {**defines, "NEAR_CAP": NEAR_CAP})

    def run(self, state: State) -> None:
        neighbours = state.neighbours
        if neighbours is None or neighbours.n < state.n:
            raise ValueError(f"the compute density pass needs a NeighbourList of {state.n} "
                             "particles")
        self.kernel.run(state.n, {"u_position": state.position.front,
                                  "u_cell_start": state.cell_start, "density": state.density,
                                  "neighbours": neighbours.buffer})
        state.density.sync()

    def release(self) -> None:
        """A kernel holds no buffers."""


def neighbour_pairs(scene: Scene, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) pairs the scene's query returns with |x_i - x_j| < h (i = j included)."""
    i, j = query_pairs(GridSpec.of(scene), positions, positions)
    d = positions[i] - positions[j]
    keep = np.einsum("ij,ij->i", d, d) < scene.sph.smoothing_length**2
    return i[keep], j[keep]


#: Reflection codes of the mirror walls (walls_inc.glsl): per axis 0 none, 1 across the wall
#: at 0, 2 across the wall at the domain's extent; every combination but the identity.
MIRROR_CODES = [(c % 3, (c // 3) % 3, c // 9) for c in range(1, 27)]


def reflect(x: np.ndarray, code: tuple[int, int, int], extent: np.ndarray) -> np.ndarray:
    """The mirror image of domain-local points x (..., 3) across the walls of ``code``."""
    image = np.array(x, dtype=np.float64, copy=True)
    for axis, side in enumerate(code):
        if side == 1:
            image[..., axis] = -image[..., axis]
        elif side == 2:
            image[..., axis] = 2.0 * extent[axis] - image[..., axis]
    return image


def mirror_flip(code: tuple[int, int, int]) -> np.ndarray:
    """The sign each vector component takes across the walls of ``code``."""
    return np.where(np.asarray(code) > 0, -1.0, 1.0)


def mirror_pairs(scene: Scene, positions: np.ndarray
                 ) -> list[tuple[tuple[int, int, int], np.ndarray, np.ndarray]]:
    """For every reflection code, the pairs (i, j) with the image R(x_i) within h of x_j
    (distance 0 included) over the scene's query around R(x_i), for the particles i within h
    of every wall of the code: (code, i, j)."""
    h = scene.sph.smoothing_length
    extent = scene.domain.extent
    spec = GridSpec.of(scene)
    out = []
    for code in MIRROR_CODES:
        reach = np.ones(len(positions), dtype=bool)
        for axis, side in enumerate(code):
            if side == 1:
                reach &= positions[:, axis] < h
            elif side == 2:
                reach &= extent[axis] - positions[:, axis] < h
        owners = np.nonzero(reach)[0]
        if owners.size == 0:
            continue
        image = reflect(positions[owners], code, extent)
        a, j = query_pairs(spec, image, positions)
        d = image[a] - positions[j]
        keep = np.einsum("ij,ij->i", d, d) < h * h
        out.append((code, owners[a[keep]], j[keep]))
    return out


def density_reference(scene: Scene, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 density (fluid over the scene's query, plus the walls: the continuum's share
    or the mirror images') and pressure at domain-local positions."""
    positions = np.asarray(positions, dtype=np.float64)
    i, j = neighbour_pairs(scene, positions)
    r = np.linalg.norm(positions[i] - positions[j], axis=1)
    sph = scene.sph
    h = sph.smoothing_length
    extent = scene.domain.extent
    density_norm, _ = kernels.normalization(sph, scene.spacing)
    mass = scene.particle_mass * density_norm
    rho = np.bincount(i, weights=mass * kernels.density_kernel(r, h, sph.kernel),
                      minlength=len(positions))
    if sph.wall_model == "mirror":
        for code, a, b in mirror_pairs(scene, positions):
            r = np.linalg.norm(reflect(positions[a], code, extent) - positions[b], axis=1)
            rho += np.bincount(a, weights=mass * kernels.density_kernel(r, h, sph.kernel),
                              minlength=len(positions))
    else:
        rho += kernels.walls_density(positions, extent, h, sph.rest_density)
    return rho, kernels.tait_pressure(rho, sph.rest_density, sph.speed_of_sound)
