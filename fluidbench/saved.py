"""What the commands write about a run, and read back.

- A state, ``STATE.npz``: the particles in particle-id order (``position``, ``velocity``,
  ``density``, ``pressure``, float32), what made them (``time``, ``step``, ``dt``, ``scene``:
  the scene's TOML text, ``commit``, ``renderer``, ``version``), and ``gpu_*``: the GPU's own
  arrays in the order of the last sort, its clock and walls, from which ``simulate --from``
  continues the run exactly (:meth:`Simulation.restore`).
- The particles as a PLY point cloud: x, y, z, velocity_x/y/z, density, pressure.
- A field, ``FIELD.npz``: ``phi`` (S, S, S) float32 indexed [i, j, k] = (x, y, z), ``lo`` and
  ``hi`` (where samples (0, 0, 0) and (S-1, S-1, S-1) lie), ``iso``, and what made it; a plain
  ``.npy`` array is read too (its bounds and iso then come from the command line).
"""

from __future__ import annotations

import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fluidbench import __version__, gl, outputs
from fluidbench.bench.results import commit
from fluidbench.errors import InputError
from fluidbench.limits import MAX_SAMPLES
from fluidbench.pipeline import Simulation
from fluidbench.ply import write_points
from fluidbench.scene import Scene
from fluidbench.stages.field import SampleGrid
from fluidbench.tables import to_toml

PARTICLES = ("position", "velocity", "density", "pressure")
SNAPSHOT = ("position", "velocity", "ids", "clock", "walls")


def provenance(sim: Simulation) -> dict[str, np.ndarray]:
    """What made a result: the simulated time, step and dt, the scene (as TOML), the source
    commit, the renderer and fluidbench's version."""
    scene = sim.scene
    raw = {"name": scene.name, **{k: v for k, v in scene.raw.items() if k != "name"}}
    return {"time": np.float64(sim.time), "step": np.int64(sim.steps), "dt": np.float64(sim.dt),
            "scene": np.str_(to_toml(raw)), "commit": np.str_(commit()),
            "renderer": np.str_(gl.renderer()), "version": np.str_(__version__)}


def describe(meta: dict[str, np.ndarray]) -> str:
    """Provenance as the lines of a PLY comment."""
    return "\n".join(f"{key} {meta[key]}" for key in ("step", "time", "dt", "commit",
                                                        "renderer", "version"))


def save_state(path: str | Path, sim: Simulation) -> None:
    """``STATE.npz``, written whole or not at all (see the module's docstring)."""
    state = {key: value.astype(np.float32) for key, value in sim.state().items()}
    snapshot = sim.snapshot()
    arrays = {**state, **provenance(sim),
              **{f"gpu_{key}": np.asarray(snapshot[key]) for key in SNAPSHOT}}
    with outputs.atomic(path) as handle:
        np.savez(handle, **arrays)


def save_points(path: str | Path, sim: Simulation) -> None:
    """The particles as a PLY point cloud with velocity, density and pressure."""
    state = sim.state()
    write_points(path, state["position"], {key: state[key] for key in PARTICLES[1:]},
                 f"fluidbench particles of {sim.scene.name}\n{describe(provenance(sim))}")


def load_state(path: str | Path) -> tuple[Scene, dict[str, np.ndarray]]:
    """The scene a ``STATE.npz`` was made from and the snapshot that continues it."""
    data = _load_npz(path, "--from")
    missing = [key for key in ("scene", "step", *(f"gpu_{k}" for k in SNAPSHOT))
               if key not in data]
    if missing:
        raise InputError(f"--from {path}: not a state fluidbench can continue: no "
                         f"{', '.join(missing)} (a state written by simulate holds them)")
    try:
        raw = tomllib.loads(str(data["scene"]))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"--from {path}: its scene is not TOML ({exc})") from exc
    scene = Scene.from_dict(raw, source=f"{path} [scene]")
    snapshot = {key: data[f"gpu_{key}"] for key in SNAPSHOT}
    snapshot["step"] = data["step"]
    step = np.asarray(data["step"])
    if step.shape != () or step.dtype.kind not in "iu" or int(step) < 0:
        raise InputError(f"--from {path}: step = {step.tolist()} must be a whole number >= 0 (a "
                         "state written by simulate holds its step count)")
    if np.shape(snapshot["position"]) != (scene.n, 3):
        raise InputError(f"--from {path}: gpu_position has shape "
                         f"{np.shape(snapshot['position'])}, its scene {scene.n} particles")
    return scene, snapshot


def _magic(path: str | Path, option: str, what: str) -> bytes:
    """The first bytes of ``path``: NumPy tries a file of neither magic as a pickle and
    suggests allow_pickle, which is never the answer here."""
    try:
        with open(path, "rb") as handle:
            return handle.read(6)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot read {what} ({exc.strerror or exc})") from exc


ZIP, NPY = b"PK\x03\x04", b"\x93NUMPY"


def _load_npz(path: str | Path, option: str) -> dict[str, np.ndarray]:
    head = _magic(path, option, "an .npz file")
    if head and not head.startswith(ZIP):
        raise InputError(f"{option} {path}: not an .npz file (the zip of arrays that "
                         "simulate and field write)")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{option} {path}: cannot read an .npz file "
                         f"({exc or 'the file is empty'})") from exc


# --------------------------------------------------------------------------- fields


@dataclass(frozen=True)
class FieldFile:
    """A scalar field read back: its values, and where its samples lie and its iso value
    when the file says (a plain .npy does not)."""

    values: np.ndarray
    bounds: tuple[tuple[float, ...], tuple[float, ...]] | None
    iso: float | None


def save_field(path: str | Path, values: np.ndarray, grid: SampleGrid, iso: float,
               sim: Simulation) -> None:
    """``FIELD.npz`` (``.npy``: the array alone), written whole or not at all."""
    with outputs.atomic(path) as handle:
        if Path(path).suffix == ".npy":
            np.save(handle, values)
        else:
            np.savez(handle, phi=values, lo=np.asarray(grid.origin, dtype=np.float64),
                     hi=np.asarray(grid.upper, dtype=np.float64), iso=np.float64(iso),
                     **provenance(sim))


def load_field(path: str | Path) -> FieldFile:
    """A field file: ``FIELD.npz`` as :func:`save_field` writes it, or a float (S, S, S)
    ``.npy``; S >= 2, finite values."""
    head = _magic(path, "--field", "a .npy or .npz array")
    if head and not head.startswith((ZIP, NPY)):
        raise InputError(f"--field {path}: not a .npy or .npz array (the files that field "
                         "writes)")
    try:
        loaded = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"--field {path}: cannot read a .npy or .npz array "
                         f"({exc or 'the file is empty'})") from exc
    bounds, iso = None, None
    if isinstance(loaded, np.lib.npyio.NpzFile):
        loaded.close()
        data = _load_npz(path, "--field")  # an .npz's arrays are read (and may fail) here
        if "phi" not in data:
            raise InputError(f"--field {path}: an .npz field needs the array phi (and lo, hi, "
                             f"iso); it has {', '.join(data) or 'nothing'}")
        values = data["phi"]
        if "lo" in data and "hi" in data:
            lo, hi = (np.asarray(data[k], dtype=np.float64).reshape(-1) for k in ("lo", "hi"))
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite([lo, hi])):
                raise InputError(f"--field {path}: lo and hi must be 3 finite numbers each")
            bounds = (tuple(lo.tolist()), tuple(hi.tolist()))
        if "iso" in data:
            iso = float(data["iso"])
    else:
        values = loaded
    _check_volume(values, path)
    return FieldFile(values, bounds, iso)


def _check_volume(values: object, path: str | Path) -> None:
    if not isinstance(values, np.ndarray) or values.ndim != 3:
        raise InputError(f"--field {path}: must be a 3-D array (S, S, S), got shape "
                         f"{np.shape(values)}")
    if len(set(values.shape)) != 1:
        raise InputError(f"--field {path}: must be cubic (S, S, S), got shape {values.shape}")
    if values.dtype.kind != "f":
        raise InputError(f"--field {path}: dtype must be float32 or float64, got {values.dtype}")
    if not 2 <= values.shape[0] <= MAX_SAMPLES:
        raise InputError(f"--field {path}: S = {values.shape[0]} is out of range: must be "
                         f"2..{MAX_SAMPLES}")
    if not np.all(np.isfinite(values)):
        raise InputError(f"--field {path}: holds {int(np.sum(~np.isfinite(values)))} non-finite "
                         "values")
