"""``best`` by measurement on the device at hand: time every pipeline the scene can run with
the same physics and the same surface, keep the fastest for this renderer.

Which implementation of a stage is fastest differs between devices: on one llvmpipe host the
compute-shader field is 1.25-3x faster than the report's vertex-shader field, on another it is
1.3-4.4x slower, and a phone's browser has no compute shaders at all.  A fixed ``best`` is one
host's answer.  :func:`tune` times the whole frames of every combination of the knobs below on
a short run of a scene (each stage timed, medians after warm-up), then tries each of the
:data:`LAYOUTS` one at a time on the fastest, and keeps the combination of the fastest frame.
Every knob is an implementation choice that gives the same result to float32 rounding (the
same sorted pairs, the same field, the same triangles): the tuner never trades accuracy.
Settings that do (the query, field reuse's tolerance, the time step) are the user's, in the
scene, and stay as given.

The choice is stored per renderer and package version in the user's cache
(``$XDG_CACHE_HOME/fluidbench/tuned.toml``), or in a file of one's own (``--out``), and read by
the ``best`` variants of the benchmarks; a file written for another renderer or version is
ignored, with a one-line note.
"""

from __future__ import annotations

import itertools
import math
import os
import statistics
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fluidbench import __version__, gl, outputs, registry
from fluidbench.errors import FluidbenchError, InputError
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene
from fluidbench.tables import read_toml
from fluidbench.tables import to_toml as toml_text

#: The knobs the tuner turns, each over implementations that compute the same thing.
KNOBS: dict[str, tuple[str, ...]] = {
    "backend": ("vertex", "compute"),
    # the spatial index's own backend (keys, sort, reorder, index), apart from the particles'
    "grid.backend": ("vertex", "compute"),
    "grid.sort": ("bitonic", "counting", "incremental"),
    "surface.method": ("classic", "geometry", "compact"),
    # the field's own backend: which is faster differs by host apart from the particle passes'
    "surface.backend": ("vertex", "compute"),
}
#: The fixed choice where no tuning exists for this device (the fastest on the first host
#: measured: compute backend, counting sort, compacted marching cubes, the compute field).
DEFAULT = {"backend": "compute", "grid.backend": "compute", "grid.sort": "counting",
           "surface.method": "compact", "surface.backend": "compute"}
#: Knobs that lay out the same work differently rather than choose an implementation (the
#: particles' order, the samples the field skips), tried one at a time on the fastest
#: combination of KNOBS: crossing them too would quadruple the trials, and what they change
#: (memory order, skipped samples) does not depend on which implementation reads it.
LAYOUTS: dict[str, tuple[str, ...]] = {
    "grid.keys": ("linear", "morton"),
    "surface.bounds": ("domain", "fluid"),
}
STAGES = ("sort", "index", "density", "force", "field", "mesh", "render")
#: Where each knob's names live in the registry (which says what a browser's WebGL2 runs).
_TABLES = {"backend": registry.BACKENDS, "grid.backend": registry.BACKENDS,
           "grid.sort": registry.SORTS,
           "surface.method": registry.MESH_METHODS, "surface.backend": registry.BACKENDS,
           "grid.keys": registry.KEYS, "surface.bounds": registry.SURFACE_BOUNDS}


def cache_path() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "fluidbench" / "tuned.toml"


@dataclass
class Trial:
    """One combination's frames: median ms per stage, and of their sum."""

    config: dict[str, str]
    stages: dict[str, float]
    error: str = ""

    @property
    def frame(self) -> float:
        return sum(self.stages.values()) if self.stages and not self.error else math.inf


@dataclass
class Tuning:
    renderer: str
    version: str
    scene: str
    n: int
    samples: int
    choice: dict[str, str]
    trials: list[Trial] = field(default_factory=list)
    measured: str = ""

    def fastest_per_stage(self) -> dict[str, tuple[str, float]]:
        """For every stage, the trial that ran it fastest (its config, its median ms)."""
        out = {}
        for stage in STAGES:
            timed = [(t.stages[stage], t) for t in self.trials if stage in t.stages
                     and not t.error]
            if timed:
                ms, best = min(timed, key=lambda p: p[0])
                out[stage] = (describe(best.config), ms)
        return out


def describe(config: Mapping[str, str]) -> str:
    return " ".join(f"{k}={v}" for k, v in config.items())


def combinations(knobs: Mapping[str, Sequence[str]] | None = None) -> list[dict[str, str]]:
    knobs = KNOBS if knobs is None else knobs
    return [dict(zip(knobs, values, strict=True)) for values in itertools.product(*knobs.values())]


def time_frames(scene: Scene, config: Mapping[str, str], steps: int, warmup: int) -> Trial:
    """Whole frames (a step with the surface inside it) of ``scene`` under ``config``."""
    try:
        tuned = scene.with_values({**config, "surface.every": 1})
        with Simulation(tuned) as sim:
            samples: dict[str, list[float]] = {}
            for k in range(warmup + steps):
                sim.step(1)
                if k >= warmup:
                    for stage, ms in sim.timings.items():
                        samples.setdefault(stage, []).append(ms)
            sim.check()
    except FluidbenchError as exc:  # a device without geometry or compute shaders
        return Trial(dict(config), {}, str(exc))
    return Trial(dict(config), {s: statistics.median(v) for s, v in samples.items()})


def webgl2_knobs() -> dict[str, tuple[str, ...]]:
    """The values of the knobs and layouts that a browser's WebGL2 runs (the registry's
    ``webgl2``): today two sorts (the bitonic and the incremental), one implementation of
    every other stage and both values of each layout, so the page times every combination
    (eight), where the native tuner crosses the knobs and tries the layouts on the
    fastest."""
    return {knob: tuple(v for v in values if _TABLES[knob][v].webgl2)
            for knob, values in {**KNOBS, **LAYOUTS}.items()}


def layout_of(scene: Scene) -> dict[str, str]:
    """The scene's own value of each of the :data:`LAYOUTS`."""
    return {"grid.keys": scene.grid.keys, "surface.bounds": scene.surface.bounds}


def tune(scene: Scene, steps: int = 5, warmup: int = 2,
         knobs: Mapping[str, Sequence[str]] | None = None,
         layouts: Mapping[str, Sequence[str]] | None = None, progress: Any = None) -> Tuning:
    """Every combination of ``knobs`` on ``scene`` (which needs a [surface]), then every other
    value of each of the ``layouts`` on the fastest so far; the choice is the fastest whole
    frame, with the layouts' values (the scene's where no other was faster)."""
    if scene.surface is None:
        raise InputError(f"{scene.source}: tune times whole frames; the scene has no [surface]")
    layouts = LAYOUTS if layouts is None else layouts
    trials = []

    def trial(config: dict[str, str]) -> Trial:
        trials.append(time_frames(scene, config, steps, warmup))
        if progress is not None:
            progress(trials[-1])
        return trials[-1]

    # every trial names the layout it ran: the scene's own until one is tried
    layout = {k: v for k, v in layout_of(scene).items() if k in layouts}
    if scene.surface.reuse > 0.0:
        layout.pop("surface.bounds", None)  # field reuse never evaluates what bounds skip
    for config in combinations(knobs):
        trial({**config, **layout})
    ran = [t for t in trials if not t.error]
    if not ran:
        raise InputError(f"tune: no combination ran on this device ({trials[0].error})")
    best = min(ran, key=lambda t: t.frame)
    for knob in layout:
        for value in layouts[knob]:
            if value != best.config[knob]:
                # the fastest of many trials is a lucky one: the candidate is compared with
                # the fastest timed again, beside it
                again = trial(dict(best.config))
                tried = trial({**best.config, knob: value})
                if not again.error:
                    best = again
                if tried.frame < best.frame:
                    best = tried
    return Tuning(gl.renderer(), __version__, scene.name, scene.n,
                  scene.surface.samples, dict(best.config), trials,
                  datetime.now(UTC).isoformat(timespec="seconds"))


# --------------------------------------------------------------------------- the file


def to_toml(tuning: Tuning) -> str:
    def trial(t: Trial) -> dict[str, Any]:
        if t.error:
            return {"config": describe(t.config), "error": t.error}
        return {"config": describe(t.config), "frame_ms": float(f"{t.frame:.6g}"),
                **{f"{stage}_ms": float(f"{ms:.6g}") for stage, ms in t.stages.items()}}

    raw = {"renderer": tuning.renderer, "version": tuning.version, "measured": tuning.measured,
           "scene": tuning.scene, "particles": tuning.n, "samples": tuning.samples,
           "choice": dict(tuning.choice), "trial": [trial(t) for t in tuning.trials]}
    return ("# fluidbench tune: the fastest whole frame's implementations on one device\n"
            + toml_text(raw))


def write(tuning: Tuning, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    outputs.write_text(path, to_toml(tuning))
    return path


def read_choice(path: Path, renderer: str, package: str) -> dict[str, str] | None:
    """The choice stored in ``path`` for this renderer and version, or ``None`` (no file, or
    one for another device or version: said in one line, not used)."""
    if not path.is_file():
        return None
    raw = read_toml(path, InputError, "tuning file")
    if raw.get("renderer") != renderer or raw.get("version") != package:
        warnings.warn(f"{path}: tuned for {raw.get('renderer')!r} (fluidbench "
                      f"{raw.get('version')}), not this {renderer!r} (fluidbench {package}); "
                      "ignored: run fluidbench tune", stacklevel=2)
        return None
    choice = raw.get("choice")
    known = {**KNOBS, **LAYOUTS}
    # a file may lack the knobs added since it was written (the scene's value then), not
    # the particle passes', the sort's and the mesh's
    if not isinstance(choice, dict) or set(choice) - set(known) or not set(DEFAULT) - {
            "grid.backend", "surface.backend"} <= set(choice) or any(
            choice[k] not in known[k] for k in choice):
        warnings.warn(f"{path}: [choice] is not a choice of {', '.join(known)}; ignored",
                      stacklevel=2)
        return None
    return {k: str(v) for k, v in choice.items()}


def best(path: Path | None = None) -> tuple[dict[str, str], str]:
    """The ``best`` pipeline on this device: the tuned choice, or :data:`DEFAULT`; with where
    it comes from (``tuned`` or ``default``)."""
    choice = read_choice(path or cache_path(), gl.renderer(), __version__)
    return (choice, "tuned") if choice is not None else (dict(DEFAULT), "default")
