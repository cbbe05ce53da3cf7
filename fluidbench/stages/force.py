"""Stage 6: pressure, viscosity and gravity forces, semi-implicit Euler and the solid walls
(report section 2.2, second pass)."""

from __future__ import annotations

import numpy as np

from fluidbench import kernels
from fluidbench.gl import GpuArray, Kernel, Pass, PingPong
from fluidbench.scene import Scene
from fluidbench.stages.density import (
    NEAR_CAP,
    NeighbourList,
    density_reference,
    mirror_flip,
    mirror_pairs,
    neighbour_pairs,
    reflect,
)


class ForceIntegrate:
    def __init__(self, defines: dict[str, object]) -> None:
        self.pass_ = Pass("force", {**defines, "NEAR_CAP": NEAR_CAP}, ["v_position", "v_velocity"],
                          "separate")

    def run(self, position: PingPong, velocity: PingPong, density: GpuArray,
            cell_start: GpuArray, n: int, dt: float, clock: GpuArray | None = None,
            neighbours: NeighbourList | None = None) -> None:
        """``clock`` holds the GPU-chosen dt of an adaptive (``dt = "cfl"``) scene;
        ``neighbours`` is for the compute twin (this pass lists each particle's own)."""
        inputs = {"u_position": position.front, "u_velocity": velocity.front,
                  "u_density": density, "u_cell_start": cell_start}
        if clock is not None:
            inputs["u_clock"] = clock
        self.pass_.run(n, [position.back, velocity.back], inputs, u_dt=dt)
        position.swap()
        velocity.swap()


class ForceIntegrateCompute:
    """The same pass as a compute kernel (the compute backend), from the same shader file.

    It runs the pair terms over the neighbour lists of :class:`DensityCompute`, and reads
    positions and velocities through their textures, as images, with each particle's rho and
    p in their w (pack_density.glsl puts them there first): two loads a neighbour."""

    def __init__(self, defines: dict[str, object]) -> None:
        self.pack = Kernel("pack_density")
        self.kernel = Kernel("force", {**defines, "NEAR_CAP": NEAR_CAP})

    def run(self, position: PingPong, velocity: PingPong, density: GpuArray,
            cell_start: GpuArray, n: int, dt: float, clock: GpuArray | None = None,
            neighbours: NeighbourList | None = None) -> None:
        if neighbours is None or neighbours.n < n:
            raise ValueError(f"the compute force pass needs a NeighbourList of {n} particles")
        self.pack.run(n, {0: density, 1: position.front, 2: velocity.front})
        position.front.sync()
        velocity.front.sync()
        buffers = {2: neighbours.buffer, 3: cell_start, 4: position.back, 5: velocity.back}
        if clock is not None:
            buffers[6] = clock
        self.kernel.run(n, buffers, images={0: position.front, 1: velocity.front}, u_dt=dt)
        for array in (position, velocity):
            array.swap()
            array.front.sync()


def _pair_accelerations(scene: Scene, i: np.ndarray, d: np.ndarray, v_i: np.ndarray,
                        v_j: np.ndarray, rho_i: np.ndarray, rho_j: np.ndarray,
                        p_i: np.ndarray, p_j: np.ndarray, n: int) -> np.ndarray:
    """The pair terms of force.glsl's add_pair_terms summed per particle i, as accelerations:
    pressure (symmetric form, spiky gradient), Mueller 2003 viscosity and Monaghan's
    artificial viscosity, for pairs at offsets d = x_i - x_j with 0 < |d| < h."""
    h, sph = scene.sph.smoothing_length, scene.sph
    r = np.linalg.norm(d, axis=1)
    near = (r > 0.0) & (r < h)
    i, d, r, v_i, v_j, rho_i, rho_j, p_i, p_j = (x[near] for x in (i, d, r, v_i, v_j, rho_i,
                                                                  rho_j, p_i, p_j))
    m = scene.particle_mass
    _, gradient_norm = kernels.normalization(sph, scene.spacing)
    grad = gradient_norm * kernels.pressure_gradient(d, h, sph.kernel)
    # -sum m (p_i / rho_i^2 + p_j / rho_j^2) grad W ; zero at r = 0
    accel = -(m * (p_i / rho_i**2 + p_j / rho_j**2))[:, None] * grad
    lap = kernels.viscosity_laplacian(r, h)
    accel += (sph.viscosity * m / (rho_j * rho_i) * lap)[:, None] * (v_j - v_i)
    # Monaghan 1992 artificial viscosity, on approaching pairs only
    vr = np.einsum("ij,ij->i", v_i - v_j, d)
    mu = h * vr / (r**2 + 0.01 * h**2)
    pi_ij = np.where(vr < 0.0, -sph.artificial_viscosity * sph.speed_of_sound * mu
                     / (0.5 * (rho_i + rho_j)), 0.0)
    accel -= (m * pi_ij)[:, None] * grad
    out = np.zeros((n, 3))
    np.add.at(out, i, accel)
    return out


def acceleration_reference(scene: Scene, positions: np.ndarray, velocities: np.ndarray,
                           rho: np.ndarray, pressure: np.ndarray) -> np.ndarray:
    """Pressure, viscosity and artificial viscosity over the fluid's pairs and the walls'
    (the continuum's push, or the pairs with the fluid's mirror images: free or no slip,
    pressure carried across by dp/dn = rho g . n), and gravity, in float64."""
    sph = scene.sph
    h, n = sph.smoothing_length, len(positions)
    extent = scene.domain.extent
    gravity = np.asarray(sph.gravity)
    i, j = neighbour_pairs(scene, positions)
    accel = _pair_accelerations(scene, i, positions[i] - positions[j], velocities[i],
                                velocities[j], rho[i], rho[j], pressure[i], pressure[j], n)
    if sph.wall_model == "mirror":
        for code, a, b in mirror_pairs(scene, positions):
            flip = mirror_flip(code)
            d = flip * (reflect(positions[a], code, extent) - positions[b])
            shift = reflect(positions[b], code, extent) - positions[b]
            p_image = np.maximum(pressure[b] + rho[b] * (shift @ gravity), 0.0)
            v_image = -velocities[b] if sph.wall_condition == "no-slip" else flip * velocities[b]
            accel += _pair_accelerations(scene, a, d, velocities[a], v_image, rho[a], rho[b],
                                         pressure[a], p_image, n)
    else:
        walls = kernels.walls_gradient(positions, extent, h, sph.rest_density)
        accel += (2.0 * pressure / rho**2)[:, None] * walls
    return accel + gravity


def step_reference(scene: Scene, positions: np.ndarray, velocities: np.ndarray,
                   dt: float | None = None) -> dict[str, np.ndarray]:
    """One full step in float64 at domain-local positions: density, forces, integrate, walls."""
    dt = scene.sph.dt if dt is None else dt
    positions = np.asarray(positions, dtype=np.float64)
    velocities = np.asarray(velocities, dtype=np.float64)
    rho, pressure = density_reference(scene, positions)
    v = velocities + dt * acceleration_reference(scene, positions, velocities, rho, pressure)
    x = positions + dt * v
    extent = scene.domain.extent
    outward = ((x < 0) & (v < 0)) | ((x > extent) & (v > 0))
    v = np.where(outward, -scene.sph.wall_restitution * v, v)
    x = np.clip(x, 0.0, extent)
    return {"position": x, "velocity": v, "density": rho, "pressure": pressure}
