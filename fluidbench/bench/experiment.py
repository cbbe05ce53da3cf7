"""Experiments: the declarative definitions under ``experiments/*.toml``, and their sweeps.

An experiment names the report's claim, the workload family that times it, the variants, the
stages to record, fixed parameters, one sweep per profile (``quick``, ``default``, ``full``) with
its warm-ups and repetitions, the figure, and the checks that decide the verdict.  This module
knows the file format; :mod:`fluidbench.bench.workloads` knows what the parameters mean.
"""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluidbench.bench import workloads
from fluidbench.bench.results import STAGES
from fluidbench.errors import InputError

EXPERIMENT_DIR = Path(__file__).resolve().parent.parent.parent / "experiments"
PROFILES = ("quick", "default", "full")


@dataclass(frozen=True)
class Profile:
    """One sweep and how hard to measure it: ``warmup`` runs discarded, ``repeats`` kept."""

    sweep: dict[str, list[Any]]
    warmup: int
    repeats: int
    note: str = ""
    #: further, smaller sweeps: each replaces the axes it names (one point at a size the
    #: product would make too costly, say), the others as in ``sweep``
    also: tuple[dict[str, list[Any]], ...] = ()


@dataclass(frozen=True)
class Figure:
    """What to plot: y (a stage or a sum like ``density+force``) against x, one line per
    device, variant and each ``series`` column."""

    x: str
    y: str
    series: tuple[str, ...] = ()
    logx: bool = False
    logy: bool = False
    xlabel: str = ""
    ylabel: str = "time (ms)"


@dataclass(frozen=True)
class Point:
    """One sweep point: a variant and every parameter's value."""

    experiment: str
    variant: str
    params: tuple[tuple[str, Any], ...]

    @property
    def values(self) -> dict[str, Any]:
        return dict(self.params)

    @property
    def key(self) -> str:
        """Stable name of the point (its parameters, never its measurements), for --resume."""
        return " ".join([f"variant={self.variant}", *(f"{k}={v}" for k, v in self.params)])


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    section: str
    claim: str
    workload: str
    variants: tuple[str, ...]
    stages: tuple[str, ...]
    parameters: dict[str, Any]
    profiles: dict[str, Profile]
    figure: Figure
    checks: tuple[dict[str, Any], ...] = field(default=())
    order: int = 100
    source: str = ""

    @property
    def family(self) -> workloads.Family:
        return workloads.FAMILIES[self.workload]

    def axes(self, profile: str) -> list[str]:
        return list(self.profiles[profile].sweep)

    def points(self, profile: str, overrides: Mapping[str, Any] | None = None,
               variants: Sequence[str] | None = None) -> list[Point]:
        """Every sweep point of a profile, in a fixed order (what shards split): the product of
        the sweep axes in their declared order, the variants innermost; then the points of the
        profile's ``also`` sweeps that the product lacks.  ``overrides`` replace an axis in
        every one of them."""
        if profile not in self.profiles:
            raise InputError(f"--profile {profile!r}: experiment {self.name} has profiles "
                             f"{', '.join(self.profiles)}")
        chosen = self.check_variants(variants) if variants else self.variants
        for key in overrides or {}:
            if key not in self.family.params:
                raise InputError(f"--set {key}: not a parameter of experiment {self.name} "
                                 f"(its parameters: {', '.join(self.family.params)})")
        settings = self.profiles[profile]
        points: list[Point] = []
        for sweep in (settings.sweep, *({**settings.sweep, **extra} for extra in settings.also)):
            for point in self._product(sweep, overrides or {}, chosen):
                if point not in points:
                    points.append(point)
        return points

    def _product(self, sweep: Mapping[str, list[Any]], overrides: Mapping[str, Any],
                 variants: Sequence[str]) -> list[Point]:
        values: dict[str, list[Any]] = {k: [v] for k, v in self.parameters.items()}
        values.update({k: list(v) for k, v in sweep.items()})
        for key, value in overrides.items():
            values[key] = list(value) if isinstance(value, list) else [value]
        for key, options in values.items():
            values[key] = [self.family.params[key].parse(v, self.name) for v in options]
        order = [k for k in self.family.params if k in values]
        points = []
        for combo in itertools.product(*(values[k] for k in order)):
            params = tuple(zip(order, combo, strict=True))
            points.extend(Point(self.name, variant, params) for variant in variants)
        return points

    def check_variants(self, variants: Sequence[str]) -> tuple[str, ...]:
        known = self.family.variants
        for name in variants:
            if name not in known:
                raise InputError(f"--variants {name}: not a variant of experiment {self.name} "
                                 f"(its variants: {', '.join(known)})")
        return tuple(variants)


# --------------------------------------------------------------------------- loading


def experiment_files() -> dict[str, Path]:
    return {p.stem: p for p in sorted(EXPERIMENT_DIR.glob("*.toml"))}


def names() -> list[str]:
    """Experiment names in the report's order."""
    return [exp.name for exp in load_all()]


def load(name: str) -> Experiment:
    """The experiment called ``name`` (a file ``experiments/<name>.toml``) or at a path."""
    files = experiment_files()
    path = files.get(name) or (Path(name) if Path(name).suffix == ".toml" else None)
    if path is None or not path.is_file():
        raise InputError(f"unknown experiment {name!r} (known: {', '.join(files)})")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from exc
    return parse(raw, str(path))


def load_all() -> list[Experiment]:
    """Every experiment, in the report's order (its ``order`` key, then name)."""
    return sorted((load(name) for name in experiment_files()),
                  key=lambda e: (e.order, e.name))


def parse(raw: Mapping[str, Any], source: str) -> Experiment:
    def fail(message: str) -> InputError:
        return InputError(f"{source}: {message}")

    for key in ("name", "title", "claim", "workload", "stages", "profiles", "figure"):
        if key not in raw:
            raise fail(f"{key} is required")
    family = workloads.FAMILIES.get(raw["workload"])
    if family is None:
        raise fail(f"workload = {raw['workload']!r} is not one of {', '.join(workloads.FAMILIES)}")
    stages = tuple(raw["stages"])
    for stage in stages:
        if stage not in STAGES or stage not in family.stages:
            raise fail(f"stages: {stage!r} is not timed by workload {family.name} "
                       f"(it times {', '.join(family.stages)})")
    variants = tuple(raw.get("variants", [family.default_variant]))
    for variant in variants:
        if variant not in family.variants:
            raise fail(f"variants: {variant!r} is not one of {', '.join(family.variants)}")
    parameters = dict(raw.get("parameters", {}))
    profiles = {}
    for name, table in raw["profiles"].items():
        if name not in PROFILES:
            raise fail(f"profiles.{name} is not one of {', '.join(PROFILES)}")
        sweep = _axes(table.get("sweep", {}))
        also = table.get("also", [])
        if not isinstance(also, list) or not all(isinstance(a, dict) for a in also):
            raise fail(f"profiles.{name}.also must be a list of tables (each a smaller sweep)")
        profiles[name] = Profile(sweep, int(table.get("warmup", 1)), int(table.get("repeats", 3)),
                                 str(table.get("note", "")), tuple(_axes(a) for a in also))
    for key in [*parameters, *(k for p in profiles.values()
                               for sweep in (p.sweep, *p.also) for k in sweep)]:
        if key not in family.params:
            raise fail(f"parameter {key!r} is not one of {', '.join(family.params)}")
    fig = dict(raw["figure"])
    figure = Figure(x=fig["x"], y=fig["y"], series=tuple(fig.get("series", ())),
                    logx=bool(fig.get("logx", False)), logy=bool(fig.get("logy", False)),
                    xlabel=str(fig.get("xlabel", fig["x"])),
                    ylabel=str(fig.get("ylabel", "time (ms)")))
    for stage in figure.y.split("+"):
        if stage not in stages:
            raise fail(f"figure.y: {stage!r} is not among the stages {', '.join(stages)}")
    from fluidbench.bench.verdicts import RULES

    checks = tuple(dict(c) for c in raw.get("checks", ()))
    for check in checks:
        if check.get("rule") not in RULES:
            raise fail(f"checks: rule {check.get('rule')!r} is not one of {', '.join(RULES)}")
    return Experiment(name=raw["name"], title=raw["title"], section=str(raw.get("section", "")),
                      claim=raw["claim"], workload=family.name, variants=variants, stages=stages,
                      parameters=parameters, profiles=profiles, figure=figure,
                      checks=checks, order=int(raw.get("order", 100)), source=source)


def _axes(table: Mapping[str, Any]) -> dict[str, list[Any]]:
    return {k: v if isinstance(v, list) else [v] for k, v in table.items()}


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs; a comma-separated VALUE is a list (it replaces a sweep axis)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item!r}: expected KEY=VALUE")
        parts = [_scalar(t.strip()) for t in text.split(",")]
        out[key.strip()] = parts if len(parts) > 1 else parts[0]
    return out


def _scalar(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text
