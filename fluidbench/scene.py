"""Scene: a TOML file turned into validated, frozen parameters.

This is the only module that knows the file format.  Every error names the key and the allowed
range.  A scene keeps the raw table it was built from so that sweeps and ``--set KEY=VALUE`` can
change one key and validate the whole scene again (:meth:`Scene.with_values`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fluidbench import kernels
from fluidbench.errors import SceneError

SCENE_DIR = Path(__file__).resolve().parent.parent / "experiments" / "scenes"

QUERIES = ("corner8", "cell27")
KEYS = ("linear", "morton")
SORTS = ("bitonic", "incremental", "counting")
MESH_METHODS = ("classic", "geometry", "compact")
BACKENDS = ("vertex", "compute")
SURFACE_BOUNDS = ("domain", "fluid")
#: where mesh normals come from: the field stage's SPH gradient, or differences of phi
SURFACE_NORMALS = ("gradient", "differences")
WALL_TERMS = ("touched", "all")  # which walls' terms the density and force passes evaluate


class QueryCoverageWarning(UserWarning):
    """The neighbourhood query cannot see the whole kernel support: the report's trade."""


# --------------------------------------------------------------------------- typed readers


class _Table:
    """Reads one TOML table, remembering which keys were used so unknown ones are errors."""

    def __init__(self, raw: Any, where: str, source: str) -> None:
        if not isinstance(raw, Mapping):
            raise SceneError(f"{source}: {where} must be a table")
        self.raw, self.where, self.source, self.used = raw, where, source, set()

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, message: str) -> SceneError:
        return SceneError(f"{self.source}: {self._name(key)} {message}")

    def has(self, key: str) -> bool:
        return key in self.raw

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.raw.get(key, default)

    def number(self, key: str, default: float | None = None, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None) -> float:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, "is required (a number)")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value}")
        if gt is not None and not value > gt:
            raise self.fail(key, f"= {value:g} is out of range: must be > {gt:g}")
        if ge is not None and not value >= ge:
            raise self.fail(key, f"= {value:g} is out of range: must be >= {ge:g}")
        if le is not None and not value <= le:
            raise self.fail(key, f"= {value:g} is out of range: must be <= {le:g}")
        return value

    def integer(self, key: str, default: int | None = None, *, ge: int = 1,
                le: int | None = None) -> int:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, "is required (an integer)")
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {type(value).__name__} {value!r}")
        if value < ge or (le is not None and value > le):
            upper = f" and <= {le}" if le is not None else ""
            raise self.fail(key, f"= {value} is out of range: must be >= {ge}{upper}")
        return value

    def vec3(self, key: str, default: Any = None) -> tuple[float, float, float]:
        value = self.get(key, default)
        if (not isinstance(value, list | tuple) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            raise self.fail(key, f"must be a list of 3 numbers, got {value!r}")
        if not all(math.isfinite(v) for v in value):
            raise self.fail(key, f"must be finite, got {value!r}")
        return (float(value[0]), float(value[1]), float(value[2]))

    def choice(self, key: str, options: tuple[str, ...], default: str) -> str:
        value = self.get(key, default)
        if value not in options:
            raise self.fail(key, f"= {value!r} is not one of {', '.join(options)}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def table(self, key: str) -> _Table:
        return _Table(self.get(key, {}), self._name(key), self.source)

    def finish(self) -> None:
        unknown = sorted(set(self.raw) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise self.fail(unknown[0], f"is not a known key (allowed here: {allowed})")


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class Domain:
    min: tuple[float, float, float]
    max: tuple[float, float, float]

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.min, dtype=np.float64)

    @property
    def extent(self) -> np.ndarray:
        return np.asarray(self.max, dtype=np.float64) - self.lo


@dataclass(frozen=True)
class SPH:
    smoothing_length: float
    rest_density: float
    speed_of_sound: float
    viscosity: float
    artificial_viscosity: float
    gravity: tuple[float, float, float]
    dt: float  # the fixed step, or with adaptive_dt the CFL step of the initial state
    wall_restitution: float
    cfl: float = kernels.CFL_NUMBER  # lambda in dt <= lambda h / (c + max |v|)
    adaptive_dt: bool = False  # dt = "cfl": the GPU picks each step's dt from the CFL bound
    # "touched": the walls the fluid cannot reach before the next check are compiled out;
    # "all": every wall's terms are always evaluated (what scene_cost compares against)
    walls: str = "touched"
    #: the solid walls: a continuum of fluid beyond them, or the fluid's own mirror images
    wall_model: str = "continuum"
    #: mirror walls: free slip, or no slip (the image moves against its particle)
    wall_condition: str = "free-slip"
    #: kernels normalised over the continuum, or over the scene's own lattice
    normalization: str = "continuum"
    #: Mueller's poly6 and spiky kernels, or Wendland C2 for the density and its gradient
    kernel: str = "mueller"


@dataclass(frozen=True)
class Grid:
    cells: tuple[int, int, int]
    query: str
    keys: str
    sort: str


@dataclass(frozen=True)
class FluidBox:
    min: tuple[float, float, float]
    max: tuple[float, float, float]
    spacing: float
    velocity: tuple[float, float, float]
    #: the lattice compressed along gravity to the Tait density of each depth below the box's
    #: top: water at rest in hydrostatic equilibrium, instead of weightless water let go
    hydrostatic: bool = False

    def lattice(self) -> np.ndarray:
        """Cell-centred cubic lattice: points at min + spacing * (i + 1/2) inside the box."""
        lo, hi = np.asarray(self.min), np.asarray(self.max)
        counts = np.floor((hi - lo) / self.spacing + 1e-9).astype(int)
        axes = [lo[a] + self.spacing * (0.5 + np.arange(counts[a])) for a in range(3)]
        grid = np.meshgrid(*axes, indexing="ij")
        return np.stack([g.reshape(-1) for g in grid], axis=1)


@dataclass(frozen=True)
class Surface:
    samples: int
    iso: float
    method: str
    reuse: float
    bounds: str
    every: int
    normals: str = "gradient"


@dataclass(frozen=True)
class Camera:
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov: float
    size: tuple[int, int]
    particles: bool


@dataclass(frozen=True)
class Scene:
    name: str
    domain: Domain
    sph: SPH
    grid: Grid
    fluid: tuple[FluidBox, ...]
    positions: np.ndarray  # (N, 3) float64, particle-id order
    velocities: np.ndarray  # (N, 3) float64
    particle_mass: float
    spacing: float
    surface: Surface | None
    camera: Camera
    backend: str
    raw: Mapping[str, Any]
    source: str

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def cell_size(self) -> np.ndarray:
        return self.domain.extent / np.asarray(self.grid.cells, dtype=np.float64)

    # ------------------------------------------------------------------ construction

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        """Load a scene file; a bare name (``dam-break``) means a shipped scene."""
        path = resolve(path)
        try:
            raw = tomllib.loads(path.read_text())
        except OSError as exc:
            raise SceneError(f"{path}: cannot read scene file ({exc.strerror})") from exc
        except tomllib.TOMLDecodeError as exc:
            raise SceneError(f"{path}: not valid TOML ({exc})") from exc
        return cls.from_dict(raw, source=str(path))

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "<scene>") -> Scene:
        return _parse(copy.deepcopy(dict(raw)), source)

    def with_values(self, values: Mapping[str, Any]) -> Scene:
        """A copy with dotted keys replaced (``{"grid.cells": 32, "sph.dt": 1e-4}``)."""
        raw = copy.deepcopy(dict(self.raw))
        for dotted, value in values.items():
            *tables, key = dotted.split(".")
            node = raw
            for table in tables:
                node = node.setdefault(table, {})
                if not isinstance(node, dict):
                    raise SceneError(f"{self.source}: {dotted} does not name a table key")
            node[key] = value
        return _parse(raw, self.source)

    def without_surface(self) -> Scene:
        """The same scene without its ``[surface]`` table: the physics alone (its query
        coverage was already warned about when the scene was made)."""
        if "surface" not in self.raw:
            return self
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", QueryCoverageWarning)
            return _parse({k: copy.deepcopy(v) for k, v in self.raw.items() if k != "surface"},
                          self.source)

    def scaled(self, n: int) -> Scene:
        """The same scene with about ``n`` particles: the spacing shrinks by s = (N/n)^(1/3),
        and h, the cell size and dt shrink with it (so h/spacing, h/cell and the CFL number
        are kept).  Only scenes made of ``[[fluid]]`` boxes can be scaled.

        s is rounded so that the first box holds a whole number of spacings along its
        shortest side: a box that its lattice does not fill leaves a gap at the wall (the
        scaled column then sloshed into it).  The cell count is rounded down, so a cell never
        shrinks below the scaled h / cell ratio and the query sees what it saw."""
        if self.raw.get("particles"):
            raise SceneError(f"{self.source}: a scene with [[particles]] tables cannot be scaled")
        s = (self.n / n) ** (1.0 / 3.0)
        box = self.fluid[0]
        counts = (np.asarray(box.max) - np.asarray(box.min)) / box.spacing
        shortest = float(counts.min())
        s = shortest / max(1, round(shortest / s))
        raw = copy.deepcopy(dict(self.raw))
        for box in raw["fluid"]:
            box["spacing"] = box["spacing"] * s
        raw["sph"]["smoothing_length"] = self.sph.smoothing_length * s
        if not self.sph.adaptive_dt:
            raw["sph"]["dt"] = self.sph.dt * s
        raw.setdefault("grid", {})["cells"] = [max(1, math.floor(c / s + 1e-9))
                                               for c in self.grid.cells]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", QueryCoverageWarning)
            return _parse(raw, self.source)


def resolve(path: str | Path) -> Path:
    candidate = Path(path)
    if not candidate.exists() and candidate.suffix == "" and (SCENE_DIR / f"{path}.toml").exists():
        return SCENE_DIR / f"{path}.toml"
    return candidate


def shipped_scenes() -> list[str]:
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml"))


def _parse(raw: dict[str, Any], source: str) -> Scene:
    top = _Table(raw, "", source)
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise top.fail("name", f"must be a non-empty string, got {name!r}")
    backend = top.choice("backend", BACKENDS, "vertex")

    d = top.table("domain")
    domain = Domain(d.vec3("min", [0.0, 0.0, 0.0]), d.vec3("max", [1.0, 1.0, 1.0]))
    if np.any(domain.extent <= 0):
        raise d.fail("max", f"= {list(domain.max)} must exceed domain.min = {list(domain.min)} "
                     "on every axis")
    d.finish()

    s = top.table("sph")
    dt_raw = s.get("dt")
    if isinstance(dt_raw, str) and dt_raw != "cfl":
        raise s.fail("dt", f'= {dt_raw!r} must be a number > 0 or "cfl" (the adaptive step '
                     "dt = lambda h / (c + max |v|))")
    sph = SPH(
        smoothing_length=s.number("smoothing_length", gt=0.0),
        rest_density=s.number("rest_density", 1000.0, gt=0.0),
        speed_of_sound=s.number("speed_of_sound", 20.0, gt=0.0),
        viscosity=s.number("viscosity", 0.0, ge=0.0),
        artificial_viscosity=s.number("artificial_viscosity", 0.1, ge=0.0, le=10.0),
        gravity=s.vec3("gravity", [0.0, -9.81, 0.0]),
        dt=1.0 if dt_raw == "cfl" else s.number("dt", gt=0.0),
        wall_restitution=s.number("wall_restitution", 0.0, ge=0.0, le=1.0),
        cfl=s.number("cfl", kernels.CFL_NUMBER, gt=0.0, le=1.0),
        adaptive_dt=dt_raw == "cfl",
        walls=s.choice("walls", WALL_TERMS, "touched"),
        wall_model=s.choice("wall_model", kernels.WALL_MODELS, "continuum"),
        wall_condition=s.choice("wall_condition", kernels.WALL_CONDITIONS, "free-slip"),
        normalization=s.choice("normalization", kernels.NORMALIZATIONS, "continuum"),
        kernel=s.choice("kernel", kernels.KERNELS, "mueller"),
    )
    if sph.wall_condition == "no-slip" and sph.wall_model != "mirror":
        raise s.fail("wall_condition", '= "no-slip" needs wall_model = "mirror" (the continuum '
                     "beyond a wall has no velocity)")
    if sph.kernel == "wendland" and sph.wall_model != "mirror":
        raise s.fail("kernel", '= "wendland" needs wall_model = "mirror" (the continuum walls '
                     "are integrals of the poly6 and spiky kernels)")
    if sph.smoothing_length > float(np.min(domain.extent)):
        raise s.fail("smoothing_length", f"= {sph.smoothing_length:g} is out of range: must be "
                     f"<= the smallest domain extent {float(np.min(domain.extent)):g}")
    s.finish()

    g = top.table("grid")
    cells_raw = g.get("cells", 16)
    if isinstance(cells_raw, list):
        cells = tuple(_Table({"cells": c}, g.where, source).integer("cells", ge=1, le=1024)
                      for c in cells_raw)
        if len(cells) != 3:
            raise g.fail("cells", f"must be an integer or a list of 3 integers, got {cells_raw!r}")
    else:
        c = _Table({"cells": cells_raw}, g.where, source).integer("cells", ge=1, le=1024)
        cells = (c, c, c)
    grid = Grid(cells=cells, query=g.choice("query", QUERIES, "corner8"),  # type: ignore[arg-type]
                keys=g.choice("keys", KEYS, "linear"), sort=g.choice("sort", SORTS, "bitonic"))
    g.finish()

    boxes, positions, velocities, spacings = [], [], [], []
    fluid_raw = top.get("fluid", [])
    if not isinstance(fluid_raw, list):
        raise top.fail("fluid", "must be an array of tables ([[fluid]])")
    for index, item in enumerate(fluid_raw):
        f = _Table(item, f"fluid[{index}]", source)
        box = FluidBox(f.vec3("min"), f.vec3("max"), f.number("spacing", gt=0.0),
                       f.vec3("velocity", [0.0, 0.0, 0.0]), f.boolean("hydrostatic", False))
        if box.hydrostatic and np.count_nonzero(sph.gravity) != 1:
            raise f.fail("hydrostatic", f"= true needs gravity along one axis, got sph.gravity "
                         f"= {list(sph.gravity)}")
        f.finish()
        lo, hi = np.asarray(box.min), np.asarray(box.max)
        if np.any(lo < domain.lo) or np.any(hi > domain.lo + domain.extent):
            raise f.fail("min", f"/max = {list(box.min)}..{list(box.max)} lies outside the domain "
                         f"{list(domain.min)}..{list(domain.max)}")
        points = box.lattice()
        if box.hydrostatic and len(points):
            points = hydrostatic_lattice(points, box, sph)
        if len(points) == 0:
            raise f.fail("max", f"box {list(box.min)}..{list(box.max)} holds no particle at "
                         f"spacing {box.spacing:g}: each extent must be >= spacing")
        boxes.append(box)
        positions.append(points)
        velocities.append(np.broadcast_to(np.asarray(box.velocity), points.shape))
        spacings.append((f, box.spacing))

    particles_raw = top.get("particles", [])
    if not isinstance(particles_raw, list):
        raise top.fail("particles", "must be an array of tables ([[particles]])")
    for index, item in enumerate(particles_raw):
        p = _Table(item, f"particles[{index}]", source)
        pos = _point_list(p, "position", None)
        vel = _point_list(p, "velocity", np.zeros_like(pos))
        if vel.shape != pos.shape:
            raise p.fail("velocity", f"must have the same shape as position {pos.shape}, "
                         f"got {vel.shape}")
        if p.has("spacing") or not spacings:
            spacings.append((p, p.number("spacing", gt=0.0)))
        p.finish()
        outside = np.any((pos < domain.lo) | (pos > domain.lo + domain.extent), axis=1)
        if outside.any():
            first = int(np.argmax(outside))
            raise p.fail("position", f"[{first}] = {pos[first].tolist()} lies outside the domain "
                         f"{list(domain.min)}..{list(domain.max)}")
        positions.append(pos)
        velocities.append(vel)

    if not positions:
        raise top.fail("fluid", "is required: at least one [[fluid]] box or [[particles]] table")
    spacing = spacings[0][1]
    for table, other in spacings[1:]:
        if not math.isclose(other, spacing, rel_tol=1e-12):
            raise table.fail("spacing", f"= {other:g} must equal the first spacing {spacing:g} "
                             "(one particle mass m = rest_density * spacing^3 per scene)")
    if sph.normalization == "lattice" and sph.smoothing_length <= spacing * (1 + 1e-9):
        raise s.fail("normalization", f'= "lattice" needs smoothing_length '
                     f"{sph.smoothing_length:g} > the spacing {spacing:g} (a lattice with no "
                     "neighbour within h has no gradient to normalise)")

    surface = None
    if top.has("surface"):
        u = top.table("surface")
        surface = Surface(
            samples=u.integer("samples", 64, ge=2, le=1024),
            iso=u.number("iso", 0.5),
            method=u.choice("method", MESH_METHODS, "classic"),
            reuse=u.number("reuse", 0.0, ge=0.0),
            bounds=u.choice("bounds", SURFACE_BOUNDS, "domain"),
            every=u.integer("every", 1, ge=1),
            normals=u.choice("normals", SURFACE_NORMALS, "gradient"),
        )
        u.finish()

    c = top.table("camera")
    centre = (domain.lo + 0.5 * domain.extent).tolist()
    radius = float(np.linalg.norm(domain.extent))
    size = c.get("size", [640, 480])
    if (not isinstance(size, list) or len(size) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 8192
                   for v in size)):
        raise c.fail("size", f"must be [width, height], integers 1..8192, got {size!r}")
    eye_default = [centre[0] + 0.9 * radius, centre[1] + 0.6 * radius, centre[2] + 1.3 * radius]
    camera = Camera(eye=c.vec3("eye", eye_default), target=c.vec3("target", centre),
                    up=c.vec3("up", [0.0, 1.0, 0.0]),
                    fov=c.number("fov", 40.0, gt=0.0, le=170.0),
                    size=(size[0], size[1]), particles=c.boolean("particles", False))
    c.finish()
    top.finish()

    pos_all = np.concatenate(positions).astype(np.float64)
    vel_all = np.concatenate(velocities).astype(np.float64)
    if sph.adaptive_dt:
        max_speed = float(np.max(np.linalg.norm(vel_all, axis=1)))
        sph = dataclasses.replace(sph, dt=kernels.stable_dt(sph, max_speed))
    scene = Scene(name=name, domain=domain, sph=sph, grid=grid, fluid=tuple(boxes),
                  positions=pos_all, velocities=vel_all,
                  particle_mass=sph.rest_density * spacing**3, spacing=spacing,
                  surface=surface, camera=camera, backend=backend, raw=raw, source=source)
    _warn_coverage(scene)
    return scene


def hydrostatic_lattice(points: np.ndarray, box: FluidBox, sph: SPH) -> np.ndarray:
    """The box's lattice compressed along gravity so that each layer's spacing is the
    spacing over rho(d) / rho0, rho(d) the Tait density that carries rho0 g d at depth d
    below the box's top; the bottom layer keeps its place.

    With the uncompressed depth s and the compressed depth d, mass conservation
    ds = (rho(d) / rho0) dd, rho(d) = rho0 (1 + k d)^(1/gamma), k = rho0 g / B, integrates to
    d(s) = ((1 + k (1 + 1/gamma) s)^(gamma / (gamma + 1)) - 1) / k.
    """
    axis = int(np.flatnonzero(sph.gravity)[0])
    g = abs(sph.gravity[axis])
    down = 1.0 if sph.gravity[axis] > 0 else -1.0
    lo, hi = box.min[axis], box.max[axis]
    top, bottom = (hi, lo) if down < 0 else (lo, hi)
    gamma = kernels.GAMMA
    k = sph.rest_density * g / kernels.tait_b(sph.rest_density, sph.speed_of_sound)

    def depth(s: np.ndarray) -> np.ndarray:
        return ((1.0 + k * (1.0 + 1.0 / gamma) * s) ** (gamma / (gamma + 1.0)) - 1.0) / k

    column = depth(np.asarray(hi - lo))
    out = np.array(points, dtype=np.float64, copy=True)
    s = np.abs(top - out[:, axis])
    out[:, axis] = bottom - down * (column - depth(s))
    return out


def _point_list(table: _Table, key: str, default: np.ndarray | None) -> np.ndarray:
    value = table.get(key, None)
    if value is None:
        if default is None:
            raise table.fail(key, "is required: a list of [x, y, z] points")
        return default
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise table.fail(key, "must be a list of [x, y, z] points") from exc
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise table.fail(key, f"must be a non-empty list of [x, y, z] points, got shape "
                         f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise table.fail(key, "must be finite")
    return arr


def coverage_limit(query: str) -> float:
    """The largest h / cell size the query sees whole: corner8 h <= cell/2, cell27 h <= cell."""
    return 0.5 if query == "corner8" else 1.0


def _warn_coverage(scene: Scene) -> None:
    cell = float(np.min(scene.cell_size))
    limit = coverage_limit(scene.grid.query)
    h = scene.sph.smoothing_length
    if h > limit * cell * (1 + 1e-9):
        warnings.warn(
            f"{scene.source}: grid.query = {scene.grid.query!r} covers h <= {limit:g} x cell "
            f"= {limit * cell:g}, but h = {h:g}: neighbours beyond the queried cells are "
            f"missed (the report's speed/accuracy trade)",
            QueryCoverageWarning, stacklevel=3)
