"""Scene: a TOML file turned into validated, frozen parameters.

This is the only module that knows the file format.  Every error names the key and the allowed
range.  A scene keeps the raw table it was built from so that sweeps and ``--set KEY=VALUE`` can
change one key and validate the whole scene again (:meth:`Scene.with_values`).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fluidbench import kernels, registry
from fluidbench.errors import SceneError
from fluidbench.limits import (
    FLOAT32_SAFE,
    HALF_MAX,
    HALF_STEP,
    MAX_CELLS,
    MAX_FRAME,
    MAX_PARTICLES,
    MAX_SAMPLES,
)
from fluidbench.registry import names
from fluidbench.shipped import SCENE_DIR
from fluidbench.tables import Table, read_toml

#: The finest h relative to the domain's largest extent: float32 positions over the extent
#: resolve about extent / 2^24, and h spans at least 2^8 of those steps.
H_RESOLUTION = 2.0**-16
#: Particles that start closer than this fraction of the spacing are warned about: the same
#: particle twice (a point on a lattice site), which starts a density and pressure spike.
COINCIDENT = 0.01


class CoincidentParticlesWarning(UserWarning):
    """Two particles start (nearly) on top of each other: legal, but rarely what was meant."""


class QueryCoverageWarning(UserWarning):
    """The neighbourhood query cannot see the whole kernel support: the report's trade."""


def _Table(raw: Any, where: str, source: str) -> Table:
    """A scene table: its errors are :class:`SceneError`."""
    return Table(raw, where, source, SceneError)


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
    backend: str = "vertex"  # the keys, sort, reorder and index: the scene's unless given


@dataclass(frozen=True)
class FluidBox:
    min: tuple[float, float, float]
    max: tuple[float, float, float]
    spacing: float
    velocity: tuple[float, float, float]
    #: the lattice compressed along gravity to the Tait density of each depth below the box's
    #: top: water at rest in hydrostatic equilibrium, instead of weightless water let go
    hydrostatic: bool = False

    def counts(self) -> np.ndarray:
        """Lattice points per axis (float: a count too large for an integer stays a count)."""
        extent = np.asarray(self.max) - np.asarray(self.min)
        return np.floor(extent / self.spacing + 1e-9)

    def count(self) -> float:
        return float(np.prod(self.counts()))

    def overlaps(self, other: FluidBox) -> bool:
        """Whether the two boxes share a volume (touching faces do not)."""
        lo = np.maximum(self.min, other.min)
        hi = np.minimum(self.max, other.max)
        return bool(np.all(hi > lo))

    def lattice(self) -> np.ndarray:
        """Cell-centred cubic lattice: points at min + spacing * (i + 1/2) inside the box."""
        lo = np.asarray(self.min)
        counts = self.counts().astype(int)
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
    backend: str = "vertex"  # the field's passes: the scene's backend unless given


@dataclass(frozen=True)
class Gpu:
    """How the passes hold and compute their numbers: ``precision`` of the neighbour sums'
    arithmetic, ``storage`` of the arrays they gather (registry.PRECISIONS, STORAGES)."""

    precision: str = "highp"
    storage: str = "f32"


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
    gpu: Gpu = Gpu()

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
        return cls.from_dict(read_toml(path, SceneError, "scene file"), source=str(path))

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
        shortest = self._shortest()
        across = self._across(n)
        try:
            return self._scaled_by(shortest / across)
        except SceneError as exc:
            if across >= shortest:  # finer than the scene: its own limits, as they are
                raise
            reason = str(exc).removeprefix(f"{self.source}: ")
            with warnings.catch_warnings():  # the coarser scenes tried on the way say nothing
                warnings.simplefilter("ignore")
                found = next(((k, scene.n) for k in range(across + 1, math.ceil(shortest) + 1)
                              if (scene := self._scaled_or_none(shortest / k)) is not None),
                             None)
            if found is None:
                raise
            k, fewest = found
            # the smallest n whose rounding reaches k spacings across (round(shortest / s)
            # >= k from s <= shortest / (k - 1/2)), stepped up past rounding's ties
            least = max(2, math.floor(self.n * ((k - 0.5) / shortest) ** 3) - 1)
            while self._across(least) < k:
                least += 1
            raise ScaleError(f"{self.source}: about {n} particles is fewer than this scene "
                             f"scales to (scaled to {n}: {reason}); the fewest is {fewest}, "
                             f"from about {least}", least, fewest, reason) from exc

    def _shortest(self) -> float:
        """The first fluid box's shortest side, in spacings."""
        box = self.fluid[0]
        return float(((np.asarray(box.max) - np.asarray(box.min)) / box.spacing).min())

    def _across(self, n: int) -> int:
        """Spacings across the first box's shortest side in the scene scaled to about n."""
        shortest = self._shortest()
        return max(1, round(shortest / (self.n / n) ** (1.0 / 3.0)))

    def _scaled_or_none(self, s: float) -> Scene | None:
        try:
            return self._scaled_by(s)
        except SceneError:
            return None

    def _scaled_by(self, s: float) -> Scene:
        """The scene with its spacing, h, cell size and dt times ``s``."""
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


class ScaleError(SceneError):
    """A scene scaled to fewer particles than it can hold (its h past the domain, say):
    ``least`` is the smallest count asked for that it scales to, ``fewest`` the count of
    particles it then holds."""

    def __init__(self, message: str, least: int = 0, fewest: int = 0, reason: str = "") -> None:
        super().__init__(message, least, fewest, reason)
        self.least, self.fewest, self.reason = least, fewest, reason

    def __str__(self) -> str:
        return str(self.args[0])


class ShippedSceneWarning(UserWarning):
    """A bare scene name took the shipped scene, though a folder of that name is here."""


def resolve(path: str | Path) -> Path:
    """A scene file: a path, or a bare name (no folder, no suffix) of a shipped scene.

    A bare name that is both a shipped scene and a file here is refused (say ``./NAME`` for
    the file); a folder of that name cannot be a scene, so the shipped one is taken and a
    warning says so.  A path that does not exist is refused here, with the nearest shipped
    name when it looks like a misspelt one."""
    text = str(path)
    candidate = Path(path)
    shipped = shipped_scenes()
    if not text.strip():
        raise SceneError(f"scene {text!r}: empty; give a scene file or the name of a shipped "
                         f"scene ({', '.join(shipped)})")
    if text in shipped:
        where = SCENE_DIR / f"{text}.toml"
        if candidate.is_file():
            raise SceneError(f"scene {text}: is both a shipped scene ({where}) and the file "
                             f"./{text} here; give ./{text} for the file or {where} for the "
                             "shipped one")
        if candidate.exists():
            warnings.warn(f"scene {text}: took the shipped scene {where}, not the folder "
                          f"./{text}", ShippedSceneWarning, stacklevel=3)
        return where
    if not candidate.exists() and candidate.is_symlink():
        raise SceneError(f"scene file {text}: cannot read it: a link that leads to no file "
                         "(broken, or a loop)")
    if not candidate.exists():
        bare = candidate.parent == Path(".") and candidate.suffix in ("", ".toml")
        close = difflib.get_close_matches(candidate.stem, shipped, n=1) if bare else []
        hint = f"; did you mean {close[0]}?" if close else ""
        raise SceneError(f"scene file {text}: cannot read it: no such file, and no shipped "
                         f"scene is called that{hint} (shipped: {', '.join(shipped)})")
    return candidate


def shipped_scenes() -> list[str]:
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml"))


def _parse(raw: dict[str, Any], source: str) -> Scene:
    top = _Table(raw, "", source)
    name = top.get("name", Path(source).stem)
    if (not isinstance(name, str) or not name.strip() or len(name) > 100
            or not name.isprintable()):
        # it names progress, figures' lines and messages: one line of printable text
        raise top.fail("name", f"must be 1..100 printable characters on one line, got "
                       f"{_short(name)}")
    backend = top.choice("backend", names(registry.BACKENDS), "vertex")

    d = top.table("domain")
    domain = Domain(d.vec3("min", [0.0, 0.0, 0.0]), d.vec3("max", [1.0, 1.0, 1.0]))
    if np.any(domain.extent <= 0):
        raise d.fail("max", f"= {list(domain.max)} must exceed domain.min = {list(domain.min)} "
                     "on every axis")
    for key, corner in (("min", domain.min), ("max", domain.max)):
        if max(abs(v) for v in corner) > FLOAT32_SAFE:
            raise d.fail(key, f"= {list(corner)} is out of range: each within "
                              f"+-{FLOAT32_SAFE:g} (float32 shader arithmetic)")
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
        walls=s.choice("walls", names(registry.WALL_TERMS), "touched"),
        wall_model=s.choice("wall_model", names(registry.WALL_MODELS), "continuum"),
        wall_condition=s.choice("wall_condition", names(registry.WALL_CONDITIONS), "free-slip"),
        normalization=s.choice("normalization", names(registry.NORMALIZATIONS), "continuum"),
        kernel=s.choice("kernel", names(registry.KERNELS), "mueller"),
    )
    if sph.wall_condition != "free-slip" and sph.wall_model != "mirror":
        raise s.fail("wall_condition", f'= "{sph.wall_condition}" needs wall_model = "mirror" '
                     "(the continuum beyond a wall has no velocity)")
    if sph.kernel == "wendland" and sph.wall_model != "mirror":
        raise s.fail("kernel", '= "wendland" needs wall_model = "mirror" (the continuum walls '
                     "are integrals of the poly6 and spiky kernels)")
    if sph.smoothing_length > float(np.min(domain.extent)):
        raise s.fail("smoothing_length", f"= {sph.smoothing_length:g} is out of range: must be "
                     f"<= the smallest domain extent {float(np.min(domain.extent)):g}")
    _check_float32_sph(s, sph, domain)
    s.finish()

    g = top.table("grid")
    cells_raw = g.get("cells", 16)
    if isinstance(cells_raw, list):
        cells = tuple(_Table({"cells": c}, g.where, source).integer("cells", ge=1, le=MAX_CELLS)
                      for c in cells_raw)
        if len(cells) != 3:
            raise g.fail("cells", f"must be an integer or a list of 3 integers, got {cells_raw!r}")
    else:
        c = _Table({"cells": cells_raw}, g.where, source).integer("cells", ge=1, le=MAX_CELLS)
        cells = (c, c, c)
    grid = Grid(cells=cells, query=g.choice("query", names(registry.QUERIES), "corner8"),  # type: ignore[arg-type]
                keys=g.choice("keys", names(registry.KEYS), "linear"),
                sort=g.choice("sort", names(registry.SORTS), "bitonic"),
                backend=g.choice("backend", names(registry.BACKENDS), backend))
    g.finish()

    boxes, positions, velocities, spacings = [], [], [], []
    sources: list[Table] = []  # the table each block of positions came from
    fluid_raw = top.get("fluid", [])
    if not isinstance(fluid_raw, list):
        raise top.fail("fluid", "must be an array of tables ([[fluid]])")
    total = 0.0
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
            raise f.fail("min", f"and max = {list(box.min)}..{list(box.max)} lie outside the "
                         f"domain {list(domain.min)}..{list(domain.max)}")
        # counted before the lattice is made: a fine spacing in a large box would otherwise
        # allocate its points before any limit is checked
        total += box.count()
        if total > MAX_PARTICLES:
            raise f.fail("spacing", f"= {box.spacing:g} gives {box.count():.3g} particles in "
                         f"this box: a scene holds at most {MAX_PARTICLES} in all")
        for other_index, other in enumerate(boxes):
            if other.overlaps(box):
                raise f.fail("min", f"and max = {list(box.min)}..{list(box.max)} overlap "
                             f"fluid[{other_index}] ({list(other.min)}..{list(other.max)}): "
                             "fluid boxes must not overlap (their lattices would put particles "
                             "on top of each other)")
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
        sources.append(f)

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
        total += len(pos)
        if total > MAX_PARTICLES:
            raise p.fail("position", f"brings the scene to {int(total)} particles: at most "
                         f"{MAX_PARTICLES}")
        positions.append(pos)
        velocities.append(vel)
        sources.append(p)

    if not positions:
        raise top.fail("fluid", "is required: at least one [[fluid]] box or [[particles]] table")
    spacing = spacings[0][1]
    for table, other in spacings[1:]:
        if not math.isclose(other, spacing, rel_tol=1e-12):
            raise table.fail("spacing", f"= {other:g} must equal the first spacing {spacing:g} "
                             "(one particle mass m = rest_density * spacing^3 per scene)")
    if sph.rest_density * spacing**3 < 1.0 / FLOAT32_SAFE:
        low = (1.0 / (FLOAT32_SAFE * sph.rest_density)) ** (1.0 / 3.0)
        raise spacings[0][0].fail("spacing", f"= {spacing:g} is out of range: must be >= "
                                  f"{low:.3g} (the particle mass rest_density * spacing^3 "
                                  "within float32)")
    if sph.normalization == "lattice" and sph.smoothing_length <= spacing * (1 + 1e-9):
        raise s.fail("normalization", f'= "lattice" needs smoothing_length '
                     f"{sph.smoothing_length:g} > the spacing {spacing:g} (a lattice with no "
                     "neighbour within h has no gradient to normalise)")

    surface = None
    if top.has("surface"):
        u = top.table("surface")
        surface = Surface(
            samples=u.integer("samples", 64, ge=2, le=MAX_SAMPLES),
            iso=u.number("iso", 0.5, ge=-FLOAT32_SAFE, le=FLOAT32_SAFE),
            method=u.choice("method", names(registry.MESH_METHODS), "classic"),
            reuse=u.number("reuse", 0.0, ge=0.0, le=FLOAT32_SAFE),
            bounds=u.choice("bounds", names(registry.SURFACE_BOUNDS), "domain"),
            every=u.integer("every", 1, ge=1),
            normals=u.choice("normals", names(registry.SURFACE_NORMALS), "gradient"),
            backend=u.choice("backend", names(registry.BACKENDS), backend),
        )
        u.finish()

    q = top.table("gpu")
    gpu = Gpu(precision=q.choice("precision", names(registry.PRECISIONS), "highp"),
              storage=q.choice("storage", names(registry.STORAGES), "f32"))
    if gpu.storage == "f16":
        _check_half_storage(q, backend, grid, domain, sph, surface)
    q.finish()

    c = top.table("camera")
    centre = (domain.lo + 0.5 * domain.extent).tolist()
    radius = float(np.linalg.norm(domain.extent))
    size = c.get("size", [640, 480])
    if (not isinstance(size, list) or len(size) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_FRAME
                   for v in size)):
        raise c.fail("size", f"must be [width, height], integers 1..{MAX_FRAME}, got {size!r}")
    eye_default = [centre[0] + 0.9 * radius, centre[1] + 0.6 * radius, centre[2] + 1.3 * radius]
    camera = Camera(eye=c.vec3("eye", eye_default), target=c.vec3("target", centre),
                    up=c.vec3("up", [0.0, 1.0, 0.0]),
                    fov=c.number("fov", 40.0, gt=0.0, le=170.0),
                    size=(size[0], size[1]), particles=c.boolean("particles", False))
    _check_camera(c, camera)
    c.finish()
    top.finish()

    pos_all = np.concatenate(positions).astype(np.float64)
    vel_all = np.concatenate(velocities).astype(np.float64)
    _check_particles(sources, [len(block) for block in positions], pos_all, vel_all, spacing, sph)
    if sph.adaptive_dt:
        max_speed = float(np.max(np.linalg.norm(vel_all, axis=1)))
        sph = dataclasses.replace(sph, dt=kernels.stable_dt(sph, max_speed))
    scene = Scene(name=name, domain=domain, sph=sph, grid=grid, fluid=tuple(boxes),
                  positions=pos_all, velocities=vel_all,
                  particle_mass=sph.rest_density * spacing**3, spacing=spacing,
                  surface=surface, camera=camera, backend=backend, raw=raw, source=source,
                  gpu=gpu)
    _check_shader_constants(s, spacings[0][0], scene)
    _warn_coverage(scene)
    return scene


#: The scene keys each float shader constant comes from, to name them when one leaves float32.
_CONSTANT_KEYS = {
    "H": "smoothing_length", "POLY6_COEF": "smoothing_length", "SPIKY_COEF": "smoothing_length",
    "WENDLAND_COEF": "smoothing_length", "WENDLAND_GRAD_COEF": "smoothing_length",
    "VISC_COEF": "smoothing_length", "EOS_B": "speed_of_sound", "VISCOSITY": "viscosity",
    "DENSITY_NORM": "normalization", "GRADIENT_NORM": "normalization", "RHO0": "rest_density",
    "SOUND_SPEED": "speed_of_sound", "ARTIFICIAL_VISCOSITY": "artificial_viscosity",
    "RESTITUTION": "wall_restitution", "CFL": "cfl", "DT_MAX": "dt",
}
#: The constants derived from the scene that the density and its divisions need: one float32
#: flushed to zero would make every density zero.  (A stiffness, a viscosity or any value the
#: user gave may be as small as they like: float32's zero is then the term they asked for.)
_DERIVED = ("POLY6_COEF", "SPIKY_COEF", "WENDLAND_COEF", "WENDLAND_GRAD_COEF", "VISC_COEF",
            "MASS", "DENSITY_NORM", "GRADIENT_NORM")


def _check_shader_constants(s: Table, particles: Table, scene: Scene) -> None:
    """Every float constant the shaders are compiled with, and the products of the particle
    mass with the kernel constants that the passes form first, lie within float32's safe
    range (each key is bounded by itself above; these are their combinations)."""
    defines = kernels.shader_defines(scene)
    mass = defines["MASS"]
    values = {k: v for k, v in defines.items() if isinstance(v, float)}
    for name in ("POLY6_COEF", "SPIKY_COEF", "WENDLAND_COEF", "WENDLAND_GRAD_COEF", "VISC_COEF"):
        values[f"MASS * {name}"] = mass * defines[name]
    for name, value in values.items():
        where = name.split(" * ")[-1]
        low = 1.0 / FLOAT32_SAFE if where in _DERIVED else 0.0
        if value != 0.0 and not low <= abs(value) <= FLOAT32_SAFE:
            what = (f"the shader constant {name} = {value:.3g} is out of range: must lie "
                    f"within {low or 1.0 / FLOAT32_SAFE:g} .. {FLOAT32_SAFE:g} in magnitude "
                    "(float32)")
            if name == "MASS" or name.startswith("MASS *"):
                raise particles.fail("spacing", f"= {scene.spacing:g} with sph.rest_density = "
                                     f"{scene.sph.rest_density:g}: {what}")
            key = _CONSTANT_KEYS[where]
            raise s.fail(key, f"= {_sph_value(scene.sph, key)}: {what}")


def _sph_value(sph: SPH, key: str) -> str:
    value = getattr(sph, key)
    return repr(value) if isinstance(value, str) else f"{value:g}"


#: The finest position step of half storage, relative to h: a neighbour's distance is
#: resolved to a tenth of h or the scene is refused.
HALF_POSITION = 0.1
#: The density above rest whose Tait pressure half storage must still hold (weakly
#: compressible SPH keeps density within about 1 % of rest; 10 % is a shock's reach).
HALF_COMPRESSION = 1.1


def half_position_step(domain: Domain) -> float:
    """The coarsest spacing of half floats over domain-local positions: that of the largest
    extent (positions lie in 0 .. extent)."""
    top = float(np.max(domain.extent))
    return 2.0 ** math.floor(math.log2(top)) * HALF_STEP


def _check_half_storage(q: Table, backend: str, grid: Grid, domain: Domain, sph: SPH,
                        surface: Surface | None) -> None:
    """``storage = "f16"``: the arrays the passes gather are half-float textures, which only
    the vertex passes read; a scene half floats cannot represent is refused."""
    if backend != "vertex":
        raise q.fail("storage", f'= "f16" needs backend = "vertex", got {backend!r} (the '
                     "compute twins read float32 storage buffers and rgba32f images)")
    if grid.backend != "vertex":
        raise q.fail("storage", f'= "f16" needs grid.backend = "vertex", got '
                     f"{grid.backend!r} (the compute keys and reorder read float32 storage "
                     "buffers)")
    if surface is not None and surface.backend != "vertex":
        raise q.fail("storage", f'= "f16" needs surface.backend = "vertex", got '
                     f"{surface.backend!r} (the compute field reads float32 storage buffers)")
    if surface is not None and surface.reuse > 0.0:
        raise q.fail("storage", '= "f16" needs surface.reuse = 0 (field reuse compares each '
                     "particle with its reference against eps, and half floats would round "
                     "positions and densities in steps coarser than a small eps)")
    step = half_position_step(domain)
    h = sph.smoothing_length
    if step > HALF_POSITION * h:
        raise q.fail("storage", f'= "f16" cannot hold this scene: half floats resolve '
                     f"positions up to the largest extent {float(np.max(domain.extent)):g} in "
                     f"steps of {step:.3g}, coarser than a tenth of h = {h:g} (use f32, or a "
                     "smaller domain)")
    pressure = kernels.tait_pressure(HALF_COMPRESSION * sph.rest_density, sph.rest_density,
                                     sph.speed_of_sound)
    if max(pressure, HALF_COMPRESSION * sph.rest_density) > HALF_MAX:
        raise q.fail("storage", f'= "f16" cannot hold this scene: a density 10 % above '
                     f"rest gives a pressure of {pressure:.3g} Pa, beyond half floats' "
                     f"{HALF_MAX:g} (use f32, or a lower sph.speed_of_sound or rest_density)")


def _check_float32_sph(s: Table, sph: SPH, domain: Domain) -> None:
    """The physics constants the shaders form from ``[sph]`` stay finite and normal in
    float32 (kernels.shader_defines), and a fixed step can meet the CFL bound at all."""
    rho0 = sph.rest_density
    if not 1.0 / FLOAT32_SAFE**0.5 <= rho0 <= FLOAT32_SAFE**0.5:
        raise s.fail("rest_density", f"= {rho0:g} is out of range: must lie in "
                     f"{1.0 / FLOAT32_SAFE**0.5:g} .. {FLOAT32_SAFE**0.5:g} (rho^2 within "
                     "float32)")
    h = sph.smoothing_length
    # the steepest kernel constant is the viscosity Laplacian's, 45 / (pi h^5)
    h_min = max((45.0 / (math.pi * FLOAT32_SAFE)) ** 0.2,
                float(np.max(domain.extent)) * H_RESOLUTION)
    if h < h_min:
        raise s.fail("smoothing_length", f"= {h:g} is out of range: must be >= {h_min:.3g} "
                     "(kernel constants such as 45 / (pi h^5) within float32, and h at least "
                     f"{1 / H_RESOLUTION:g}th of the domain's largest extent, which float32 "
                     "positions resolve)")
    # the scene's own coordinates are float64: far from the origin they step coarsely, and
    # a lattice there is only as regular as that step allows (1 % of h at the least)
    far = max(abs(v) for v in (*domain.min, *domain.max))
    step = float(np.spacing(far))
    if h < 100.0 * step:
        raise s.fail("smoothing_length", f"= {h:g} is out of range: float64 coordinates near "
                     f"the domain's corner {far:g} step by {step:.3g}, which must be at most "
                     "1 % of h; move the domain nearer the origin")
    c_max = math.sqrt(kernels.GAMMA * FLOAT32_SAFE / rho0)
    if sph.speed_of_sound > c_max:
        raise s.fail("speed_of_sound", f"= {sph.speed_of_sound:g} is out of range: must be <= "
                     f"{c_max:.3g} (the Tait stiffness rho0 c^2 / gamma within float32)")
    for key, value in (("viscosity", sph.viscosity),
                       ("gravity", max(abs(g) for g in sph.gravity))):
        if value > FLOAT32_SAFE**0.5:
            raise s.fail(key, f"= {value:g} is out of range: must be <= {FLOAT32_SAFE**0.5:g}")
    if not sph.adaptive_dt:
        bound = kernels.cfl_dt(h, sph.speed_of_sound, 0.0, sph.cfl)
        if sph.dt > bound:
            raise s.fail("dt", f"= {sph.dt:g} is out of range: must be <= lambda h / c = "
                         f"{bound:.3g} s (the CFL bound of a fluid at rest; a larger step can "
                         'never meet it), or use dt = "cfl"')
        if sph.dt < 1.0 / FLOAT32_SAFE:
            raise s.fail("dt", f"= {sph.dt:g} is out of range: must be >= "
                         f"{1.0 / FLOAT32_SAFE:g} s (float32)")


def _check_particles(sources: list[Table], counts: list[int], positions: np.ndarray,
                     velocities: np.ndarray, spacing: float, sph: SPH) -> None:
    """No two particles on top of each other, and no starting speed the step cannot resolve."""
    first = np.cumsum([0, *counts])

    def where(index: int) -> str:
        k = int(np.searchsorted(first, index, side="right") - 1)
        table = sources[k]
        return table.where if table.where.startswith("fluid") else \
            f"{table.where}.position[{index - first[k]}]"

    # lattices of boxes that do not overlap lie a spacing apart across any plane between
    # them: only [[particles]] points can land on another particle
    if any(t.where.startswith("particles") for t in sources):
        if len(positions) > 1:
            from scipy.spatial import cKDTree

            distance, nearest = cKDTree(positions).query(positions, k=2)
            close = distance[:, 1] < COINCIDENT * spacing
            if close.any():
                i = int(np.argmax(close))
                # of two coincident points either may come first: the other one is j
                j = int(nearest[i, 1] if nearest[i, 1] != i else nearest[i, 0])
                i, j = min(i, j), max(i, j)
                warnings.warn(
                    f"{sources[0].source}: {where(j)} puts a particle at "
                    f"{positions[j].tolist()}, {distance[i, 1]:.3g} from one of {where(i)} "
                    f"(closer than {COINCIDENT:g} spacing; {int(close.sum())} such particles):"
                    " coincident particles start with a density and pressure spike",
                    CoincidentParticlesWarning, stacklevel=4)
    speed = np.linalg.norm(velocities, axis=1)
    if len(speed) and float(speed.max()) > FLOAT32_SAFE**0.5:
        k = int(np.argmax(speed))
        raise sources[0].error(f"{sources[0].source}: {where(k)}.velocity: |v| = "
                               f"{speed[k]:.3g} m/s is out of range: at most "
                               f"{FLOAT32_SAFE**0.5:g}")
    if not sph.adaptive_dt and len(speed):
        limit = kernels.cfl_speed_limit(sph.smoothing_length, sph.speed_of_sound, sph.dt,
                                        sph.cfl)
        if float(speed.max()) > limit:
            k = int(np.argmax(speed))
            name = where(k).split(".position")[0]
            raise sources[0].error(
                f"{sources[0].source}: {name}.velocity: |v| = {speed[k]:.4g} m/s exceeds "
                f"what sph.dt = {sph.dt:g} s resolves, lambda h / dt - c = {limit:.4g} m/s "
                '(the CFL bound); lower sph.dt or use dt = "cfl"')


def _check_camera(c: Table, camera: Camera) -> None:
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in
                       (camera.eye, camera.target, camera.up))
    for key, value in (("eye", eye), ("target", target), ("up", up)):
        if np.max(np.abs(value)) > FLOAT32_SAFE**0.5:
            raise c.fail(key, f"= {value.tolist()} is out of range: each within "
                              f"+-{FLOAT32_SAFE**0.5:g}")
    forward = target - eye
    if not np.linalg.norm(forward) > 0:
        raise c.fail("target", f"= {target.tolist()} must differ from camera.eye")
    if np.linalg.norm(np.cross(forward / np.linalg.norm(forward), up)) < 1e-6 * max(
            np.linalg.norm(up), 1e-300):
        raise c.fail("up", f"= {up.tolist()} must not be parallel to the viewing direction")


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


def _point_list(table: Table, key: str, default: np.ndarray | None) -> np.ndarray:
    value = table.get(key, None)
    if value is None:
        if default is None:
            raise table.fail(key, "is required: a list of [x, y, z] points")
        return default
    if not isinstance(value, list | tuple | np.ndarray):
        raise table.fail(key, f"must be a list of [x, y, z] points, got {type(value).__name__}")
    if not isinstance(value, np.ndarray):
        for k, point in enumerate(value):
            if (not isinstance(point, list | tuple) or len(point) != 3
                    or any(isinstance(x, bool) or not isinstance(x, int | float)
                           for x in point)):
                raise table.fail(f"{key}[{k}]", f"must be [x, y, z], three numbers, got "
                                 f"{_short(point)}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise table.fail(key, "must be a list of [x, y, z] points of finite numbers") from exc
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise table.fail(key, f"must be a non-empty list of [x, y, z] points, got shape "
                         f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise table.fail(key, "must be finite")
    return arr


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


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
