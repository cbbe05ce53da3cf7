"""Stage 5: SPH density and Tait pressure (report section 2.2, first pass)."""

from __future__ import annotations

import numpy as np

from fluidbench import kernels
from fluidbench.gl import GpuArray, Kernel, Pass
from fluidbench.grid import GridSpec, query_pairs
from fluidbench.scene import Scene


class Density:
    """N invocations over the sorted particles; writes (rho, p) per sorted slot."""

    def __init__(self, defines: dict[str, object]) -> None:
        self.pass_ = Pass("density", defines, ["v_density_pressure"])

    def run(self, position: GpuArray, cell_start: GpuArray, density: GpuArray, n: int) -> None:
        self.pass_.run(n, density, {"u_position": position, "u_cell_start": cell_start})


class DensityCompute:
    """The same pass as a compute kernel (the compute backend), from the same shader file;
    it reads the positions through their texture, as an image (``FETCH``)."""

    def __init__(self, defines: dict[str, object]) -> None:
        self.kernel = Kernel("density", defines)

    def run(self, position: GpuArray, cell_start: GpuArray, density: GpuArray, n: int) -> None:
        self.kernel.run(n, {1: cell_start, 2: density}, images={0: position})
        density.sync()


def neighbour_pairs(scene: Scene, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) pairs the scene's query returns with |x_i - x_j| < h (i = j included)."""
    i, j = query_pairs(GridSpec.of(scene), positions, positions)
    d = positions[i] - positions[j]
    keep = np.einsum("ij,ij->i", d, d) < scene.sph.smoothing_length**2
    return i[keep], j[keep]


def density_reference(scene: Scene, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 density (fluid over the scene's query, plus the walls) and pressure at
    domain-local positions."""
    positions = np.asarray(positions, dtype=np.float64)
    i, j = neighbour_pairs(scene, positions)
    r = np.linalg.norm(positions[i] - positions[j], axis=1)
    sph = scene.sph
    h = sph.smoothing_length
    weights = scene.particle_mass * kernels.poly6(r, h)
    rho = np.bincount(i, weights=weights, minlength=len(positions))
    rho += kernels.walls_density(positions, scene.domain.extent, h, sph.rest_density)
    return rho, kernels.tait_pressure(rho, sph.rest_density, sph.speed_of_sound)
