"""Accuracy metrics: what each speed trade (coarser grid, 8-cell query, larger dt, ...) costs.

Every metric compares against a float64 answer: the float64 reference stages with the exact
neighbourhood, a run at a smaller time step, or a physical known answer (hydrostatic pressure,
the Martin & Moyce (1952) dam-break surge front, the shallow-water front speed).  The metrics
are plain functions of scenes and arrays so that experiments and tests share them.
"""

from __future__ import annotations

import copy
import csv
import math
import warnings
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from fluidbench import registry
from fluidbench.errors import PointError, SceneError
from fluidbench.scene import QueryCoverageWarning, Scene
from fluidbench.stages.density import density_reference, neighbour_pairs
from fluidbench.stages.force import step_reference

# --------------------------------------------------------------------------- neighbourhood


def exact_scene(scene: Scene) -> Scene:
    """The scene with a grid whose 27-cell query sees the whole kernel support (cell >= h),
    so the float64 reference stages run on it give the exact SPH sums."""
    h = scene.sph.smoothing_length
    cells = [max(1, int(math.floor(e / h))) for e in scene.domain.extent]
    return quiet_with_values(scene, {"grid.cells": cells, "grid.query": "cell27"})


def quiet_with_values(scene: Scene, values: dict[str, object]) -> Scene:
    """``scene.with_values`` without the coverage warning: a sweep asks for the trade."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        return scene.with_values(values)


def scene_at(scene: Scene, position: np.ndarray, velocity: np.ndarray) -> Scene:
    """The scene with its particles at a simulated state (domain coordinates) instead of its
    fluid boxes, so the metrics below can start from an evolved, disordered state."""
    lo, hi = scene.domain.lo, scene.domain.lo + scene.domain.extent
    raw = copy.deepcopy(dict(scene.raw))
    raw.pop("fluid", None)
    # float32 positions on a wall may round a hair outside it
    raw["particles"] = [{"position": np.clip(position, lo, hi).tolist(),
                         "velocity": np.asarray(velocity, dtype=np.float64).tolist(),
                         "spacing": scene.spacing}]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        try:
            return Scene.from_dict(raw, scene.source)
        except SceneError as exc:
            # the evolved state, not anything the user wrote, breaks the scene's bounds
            # (a time step past the CFL bound of the speeds it reached): no run from here
            detail = str(exc).removeprefix(f"{scene.source}: ")
            raise PointError(f"the state {scene.name} reached cannot start a run: "
                             f"{detail}") from exc


@dataclass(frozen=True)
class NeighbourAccuracy:
    query: str
    cells: tuple[int, int, int]
    recall: float  # fraction of true neighbours (j != i within h) the query returns
    density_error_mean: float  # mean |rho_query - rho_exact| / rho_exact
    density_error_max: float


def neighbour_accuracy(scene: Scene, positions: np.ndarray | None = None) -> NeighbourAccuracy:
    """Recall of the scene's query and the density error it causes, in float64.

    ``positions`` are domain-local (the scene's initial particles when omitted); a query only
    ever misses neighbours, never adds one, so recall alone measures the missing pairs.
    """
    local = _local(scene, positions)
    exact = exact_scene(scene)
    found, true = (_contributing_pairs(s, local) for s in (scene, exact))
    rho, _ = density_reference(scene, local)
    rho_exact, _ = density_reference(exact, local)
    rel = np.abs(rho - rho_exact) / rho_exact
    return NeighbourAccuracy(scene.grid.query, scene.grid.cells,
                             recall=found / true if true else 1.0,
                             density_error_mean=float(rel.mean()),
                             density_error_max=float(rel.max()))


def neighbour_sweep(scene: Scene, cells: list[int],
                    queries: tuple[str, ...] = ("corner8", "cell27"),
                    positions: np.ndarray | None = None) -> list[NeighbourAccuracy]:
    """:func:`neighbour_accuracy` for every query and every C (cells per axis, scaled by the
    domain's aspect so cells stay as cubic as the scene's)."""
    local = _local(scene, positions)
    extent = scene.domain.extent
    out = []
    for c in cells:
        per_axis = [max(1, round(c * e / extent.max())) for e in extent]
        for query in queries:
            variant = quiet_with_values(scene, {"grid.cells": per_axis, "grid.query": query})
            out.append(neighbour_accuracy(variant, local))
    return out


def _contributing_pairs(scene: Scene, local: np.ndarray) -> int:
    """Pairs j != i the query returns that the kernels weigh: a lattice puts neighbours at
    exactly r = h, where every kernel is zero and rounding alone decides r < h."""
    i, j = neighbour_pairs(scene, local)
    r = np.linalg.norm(local[i] - local[j], axis=1)
    return int(np.count_nonzero((i != j) & (r < scene.sph.smoothing_length * (1.0 - 1e-9))))


# --------------------------------------------------------------------------- GPU vs float64


@dataclass(frozen=True)
class StageError:
    density: float  # max |rho_gpu - rho_ref| / rho_ref
    force: float  # || dv_gpu - dv_ref ||_2 / || dv_ref ||_2 over one step


def stage_error(scene: Scene, exact: bool = False) -> StageError:
    """Relative error of the GPU density and force against the float64 reference on the
    scene's initial particles.

    ``exact=False`` compares against the reference over the same query (float32 error alone);
    ``exact=True`` against the exact neighbourhood (float32 plus the query's missed pairs).
    The force error is the error of one step's velocity change, which is dt times the
    acceleration; the walls act the same way in both.
    """
    from fluidbench.pipeline import Simulation

    ref_scene = exact_scene(scene) if exact else scene
    local = scene.positions - scene.domain.lo
    rho_ref, _ = density_reference(ref_scene, local)
    step = step_reference(ref_scene, local, scene.velocities)
    sim = Simulation(scene)
    try:
        sim.prepare()
        rho = sim.state()["density"].astype(np.float64)
        sim.step(1)
        v = sim.state()["velocity"].astype(np.float64)
    finally:
        sim.release()
    dv_ref = step["velocity"] - scene.velocities
    dv = v - scene.velocities
    norm = float(np.linalg.norm(dv_ref))
    return StageError(density=float(np.max(np.abs(rho - rho_ref) / rho_ref)),
                      force=float(np.linalg.norm(dv - dv_ref) / norm) if norm > 0 else 0.0)


# --------------------------------------------------------------------------- time step


@dataclass(frozen=True)
class TimeStepDivergence:
    dt: float
    time: float
    rms: float  # RMS position difference from the run at dt / refine, in units of h
    max: float


def time_step_divergence(scene: Scene, time: float, refine: int = 8) -> TimeStepDivergence:
    """Run at the scene's dt and at dt / refine to the same simulated time and compare the
    positions particle by particle (the run at dt / refine stands in for the converged one)."""
    from fluidbench.pipeline import Simulation

    dt = scene.sph.dt
    steps = max(1, round(time / dt))
    fine = quiet_with_values(scene, {"sph.dt": dt / refine})
    finals = []
    for variant, k in ((scene, steps), (fine, steps * refine)):
        sim = Simulation(variant)
        try:
            sim.step(k)
            finals.append(sim.state()["position"].astype(np.float64))
        finally:
            sim.release()
    dist = np.linalg.norm(finals[0] - finals[1], axis=1) / scene.sph.smoothing_length
    return TimeStepDivergence(dt=dt, time=steps * dt, rms=float(np.sqrt(np.mean(dist**2))),
                              max=float(dist.max()))


# --------------------------------------------------------------------------- known answers


@dataclass(frozen=True)
class Hydrostatic:
    slope_ratio: float  # fitted dp/d(depth) over rho0 g: 1 for exact hydrostatics
    error: float  # mean |p - rho0 g depth| / (rho0 g H) below the surface layer
    count: int = 0  # particles fitted


#: Where a particle of a column lies: within h of no wall, of one, or of two or more (an edge
#: or a corner), the walls being the domain's six.
REGIONS = ("interior", "walls", "edges")


def wall_regions(scene: Scene, position: np.ndarray) -> np.ndarray:
    """Per particle, the index into :data:`REGIONS` (0 interior, 1 walls, 2 edges/corners)."""
    local = np.asarray(position, dtype=np.float64) - scene.domain.lo
    h = scene.sph.smoothing_length
    walls = np.count_nonzero(local < h, axis=1) + np.count_nonzero(
        scene.domain.extent - local < h, axis=1)
    return np.minimum(walls, 2)


def _column_depth(scene: Scene, position: np.ndarray) -> tuple[np.ndarray, float]:
    """Depth below the free surface (the top particle layer plus half a spacing) and the
    column's height H (to the bottom layer minus half a spacing)."""
    g = float(np.linalg.norm(scene.sph.gravity))
    if g == 0.0:
        raise ValueError("hydrostatic pressure needs gravity")
    up = -np.asarray(scene.sph.gravity) / g
    height = np.asarray(position, dtype=np.float64) @ up
    surface = float(height.max()) + 0.5 * scene.spacing
    return surface - height, surface - (float(height.min()) - 0.5 * scene.spacing)


def hydrostatic_error(scene: Scene, position: np.ndarray, pressure: np.ndarray,
                      within: np.ndarray | None = None) -> Hydrostatic:
    """Pressure of a column at rest against rho0 g depth (of the particles ``within``, a
    mask, or all).

    The free surface is the top particle layer plus half a spacing; particles within h of it
    are left out, since their kernel support sticks out of the fluid (particle deficiency) and
    the clamped Tait pressure reads zero there rather than rho0 g depth.
    """
    depth, column = _column_depth(scene, position)
    below = depth > scene.sph.smoothing_length
    if within is not None:
        below &= within
    if np.count_nonzero(below) < 2:
        raise ValueError("column too shallow: no particle lies deeper than h below its surface")
    g = float(np.linalg.norm(scene.sph.gravity))
    rho0 = scene.sph.rest_density
    pressure = np.asarray(pressure, dtype=np.float64)
    expected = rho0 * g * depth[below]
    slope = np.polyfit(depth[below], pressure[below], 1)[0]
    err = np.mean(np.abs(pressure[below] - expected)) / (rho0 * g * column)
    return Hydrostatic(slope_ratio=float(slope / (rho0 * g)), error=float(err),
                       count=int(np.count_nonzero(below)))


def hydrostatic_regions(scene: Scene, position: np.ndarray, pressure: np.ndarray
                        ) -> dict[str, Hydrostatic]:
    """:func:`hydrostatic_error` in each of :data:`REGIONS` (a region with fewer than two
    particles below the surface layer is left out)."""
    regions = wall_regions(scene, position)
    depth, _ = _column_depth(scene, position)
    out = {}
    for index, name in enumerate(REGIONS):
        mine = regions == index
        if np.count_nonzero(mine & (depth > scene.sph.smoothing_length)) >= 2:
            out[name] = hydrostatic_error(scene, position, pressure, mine)
    return out


def pressure_profile(scene: Scene, position: np.ndarray, pressure: np.ndarray,
                     bins: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Mean depth and mean pressure head p / (rho0 g) of the particles in ``bins`` depth
    bins (the curve of the validation figure)."""
    depth, _ = _column_depth(scene, position)
    g = float(np.linalg.norm(scene.sph.gravity))
    edges = np.linspace(0.0, depth.max(), bins + 1)
    which = np.clip(np.digitize(depth, edges) - 1, 0, bins - 1)
    filled = [b for b in range(bins) if np.any(which == b)]
    head = np.array([pressure[which == b].mean() for b in filled]) / (
        scene.sph.rest_density * g)
    return np.array([depth[which == b].mean() for b in filled]), head


@dataclass(frozen=True)
class RestingColumn:
    """A column run from its initial state with nothing but its own physics."""

    time: float  # s simulated
    dt: float
    mean_speed: float  # mean |v| at the end (m/s)
    max_speed: float  # largest |v| at the end
    peak_speed: float  # largest |v| over the last ``hold`` seconds
    rise: float  # highest any particle came above the initial surface, over the run (m)
    hydrostatic: Hydrostatic  # of the pressure averaged over the hold, at the mean positions
    regions: dict[str, Hydrostatic]
    depth: np.ndarray  # the pressure profile: bin depths (m)
    pressure_head: np.ndarray  # and the mean pressure over rho0 g (m)


def rest_column(scene: Scene, time: float = 1.0, hold: float = 0.2,
                sample: float = 0.01) -> RestingColumn:
    """Run a column ``time`` seconds from its initial state (no relaxation, no damping beyond
    the scene's own) and measure how still and how hydrostatic it is.

    The state is read every ``sample`` seconds: the highest particle over the whole run gives
    ``rise``; the pressures and positions of the samples in the last ``hold`` seconds are
    averaged for the hydrostatic fit (WCSPH pressure is noisy from step to step).
    """
    from fluidbench.pipeline import Simulation

    dt = scene.sph.dt
    every = max(1, round(sample / dt))
    samples = max(1, round(time / dt / every))
    held = max(1, min(samples, round(hold / dt / every)))
    g = float(np.linalg.norm(scene.sph.gravity))
    up = -np.asarray(scene.sph.gravity) / g
    surface = float((scene.positions @ up).max())
    sim = Simulation(scene.without_surface())
    rise, peak = -math.inf, 0.0
    positions, pressures = [], []
    try:
        for k in range(samples):
            sim.step(every)
            state = sim.state()
            rise = max(rise, float((state["position"] @ up).max()) - surface)
            if k >= samples - held:
                speed = np.linalg.norm(state["velocity"], axis=1)
                peak = max(peak, float(speed.max()))
                positions.append(state["position"])
                pressures.append(state["pressure"].astype(np.float64))
    finally:
        sim.release()
    position, pressure = np.mean(positions, axis=0), np.mean(pressures, axis=0)
    depth, head = pressure_profile(scene, position, pressure)
    return RestingColumn(time=samples * every * dt, dt=dt, mean_speed=float(speed.mean()),
                         max_speed=float(speed.max()), peak_speed=peak, rise=rise,
                         hydrostatic=hydrostatic_error(scene, position, pressure),
                         regions=hydrostatic_regions(scene, position, pressure),
                         depth=depth, pressure_head=head)


@dataclass(frozen=True)
class SettledColumn:
    hydrostatic: Hydrostatic  # of the pressure averaged over the hold, at the mean positions
    depth: np.ndarray  # bin centres below the free surface (m)
    pressure_head: np.ndarray  # mean pressure in each bin over rho0 g (m): the depth, ideally
    speed: float  # mean |v| over the hold (m/s): how still "settled" is
    relax_steps: int
    hold_steps: int


def settle_column(scene: Scene, relax_steps: int = 2000, damp_every: int = 50,
                  hold_steps: int = 1000, sample_every: int = 50, bins: int = 16
                  ) -> SettledColumn:
    """Settle a column and measure its pressure against rho0 g depth.

    A weakly compressible column released from a lattice does not come to rest by itself in
    any affordable time (its compression wave and the lattice's rearrangement keep it moving
    at a few cm/s), so it is settled by dynamic relaxation: ``relax_steps`` steps with every
    velocity zeroed each ``damp_every`` steps.  It then runs free for ``hold_steps`` steps,
    and the pressures and positions sampled every ``sample_every`` steps are averaged
    (WCSPH pressure is noisy particle by particle and from step to step).
    """
    from fluidbench.pipeline import Simulation

    sim = Simulation(scene.without_surface())
    try:
        for _ in range(max(1, relax_steps // damp_every)):
            sim.step(damp_every)
            sim.damp()
        positions, pressures, speeds = [], [], []
        for _ in range(max(1, hold_steps // sample_every)):
            sim.step(sample_every)
            state = sim.state()
            positions.append(state["position"])
            pressures.append(state["pressure"].astype(np.float64))
            speeds.append(float(np.linalg.norm(state["velocity"], axis=1).mean()))
    finally:
        sim.release()
    position, pressure = np.mean(positions, axis=0), np.mean(pressures, axis=0)
    fit = hydrostatic_error(scene, position, pressure)
    centre, head = pressure_profile(scene, position, pressure, bins)
    return SettledColumn(fit, centre, head, float(np.mean(speeds)), relax_steps,
                         hold_steps)


def martin_moyce() -> dict[str, np.ndarray]:
    """Martin, J. C. & Moyce, W. J. (1952), "An experimental study of the collapse of liquid
    columns on a rigid horizontal plane", Phil. Trans. R. Soc. A 244, 312-324,
    doi:10.1098/rsta.1952.0006, Figure 3 (n^2 = 2: column height 2a over base width a).

    Surge-front position Z = z / a against T = t sqrt(2 g / a) for two column sizes
    (``a_in``, inches), digitised as published with PySPH's examples (db_exp_data.py).  The
    file's header carries the citation.
    """
    text = resources.files("fluidbench").joinpath("data", "martin_moyce_1952.csv").read_text()
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    reader = csv.DictReader(rows)
    data = [(float(r["a_in"]), float(r["T"]), float(r["Z"])) for r in reader]
    a_in, t, z = (np.asarray(col) for col in zip(*data, strict=True))
    return {"a_in": a_in, "T": t, "Z": z}


@dataclass(frozen=True)
class SurgeFront:
    a: float  # initial column width (m)
    height: float  # initial column height H (m)
    T: np.ndarray  # non-dimensional times t sqrt(2 g / a) of the simulated samples
    Z: np.ndarray  # simulated front z / a
    mm_T: np.ndarray  # Martin & Moyce points within the simulated time (and before the wall)
    mm_Z: np.ndarray
    sim_Z_at_mm: np.ndarray  # the simulated front interpolated at mm_T
    mean_abs_error: float  # mean |Z_sim - Z_mm| at the Martin & Moyce times
    shallow_water_ratio: float  # max over t of (z - a) / (2 sqrt(g H) t): <= 1 physically


def front_position(scene: Scene, position: np.ndarray) -> float:
    """The surge front: the farthest particle along +x plus half a spacing (its own extent)."""
    return float(np.max(position[:, 0]) - scene.domain.min[0] + 0.5 * scene.spacing)


def surge_front(scene: Scene, times: np.ndarray, fronts: np.ndarray) -> SurgeFront:
    """Compare a dam-break's front positions ``fronts`` (m from the wall at domain.min x) at
    simulated ``times`` (s) with Martin & Moyce and with the shallow-water bound 2 sqrt(g H).

    The column is the scene's first fluid box; only data before the front reaches the far
    wall (z < domain extent minus h) are compared.
    """
    box = scene.fluid[0]
    a = box.max[0] - box.min[0]
    height = box.max[1] - box.min[1]
    g = float(np.linalg.norm(scene.sph.gravity))
    times, fronts = np.asarray(times, dtype=np.float64), np.asarray(fronts, dtype=np.float64)
    T = times * math.sqrt(2.0 * g / a)
    Z = fronts / a
    mm = martin_moyce()
    wall = (scene.domain.extent[0] - scene.sph.smoothing_length) / a
    before_wall = Z < wall
    t_end = T[before_wall].max() if before_wall.any() else 0.0
    keep = (mm["T"] >= T.min()) & (mm["T"] <= t_end)
    sim_at = np.interp(mm["T"][keep], T, Z)
    moving = times > 0
    ratio = np.max((fronts[moving] - a) / (2.0 * math.sqrt(g * height) * times[moving])) \
        if moving.any() else 0.0
    return SurgeFront(a=a, height=height, T=T, Z=Z, mm_T=mm["T"][keep], mm_Z=mm["Z"][keep],
                      sim_Z_at_mm=sim_at,
                      mean_abs_error=float(np.mean(np.abs(sim_at - mm["Z"][keep])))
                      if keep.any() else float("nan"),
                      shallow_water_ratio=float(ratio))


def front_errors(front: SurgeFront, times: tuple[float, float] = (1.0, 3.0)
                 ) -> list[tuple[float, float, float]]:
    """(a_in, T, Z / Z_mm - 1) at every Martin & Moyce time within ``times`` (T) that the
    simulated front reached, for both of their column sizes."""
    mm = martin_moyce()
    keep = (mm["T"] >= times[0]) & (mm["T"] <= times[1]) & (mm["T"] <= front.T.max())
    z = np.interp(mm["T"][keep], front.T, front.Z)
    return [(float(a), float(t), float(zs / zm - 1.0))
            for a, t, zs, zm in zip(mm["a_in"][keep], mm["T"][keep], z, mm["Z"][keep],
                                    strict=True)]


def run_surge_front(scene: Scene, t_end: float, samples: int = 40) -> SurgeFront:
    """Run a dam-break scene to ``t_end`` seconds, sampling the front ``samples`` times."""
    from fluidbench.pipeline import Simulation

    steps = max(1, round(t_end / scene.sph.dt))
    marks = np.unique(np.linspace(0, steps, samples + 1).round().astype(int))
    sim = Simulation(scene.without_surface())  # the front needs the particles alone
    times, fronts = [], []
    try:
        done = 0
        for mark in marks:
            if mark > done:
                sim.step(mark - done)
                done = mark
            times.append(sim.time)
            fronts.append(front_position(scene, sim.state()["position"].astype(np.float64)))
    finally:
        sim.release()
    return surge_front(scene, np.asarray(times), np.asarray(fronts))


def _local(scene: Scene, positions: np.ndarray | None) -> np.ndarray:
    if positions is None:
        return scene.positions - scene.domain.lo
    return np.asarray(positions, dtype=np.float64)


# --------------------------------------------------------------------------- surface


@dataclass(frozen=True)
class SurfaceError:
    samples: int
    area: float  # |A_mesh - A_exact| / A_exact
    volume: float  # |V_mesh - V_exact| / V_exact
    hausdorff: float  # symmetric Hausdorff distance to the exact surface, over the radius


def sphere_surface_error(samples: int, method: str = "classic", radius: float = 0.3,
                         centre: tuple[float, float, float] = (0.5, 0.5, 0.5)) -> SurfaceError:
    """Marching cubes on the GPU of the analytic field phi = 1 - |x - c| / R sampled S^3 over
    the unit cube (iso 0: the sphere of radius R) against the exact sphere.

    The mesh-to-sphere distance is exact at the mesh's sample points (vertices, edge midpoints,
    centroids); the sphere-to-mesh distance is to the nearest of those points, so it reads up
    to about a third of a triangle's size high (about 0.3 sample spacings).
    """
    from fluidbench.stages.field import SampleGrid, from_volume
    from fluidbench.stages.mesh import gpu_marching_cubes

    grid = SampleGrid.from_bounds((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), samples)
    c = np.asarray(centre)
    r = np.linalg.norm(grid.local_points() - c, axis=1)
    volume = (1.0 - r / radius).reshape((samples,) * 3, order="F")
    mesh = gpu_marching_cubes(from_volume(volume, grid.spacing), grid, 0.0,
                              registry.MESH_METHODS[method].vertex)
    points = mesh_points(mesh)
    to_sphere = np.abs(np.linalg.norm(points - c, axis=1) - radius)
    sphere = c + radius * _fibonacci_sphere(1000)
    from_sphere = nearest_distance(sphere, points)
    exact_area, exact_volume = 4.0 * math.pi * radius**2, 4.0 / 3.0 * math.pi * radius**3
    return SurfaceError(samples=samples,
                        area=abs(mesh.area() - exact_area) / exact_area,
                        volume=abs(abs(mesh.volume()) - exact_volume) / exact_volume,
                        hausdorff=float(max(to_sphere.max(), from_sphere.max())) / radius)


def mesh_distance(a: Any, b: Any) -> float:
    """Symmetric Hausdorff distance between two meshes, over their sample points."""
    pa, pb = mesh_points(a), mesh_points(b)
    if len(pa) == 0 or len(pb) == 0:
        return 0.0 if len(pa) == len(pb) else math.inf
    return float(max(nearest_distance(pa, pb).max(), nearest_distance(pb, pa).max()))


def simulation_surface_distance(scene: Scene, positions: np.ndarray, density: np.ndarray,
                                samples: int, fine: int, method: str = "classic") -> float:
    """Hausdorff distance between the mesh of a simulated state at S = ``samples`` and at
    S = ``fine`` (the stand-in for the converged surface), in units of h."""
    from fluidbench.stages.field import SampleGrid, gpu_field
    from fluidbench.stages.mesh import gpu_marching_cubes

    iso = scene.surface.iso if scene.surface is not None else 0.5
    meshes = []
    for s in (samples, fine):
        field = gpu_field(scene, positions, density, s)
        meshes.append(gpu_marching_cubes(field, SampleGrid.of_domain(scene.domain, s), iso,
                                         registry.MESH_METHODS[method].vertex))
    return mesh_distance(*meshes) / scene.sph.smoothing_length


def mesh_points(mesh: Any) -> np.ndarray:
    """Vertices, edge midpoints and centroids of a mesh's triangles."""
    v = mesh.vertices[mesh.faces]
    if len(v) == 0:
        return np.empty((0, 3))
    mids = 0.5 * (v + np.roll(v, -1, axis=1))
    return np.concatenate([mesh.vertices, mids.reshape(-1, 3), v.mean(axis=1)])


def nearest_distance(query: np.ndarray, points: np.ndarray) -> np.ndarray:
    """For every query point the distance to the nearest of ``points`` (a k-d tree: meshes at
    S = 128 have ~10^5 sample points, beyond a brute-force distance matrix)."""
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(points).query(query)
    return np.asarray(distance, dtype=np.float64)


def _fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / n)
    azimuth = math.pi * (1.0 + math.sqrt(5.0)) * k
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                     np.cos(polar)], axis=1)
