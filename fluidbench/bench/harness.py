"""Timing: warm-ups, then repetitions, then median and interquartile range; and the sweep runner
that turns every point of an experiment into rows of its CSV.

A sweep appends the rows of each point as soon as it finishes, so an interrupted sweep keeps
them; every run appends under its own run id (the report reads the newest run of each point);
``resume`` skips points this device already measured with the same profile; ``shard = (K, M)``
runs every M-th point starting at K, so M machines can split one sweep and their CSVs
concatenate.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluidbench import errors, gl
from fluidbench.bench import catalog, results, workloads
from fluidbench.bench.experiment import Experiment, Point
from fluidbench.errors import DeviceError, DivergedError, InputError, PointError


def measure(workload: workloads.Workload, warmup: int, repeats: int,
            before: Callable[[], None] | None = None) -> list[dict[str, float]]:
    """``warmup`` discarded runs (shader compilation, driver caches), then ``repeats`` kept
    ones; every run gets fresh inputs from ``setup()`` first (and ``before()`` before that:
    a record marks where each repetition starts)."""
    if repeats < 1 or warmup < 0:
        raise InputError(f"repeats = {repeats} must be >= 1 and warmup = {warmup} >= 0")
    samples = []
    for k in range(warmup + repeats):
        if before is not None:
            before()
        workload.setup()
        timings = workload.run()
        if k >= warmup:
            samples.append(dict(timings))
    return samples


def parse_shard(text: str) -> tuple[int, int]:
    """``K/M``: every M-th point starting at point K (0 <= K < M)."""
    k, sep, m = text.partition("/")
    try:
        shard, count = int(k), int(m)
    except ValueError:
        raise InputError(f"--shard {text!r}: expected K/M with integers 0 <= K < M") from None
    if not sep or count < 1 or not 0 <= shard < count:
        raise InputError(f"--shard {text!r}: expected K/M with integers 0 <= K < M")
    return shard, count


def default_device() -> str:
    """A short device name from the renderer string ("llvmpipe", "NVIDIA H100 80GB HBM3")."""
    return gl.renderer().split(" (")[0].split("/")[0].strip() or "unknown"


@dataclass
class SweepResult:
    path: Path
    measured: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # already in the CSV (--resume)
    failed: list[str] = field(default_factory=list)  # beyond the device's limits, diverged
    seconds: float = 0.0


def run(experiment: Experiment, profile: str = "default", out: Path = Path("reports"),
        overrides: Mapping[str, Any] | None = None, variants: Sequence[str] | None = None,
        device: str | None = None, resume: bool = False, shard: tuple[int, int] = (0, 1),
        progress: bool | None = None, replace: bool = False,
        run_id: str | None = None) -> SweepResult:
    """Measure every point of the experiment's sweep (or of one shard) and append the rows,
    all under one new ``run`` id: earlier runs' rows stay (readers take the newest run of each
    point).  ``resume`` skips the points this device already measured completely with this
    profile; ``replace`` drops this device's earlier rows of each point as its new rows are
    appended."""
    points = experiment.points(profile, overrides, variants)
    mine = points[shard[0]::shard[1]]
    device = device or default_device()
    path = results.csv_path(out, experiment.name)
    results.check_target(path)
    run_id = run_id or results.new_run_id()
    result = SweepResult(path)
    settings = experiment.profiles[profile]
    if resume:
        done = results.measured_points(path, device, profile, settings.repeats,
                                       experiment.stages)
        result.skipped = [p.key for p in mine if p.key in done]
        mine = [p for p in mine if p.key not in done]
    family = experiment.family
    start = time.perf_counter()
    with _bar(experiment.name, [family.cost(p.values) for p in mine], progress) as advance:
        for point in mine:
            try:
                rows = measure_point(experiment, point, profile, settings.warmup,
                                     settings.repeats, device, run_id)
            except (DeviceError, DivergedError, PointError) as exc:
                # beyond this device's limits, a run that broke the CFL bound, a scene that
                # cannot run: no honest time, so the point's rows say why instead of one
                warnings.warn(f"{experiment.name} {point.key}: no time, {exc}", stacklevel=1)
                rows = unmeasured_rows(experiment, point, profile, device, run_id, str(exc))
                result.failed.append(point.key)
            else:
                result.measured.append(point.key)
            results.append(path, rows, _earlier_rows(experiment.name, device, point.key)
                           if replace else None)
            advance(family.cost(point.values), point.key)
            errors.check_interrupted()  # a signal whose raise a finaliser swallowed
    result.seconds = time.perf_counter() - start
    return result


def _earlier_rows(name: str, device: str, key: str) -> Callable[[Mapping[str, str]], bool]:
    """``--replace``: this device's earlier rows of one point, dropped in the same rewrite
    that appends its new rows (a run stopped half-way keeps the old rows of the rest)."""
    return lambda row: (row["device"] == device and row["point"] == key
                        and row["experiment"] == name)


def _base(experiment: Experiment, point: Point, profile: str, device: str,
          run_id: str) -> dict[str, Any]:
    base = {"experiment": experiment.name, "variant": point.variant, "device": device,
            "renderer": gl.renderer(), "clock": gl.clock_kind(), "commit": results.commit(),
            "profile": profile, "point": point.key, "run": run_id}
    base.update({k: v for k, v in point.values.items() if k in results.COLUMNS})
    return base


def measure_point(experiment: Experiment, point: Point, profile: str, warmup: int,
                  repeats: int, device: str, run_id: str = "") -> list[dict[str, Any]]:
    """The rows of one sweep point: one per repetition and recorded stage.  A workload's
    ``info`` comes after its repetitions and raises :class:`DivergedError` when any of them
    broke the CFL bound, so no time of a diverged run is written."""
    workload = catalog.make(experiment.workload, point.variant, point.values)
    try:
        samples = measure(workload, warmup, repeats)
        info = workload.info()
    finally:
        workload.close()
    base = _base(experiment, point, profile, device, run_id)
    base.update(info)
    rows = []
    for repeat, sample in enumerate(samples):
        for stage in experiment.stages:
            if stage not in sample:
                raise RuntimeError(f"workload {experiment.workload}/{point.variant} did not "
                                   f"time stage {stage}")
            clock = "wall" if stage == "frame" else base["clock"]
            rows.append({**base, "stage": stage, "repeat": repeat, "ms": round(sample[stage], 6),
                         "clock": clock, "timestamp": results.timestamp()})
    return rows


def unmeasured_rows(experiment: Experiment, point: Point, profile: str, device: str,
                    run_id: str, reason: str) -> list[dict[str, Any]]:
    """A point that has no honest time: one row per stage, ``ms`` empty, ``note`` why."""
    base = _base(experiment, point, profile, device, run_id)
    return [{**base, "stage": stage, "repeat": 0, "ms": "", "note": reason,
             "timestamp": results.timestamp()} for stage in experiment.stages]


class _bar:
    """Progress weighted by each point's estimated cost, so the time left it shows is not
    fooled by a sweep whose last points are a thousand times bigger than its first: a bar on
    a terminal, plain lines in a log (:mod:`fluidbench.progress`)."""

    def __init__(self, name: str, costs: list[float], enabled: bool | None) -> None:
        from fluidbench.progress import Progress

        self.total = float(sum(costs)) or 1.0
        self.progress = Progress(
            100.0, name, "%", enabled is not False, None if enabled is None else True,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} {postfix}")
        self.points, self.count = 0, len(costs)

    def __enter__(self) -> Callable[[float, str], None]:
        def advance(cost: float, key: str) -> None:
            self.points += 1
            self.progress.update(100.0 * cost / self.total, f"{self.points}/{self.count} "
                                                            f"points, {key}")

        return advance

    def __exit__(self, *exc: object) -> None:
        self.progress.close()
