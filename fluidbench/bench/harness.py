"""Timing: warm-ups, then repetitions, then median and interquartile range; and the sweep runner
that turns every point of an experiment into rows of its CSV.

A sweep appends the rows of each point as soon as it finishes, so an interrupted sweep keeps
them; ``resume`` skips points already in the CSV for the same device; ``shard = (K, M)`` runs
every M-th point starting at K, so M machines can split one sweep and their CSVs concatenate.
"""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluidbench import gl
from fluidbench.bench import results, workloads
from fluidbench.bench.experiment import Experiment, Point
from fluidbench.errors import DeviceError, DivergedError, InputError


@dataclass(frozen=True)
class Stats:
    median: float
    q1: float
    q3: float
    n: int

    @property
    def iqr(self) -> float:
        return self.q3 - self.q1


def summarize(samples: Sequence[float]) -> Stats:
    """Median and quartiles (linear interpolation between order statistics)."""
    values = np.asarray(samples, dtype=np.float64)
    if values.size == 0:
        raise ValueError("no samples to summarize")
    q1, median, q3 = np.percentile(values, [25.0, 50.0, 75.0])
    return Stats(float(median), float(q1), float(q3), int(values.size))


def measure(workload: workloads.Workload, warmup: int, repeats: int) -> list[dict[str, float]]:
    """``warmup`` discarded runs (shader compilation, driver caches), then ``repeats`` kept
    ones; every run gets fresh inputs from ``setup()`` first."""
    if repeats < 1 or warmup < 0:
        raise InputError(f"repeats = {repeats} must be >= 1 and warmup = {warmup} >= 0")
    for _ in range(warmup):
        workload.setup()
        workload.run()
    samples = []
    for _ in range(repeats):
        workload.setup()
        samples.append(dict(workload.run()))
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
        progress: bool | None = None) -> SweepResult:
    """Measure every point of the experiment's sweep (or of one shard) and append the rows."""
    points = experiment.points(profile, overrides, variants)
    mine = points[shard[0]::shard[1]]
    device = device or default_device()
    path = results.csv_path(out, experiment.name)
    result = SweepResult(path)
    settings = experiment.profiles[profile]
    if resume:
        done, torn = results.measured_points(path, device, settings.repeats,
                                             experiment.stages)
        _forget(path, device, torn)
        result.skipped = [p.key for p in mine if p.key in done]
        mine = [p for p in mine if p.key not in done]
    else:
        _forget(path, device, None if shard[1] == 1 else {p.key for p in mine})
    family = experiment.family
    start = time.perf_counter()
    with _bar(experiment.name, [family.cost(p.values) for p in mine], progress) as advance:
        for point in mine:
            try:
                rows = measure_point(experiment, point, profile, settings.warmup,
                                     settings.repeats, device)
            except (DeviceError, DivergedError) as exc:
                # beyond this device's limits, or a scaled scene that blew up: no honest time
                warnings.warn(f"{experiment.name} {point.key}: skipped, {exc}", stacklevel=1)
                result.failed.append(point.key)
            else:
                results.append(path, rows)
                result.measured.append(point.key)
            advance(family.cost(point.values), point.key)
    result.seconds = time.perf_counter() - start
    return result


def measure_point(experiment: Experiment, point: Point, profile: str, warmup: int,
                  repeats: int, device: str) -> list[dict[str, Any]]:
    """The rows of one sweep point: one per repetition and recorded stage."""
    workload = workloads.make(experiment.workload, point.variant, point.values)
    try:
        samples = measure(workload, warmup, repeats)
        info = workload.info()
    finally:
        workload.close()
    base = {"experiment": experiment.name, "variant": point.variant, "device": device,
            "renderer": gl.renderer(), "clock": gl.clock_kind(), "commit": results.commit(),
            "profile": profile, "point": point.key}
    base.update({k: v for k, v in point.values.items() if k in results.COLUMNS})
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


def _forget(path: Path, device: str, keys: set[str] | None) -> None:
    """Drop this device's earlier rows: all of them (``keys`` None: a run starts afresh) or
    those of the points a shard is about to measure again.  Other devices' rows stay."""
    if not path.exists() or path.stat().st_size == 0 or keys == set():
        return
    results.repair(path)
    frame = results.read([path])
    stale = frame["device"].astype(str) == device
    if keys is not None:
        stale &= frame["point"].astype(str).isin(keys)
    if stale.any():
        tmp = path.with_suffix(".csv.tmp")
        frame.loc[~stale].to_csv(tmp, index=False, columns=list(results.COLUMNS))
        tmp.replace(path)


class _bar:
    """A progress bar weighted by each point's estimated cost, so the time left it shows
    is not fooled by a sweep whose last points are a thousand times bigger than its first."""

    def __init__(self, name: str, costs: list[float], enabled: bool | None) -> None:
        from tqdm import tqdm

        self.total = float(sum(costs)) or 1.0
        disable = (not sys.stderr.isatty()) if enabled is None else not enabled
        self.tqdm = tqdm(total=100.0, desc=name, unit="%", file=sys.stderr, disable=disable,
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} "
                                    "{postfix}")
        self.points, self.count = 0, len(costs)

    def __enter__(self) -> Callable[[float, str], None]:
        def advance(cost: float, key: str) -> None:
            self.points += 1
            self.tqdm.set_postfix_str(f"{self.points}/{self.count} {key}", refresh=False)
            self.tqdm.update(100.0 * cost / self.total)

        return advance

    def __exit__(self, *exc: object) -> None:
        self.tqdm.close()
