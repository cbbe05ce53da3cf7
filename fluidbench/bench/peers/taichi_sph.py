"""A Taichi SPH step written for the comparison: fluidbench's physics, a Taichi user's code.

The same scene constants, the same kernels (poly6 density, spiky pressure gradient, viscosity
Laplacian, Tait pressure clamped at zero), the same symmetric pressure force and artificial
viscosity, the same walls
(their analytic share of the density and its push, :func:`fluidbench.kernels.walls_density`),
semi-implicit Euler and wall clamp as fluidbench's float64 reference
(:func:`fluidbench.stages.force.step_reference`), which a test checks it against.  The neighbour
grid is what a Taichi user writes: atomic counts per cell, a prefix sum, a scatter, then the
3x3x3 cells around each particle (every neighbour within h, as the ``cell27`` query).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from fluidbench import kernels
from fluidbench.bench.peers.process import NotHere
from fluidbench.bench.peers.work import step_scene
from fluidbench.grid import neighbours_seen


def _build(ti: Any, scene: Any) -> dict[str, Any]:
    """Fields and kernels for one scene (Taichi compiles the constants in, dt too: a kernel's
    annotated arguments do not survive ``from __future__ import annotations``)."""
    sph = scene.sph
    n = scene.n
    h = float(sph.smoothing_length)
    cells = tuple(int(c) for c in scene.grid.cells)
    n_cells = cells[0] * cells[1] * cells[2]
    cell_size = ti.Vector([float(c) for c in scene.cell_size])
    extent = ti.Vector([float(e) for e in scene.domain.extent])
    gravity = ti.Vector([float(g) for g in sph.gravity])
    mass = float(scene.particle_mass)
    poly6 = kernels.poly6_coef(h)
    spiky = kernels.spiky_grad_coef(h)
    visc = kernels.viscosity_laplacian_coef(h)
    rho0, eos_b, gamma = float(sph.rest_density), kernels.tait_b(sph.rest_density,
                                                                 sph.speed_of_sound), kernels.GAMMA
    viscosity, restitution = float(sph.viscosity), float(sph.wall_restitution)
    alpha, sound = float(sph.artificial_viscosity), float(sph.speed_of_sound)
    dt = float(sph.dt)

    x = ti.Vector.field(3, ti.f32, n)
    v = ti.Vector.field(3, ti.f32, n)
    # the force pass writes the new state apart: it reads its neighbours' x and v, which a
    # particle updated in place would already have moved (a race, and with one thread a bias)
    x_new = ti.Vector.field(3, ti.f32, n)
    v_new = ti.Vector.field(3, ti.f32, n)
    rho = ti.field(ti.f32, n)
    pressure = ti.field(ti.f32, n)
    cell_of = ti.field(ti.i32, n)
    count = ti.field(ti.i32, n_cells)
    start = ti.field(ti.i32, n_cells + 1)
    fill = ti.field(ti.i32, n_cells)
    sorted_ids = ti.field(ti.i32, n)

    @ti.func
    def cell_coord(p):
        c = ti.cast(ti.floor(p / cell_size), ti.i32)
        return ti.max(ti.min(c, ti.Vector([cells[0] - 1, cells[1] - 1, cells[2] - 1])), 0)

    @ti.func
    def wall_share(d):
        """The share of the kernel beyond one wall at distance d (``kernels.wall_density``)."""
        q = ti.min(ti.max(d / h, 0.0), 1.0)
        f = q - 4 * q**3 / 3 + 6 * q**5 / 5 - 4 * q**7 / 7 + q**9 / 9
        return (315.0 / 256.0) * (128.0 / 315.0 - f)

    @ti.func
    def wall_push(d):
        """|grad rho| of one wall at distance d (``kernels.wall_gradient``)."""
        s = 1.0 - ti.min(ti.max(d / h, 0.0), 1.0)
        return (rho0 / h) * 30.0 * (s**4 / 4.0 - s**5 / 5.0)

    @ti.func
    def inside_share(p):
        return 1.0 - ti.Vector([wall_share(p[a]) + wall_share(extent[a] - p[a])
                                for a in ti.static(range(3))])

    @ti.func
    def key(c):
        return c[0] + cells[0] * (c[1] + cells[1] * c[2])

    @ti.kernel
    def build_grid():
        for c in count:
            count[c] = 0
        for i in x:
            k = key(cell_coord(x[i]))
            cell_of[i] = k
            ti.atomic_add(count[k], 1)
        ti.loop_config(serialize=True)
        for c in range(n_cells):
            start[c + 1] = start[c] + count[c]
        for c in fill:
            fill[c] = start[c]
        for i in x:
            slot = ti.atomic_add(fill[cell_of[i]], 1)
            sorted_ids[slot] = i

    @ti.kernel
    def density():
        for i in x:
            c = cell_coord(x[i])
            total = 0.0
            for dz, dy, dx in ti.ndrange((-1, 2), (-1, 2), (-1, 2)):
                nb = c + ti.Vector([dx, dy, dz])
                if all(nb >= 0) and nb[0] < cells[0] and nb[1] < cells[1] and nb[2] < cells[2]:
                    k = key(nb)
                    for s in range(start[k], start[k + 1]):
                        d = x[i] - x[sorted_ids[s]]
                        q2 = d.dot(d) / (h * h)
                        if q2 < 1.0:
                            w = 1.0 - q2
                            total += w * w * w
            inside = inside_share(x[i])
            rho[i] = mass * poly6 * total + rho0 * (1.0 - inside[0] * inside[1] * inside[2])
            pressure[i] = ti.max(eos_b * ((rho[i] / rho0) ** gamma - 1.0), 0.0)

    @ti.kernel
    def force_integrate():
        for i in x:
            c = cell_coord(x[i])
            f_pressure = ti.Vector([0.0, 0.0, 0.0])
            f_viscosity = ti.Vector([0.0, 0.0, 0.0])
            a_artificial = ti.Vector([0.0, 0.0, 0.0])
            for dz, dy, dx in ti.ndrange((-1, 2), (-1, 2), (-1, 2)):
                nb = c + ti.Vector([dx, dy, dz])
                if all(nb >= 0) and nb[0] < cells[0] and nb[1] < cells[1] and nb[2] < cells[2]:
                    k = key(nb)
                    for s in range(start[k], start[k + 1]):
                        j = sorted_ids[s]
                        d = x[i] - x[j]
                        r2 = d.dot(d)
                        if r2 < h * h and r2 > 0.0:
                            r = ti.sqrt(r2)
                            q = 1.0 - r / h
                            f_pressure += (mass * rho[i] * (pressure[i] / rho[i] ** 2
                                                            + pressure[j] / rho[j] ** 2)
                                           * spiky * q * q / r) * d
                            f_viscosity += (mass / rho[j] * visc * q) * (v[j] - v[i])
                            vr = (v[i] - v[j]).dot(d)
                            if vr < 0.0:
                                mu = h * vr / (r2 + 0.01 * h * h)
                                pi_ij = -alpha * sound * mu / (0.5 * (rho[i] + rho[j]))
                                a_artificial += (mass * pi_ij * spiky * q * q / r) * d
            inside = inside_share(x[i])
            others = ti.Vector([inside[1] * inside[2], inside[0] * inside[2],
                                inside[0] * inside[1]])
            walls = ti.Vector([(wall_push(x[i][a]) - wall_push(extent[a] - x[i][a])) * others[a]
                               for a in ti.static(range(3))])
            f_pressure += (2.0 * pressure[i] / rho[i]) * walls
            a = (f_pressure + viscosity * f_viscosity) / rho[i] + a_artificial + gravity
            vel = v[i] + dt * a
            p = x[i] + dt * vel
            for axis in ti.static(range(3)):
                if (p[axis] < 0.0 and vel[axis] < 0.0) or (p[axis] > extent[axis]
                                                           and vel[axis] > 0.0):
                    vel[axis] *= -restitution
            x_new[i] = ti.min(ti.max(p, 0.0), extent)
            v_new[i] = vel

    @ti.kernel
    def commit():
        for i in x:
            x[i] = x_new[i]
            v[i] = v_new[i]

    return {"x": x, "v": v, "start": start, "build_grid": build_grid, "density": density,
            "force_integrate": force_integrate, "commit": commit}


class TaichiStep:
    def __init__(self, params: Mapping[str, Any], arch: str) -> None:
        import taichi as ti

        self.ti, self.arch = ti, arch
        self.threads = int(params.get("threads", 1))
        if arch == "cuda":
            ti.init(arch=ti.cuda, offline_cache=False, log_level=ti.WARN)
            if ti.lang.impl.current_cfg().arch != ti.cuda:
                raise NotHere("Taichi found no CUDA device here")
        else:
            ti.init(arch=ti.cpu, cpu_max_num_threads=self.threads, offline_cache=False,
                    log_level=ti.WARN)
        self.scene = step_scene(int(params["N"]), {"grid.query": "cell27"})
        self.k = _build(ti, self.scene)
        local = (self.scene.positions - self.scene.domain.lo).astype(np.float32)
        self.k["x"].from_numpy(local)
        self.k["v"].from_numpy(self.scene.velocities.astype(np.float32))

    def setup(self) -> None:
        """The next step starts from the state the previous one left."""

    def run(self) -> dict[str, float]:
        k, ti = self.k, self.ti
        ti.sync()
        start = time.perf_counter()
        k["build_grid"]()
        k["density"]()
        k["force_integrate"]()
        k["commit"]()
        ti.sync()
        return {"step": (time.perf_counter() - start) * 1e3}

    def info(self) -> dict[str, Any]:
        positions = self.k["x"].to_numpy()
        if not np.all(np.isfinite(positions)):
            raise FloatingPointError("Taichi step produced non-finite positions")
        return {"N": self.scene.n, "C": int(self.scene.grid.cells[0]),
                "h": self.scene.sph.smoothing_length,
                "neighbours": round(neighbours_seen(self.scene, positions, complete=False), 3),
                "renderer": f"Taichi {'.'.join(map(str, self.ti.__version__))} ({self.arch})",
                "threads": self.threads if self.arch == "cpu" else ""}


PEERS = {
    "taichi-cpu": lambda params: TaichiStep(params, "cpu"),
    "taichi-cuda": lambda params: TaichiStep(params, "cuda"),
}
