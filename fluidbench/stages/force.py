"""Stage 6: pressure, viscosity and gravity forces, semi-implicit Euler and the solid walls
(report section 2.2, second pass)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fluidbench import kernels
from fluidbench.gl import Kernel, Pass
from fluidbench.stages import State
from fluidbench.stages.density import NEAR_CAP, density_reference, neighbour_pairs

if TYPE_CHECKING:
    from fluidbench.scene import Scene


class ForceIntegrate:
    """N invocations: each particle's forces and its semi-implicit Euler step, into the back
    of ``state.position`` and ``state.velocity`` (then swapped).  The scene's dt is a
    uniform; with ``dt = "cfl"`` the pass reads the GPU-chosen step from ``state.clock``.

    The compute twin (``kernel``, the compute backend) is the same shader file: it runs the
    pair terms over the neighbour lists of :class:`DensityCompute`, and reads positions and
    velocities through their textures, as images, with each particle's rho and p in their w
    (pack_density.glsl puts them there first): two loads a neighbour."""

    kernel = False

    def __init__(self, scene: Scene, defines: dict[str, object]) -> None:
        defines = {**defines, "NEAR_CAP": NEAR_CAP}
        self.program = Kernel("force", defines) if self.kernel else Pass("force", defines)
        self.pack = Kernel("pack_density") if self.kernel else None
        self.dt, self.adaptive = scene.sph.dt, scene.sph.adaptive_dt

    def run(self, state: State) -> None:
        position, velocity = state.position, state.velocity
        arrays = {"u_position": position.front, "u_velocity": velocity.front,
                  "u_cell_start": state.cell_start, "position": position.back,
                  "velocity": velocity.back}
        if self.pack is not None:
            neighbours = state.neighbours
            if neighbours is None or neighbours.n < state.n:
                raise ValueError(f"the compute force pass needs a NeighbourList of {state.n} "
                                 "particles")
            self.pack.run(state.n, {"u_density": state.density, "position": position.front,
                                    "velocity": velocity.front})
            position.front.sync()
            velocity.front.sync()
            arrays["u_neighbours"] = neighbours.buffer
        else:
            arrays["u_density"] = state.density
        if self.adaptive:
            arrays["u_clock"] = state.clock.front
        self.program.run(state.n, arrays, u_dt=self.dt)
        for array in (position, velocity):
            array.swap()
            if self.kernel:
                array.front.sync()

    def release(self) -> None:
        """Its passes hold no buffers."""


class ForceIntegrateCompute(ForceIntegrate):
    kernel = True


def acceleration_reference(scene: Scene, positions: np.ndarray, velocities: np.ndarray,
                           rho: np.ndarray, pressure: np.ndarray) -> np.ndarray:
    """Pressure (symmetric form, spiky gradient) and Mueller 2003 viscosity accelerations,
    Monaghan's artificial viscosity, the walls' push and gravity, in float64."""
    h, sph = scene.sph.smoothing_length, scene.sph
    i, j = neighbour_pairs(scene, positions)
    d = positions[i] - positions[j]
    m = scene.particle_mass
    # f_p = -rho_i sum m (p_i / rho_i^2 + p_j / rho_j^2) grad W_spiky ; zero at r = 0
    coef = m * rho[i] * (pressure[i] / rho[i] ** 2 + pressure[j] / rho[j] ** 2)
    fp = -coef[:, None] * kernels.spiky_gradient(d, h)
    r = np.linalg.norm(d, axis=1)
    lap = np.where(r > 0, kernels.viscosity_laplacian(r, h), 0.0)
    fv = sph.viscosity * (m / rho[j] * lap)[:, None] * (velocities[j] - velocities[i])
    # Monaghan 1992 artificial viscosity, on approaching pairs only (an acceleration already)
    vr = np.einsum("ij,ij->i", velocities[i] - velocities[j], d)
    mu = h * vr / (r**2 + 0.01 * h**2)
    pi_ij = np.where(vr < 0.0, -sph.artificial_viscosity * sph.speed_of_sound * mu
                     / (0.5 * (rho[i] + rho[j])), 0.0)
    accel = np.zeros_like(positions)
    np.add.at(accel, i, -(m * pi_ij)[:, None] * kernels.spiky_gradient(d, h))
    force = np.zeros_like(positions)
    np.add.at(force, i, fp + fv)
    walls = kernels.walls_gradient(positions, scene.domain.extent, h, sph.rest_density)
    force += (2.0 * pressure / rho)[:, None] * walls
    return force / rho[:, None] + accel + np.asarray(sph.gravity)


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
