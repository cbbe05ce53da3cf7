"""Experiments: the declarative definitions under ``experiments/*.toml``, and their sweeps.

An experiment names the report's claim, the workload family that times it, the variants, the
stages to record, fixed parameters, one sweep per profile (``quick``, ``default``, ``full``) with
its warm-ups and repetitions, the figure, and the checks that decide the verdict.  This module
knows the file format; :mod:`fluidbench.bench.workloads` knows what the parameters mean.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluidbench.bench import catalog, workloads
from fluidbench.bench.results import COLUMNS, STAGES
from fluidbench.errors import InputError
from fluidbench.limits import MAX_POINTS
from fluidbench.registry import PROFILES
from fluidbench.shipped import EXPERIMENT_DIR
from fluidbench.tables import Table, read_toml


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
    source: str = ""

    @property
    def family(self) -> workloads.Family:
        return catalog.FAMILIES[self.workload]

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
        points: dict[Point, None] = {}  # ordered, and a point met twice counts once
        for sweep in (settings.sweep, *({**settings.sweep, **extra} for extra in settings.also)):
            for point in self._product(sweep, overrides or {}, chosen):
                points.setdefault(point)
            if len(points) > MAX_POINTS:  # each sweep within it, their union past it
                raise InputError(f"experiment {self.name}: its sweeps (with also) have more "
                                 f"than {MAX_POINTS} points: at most {MAX_POINTS}; sweep fewer "
                                 "values or shard it over several --set runs")
        return list(points)

    def _product(self, sweep: Mapping[str, list[Any]], overrides: Mapping[str, Any],
                 variants: Sequence[str]) -> list[Point]:
        values: dict[str, list[Any]] = {k: [v] for k, v in self.parameters.items()}
        values.update({k: list(v) for k, v in sweep.items()})
        for key, value in overrides.items():
            values[key] = list(value) if isinstance(value, list) else [value]
        for key, options in values.items():
            values[key] = [self.family.params[key].parse(v, self.name) for v in options]
        order = [k for k in self.family.params if k in values]
        size = math.prod(len(values[k]) for k in order) * len(variants)
        if size > MAX_POINTS:
            axes = " x ".join(f"{k} {len(values[k])}" for k in order if len(values[k]) > 1)
            raise InputError(f"experiment {self.name}: the sweep has {size} points ({axes} x "
                             f"{len(variants)} variants): at most {MAX_POINTS}; sweep fewer "
                             "values or shard it over several --set runs")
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
        raise InputError(f"unknown experiment {name!r} (known: {', '.join(files)}, or a "
                         ".toml file)")
    exp = parse(read_toml(path, InputError, "experiment file"), str(path))
    shipped = files.get(exp.name)
    if shipped is not None and shipped.resolve() != path.resolve():
        # its rows would go to the shipped experiment's CSV and be read as that experiment's
        raise InputError(f"{path}: name = {exp.name!r} is a shipped experiment's "
                         f"({shipped}); give your experiment a name of its own")
    if exp.name in RESERVED:
        raise InputError(f"{path}: name = {exp.name!r} is where {RESERVED[exp.name]} writes "
                         f"its rows (OUT/data/{exp.name}.csv); give your experiment a name of "
                         "its own")
    return exp


#: The CSVs that other commands than an experiment file's write (``fluidbench run peers``,
#: ``fluidbench tune``, the browser's tuning): a user's experiment of one of these names
#: would add its rows to theirs.
RESERVED = {"peers": "fluidbench run peers", "peers_grid": "fluidbench run peers",
            "peers_step": "fluidbench run peers", "peers_mesh": "fluidbench run peers",
            "tune": "fluidbench tune"}


def _rank(name: str) -> int:
    order = list(catalog.EXPERIMENTS)
    return order.index(name) if name in order else len(order)


def load_all() -> list[Experiment]:
    """Every shipped experiment, in the report's order (:data:`catalog.EXPERIMENTS`)."""
    return sorted((load(name) for name in experiment_files()),
                  key=lambda e: (_rank(e.name), e.name))


#: What each verdict rule of a ``[[checks]]`` table takes (fluidbench/bench/verdicts.py
#: implements them): argument -> (kind, required).  Every check may also say ``what``.
CHECK_ARGUMENTS: dict[str, dict[str, tuple[str, bool]]] = {
    "grows": {"x": ("column", False), "y": ("stages", False), "variant": ("variant", False)},
    "falls": {"x": ("column", False), "y": ("stages", False), "variant": ("variant", False)},
    "coverage_falls": {"x": ("column", False), "below": ("number", False)},
    "cheap": {"stage": ("stages", True), "than": ("stages", True), "ratio": ("number", False),
              "variant": ("variant", False)},
    "devices_similar": {"stage": ("stages", True), "max_ratio": ("number", False),
                        "variant": ("variant", False)},
    "share_of_frame": {"stage": ("stage", True), "min_share": ("number", False),
                       "largest": ("boolean", False)},
    "faster": {"variant": ("variant", True), "than": ("variant", True),
               "x": ("column", False), "y": ("stages", False)},
    "scales_better": {"variant": ("variant", True), "than": ("variant", True),
                      "x": ("column", False), "y": ("stages", False)},
}

#: Most warm-ups and repetitions a profile may ask for.
MAX_WARMUP, MAX_REPEATS = 100, 1000


def parse(raw: Mapping[str, Any], source: str) -> Experiment:
    """An experiment from its TOML table: every key validated (unknown keys named with the
    allowed ones), every name a plain file name, every parameter in its range."""
    top = Table(raw, "", source, InputError)
    name = top.name("name")
    title = top.string("title")
    section = top.string("section", "")
    claim = top.string("claim")
    family = catalog.FAMILIES.get(top.choice("workload", tuple(catalog.FAMILIES)))
    assert family is not None
    stages = top.choices("stages", tuple(s for s in STAGES if s in family.stages))
    variants = top.choices("variants", tuple(family.variants), [family.default_variant])
    params = top.table("parameters")
    parameters = {key: _parameter(params, family, key, params.get(key))
                  for key in list(params.raw)}
    params.finish()
    profiles_table = top.table("profiles")
    profiles = {}
    for key in list(profiles_table.raw):
        if key not in PROFILES:
            profiles_table.get(key)
            raise profiles_table.fail(key, f"is not a profile: one of {', '.join(PROFILES)}")
        profiles[key] = _profile(profiles_table.table(key), family, parameters)
    profiles_table.finish()
    if not profiles:
        raise top.fail("profiles", f"needs at least one of {', '.join(PROFILES)}")
    f = top.table("figure")
    x = f.choice("x", COLUMNS)
    figure = Figure(x=x, y=_stages(f, "y", stages), series=_columns(f, "series"),
                    logx=f.boolean("logx", False), logy=f.boolean("logy", False),
                    xlabel=f.string("xlabel", x), ylabel=f.string("ylabel", "time (ms)"))
    f.finish()
    checks = tuple(_check(t, stages, family) for t in top.tables("checks"))
    top.finish()
    return Experiment(name=name, title=title, section=section, claim=claim,
                      workload=family.name, variants=variants, stages=stages,
                      parameters=parameters, profiles=profiles, figure=figure, checks=checks,
                      source=source)


def _parameter(table: Table, family: workloads.Family, key: str, value: Any) -> Any:
    if key not in family.params:
        raise table.fail(key, f"is not a parameter of workload {family.name} (its parameters: "
                              f"{', '.join(family.params)})")
    return family.params[key].parse(value, f"{table.source}: {table.where}")


def _profile(table: Table, family: workloads.Family, parameters: Mapping[str, Any]) -> Profile:
    sweep = _sweep(table.table("sweep"), family)
    also = tuple(_sweep(t, family) for t in table.tables("also"))
    settings = Profile(sweep, table.integer("warmup", 1, ge=0, le=MAX_WARMUP),
                       table.integer("repeats", 3, ge=1, le=MAX_REPEATS),
                       table.string("note", ""), also)
    table.finish()
    for extra in (sweep, *({**sweep, **a} for a in also)):
        missing = [k for k in family.params if k not in parameters and k not in extra]
        if missing:
            raise table.fail("sweep", f"leaves {', '.join(missing)} without a value (give it "
                                      "in [parameters] or the sweep)")
    return settings


def _sweep(table: Table, family: workloads.Family) -> dict[str, list[Any]]:
    axes = {}
    for key in list(table.raw):
        value = table.get(key)
        values = value if isinstance(value, list) else [value]
        if not values:
            raise table.fail(key, "is an empty list: a sweep axis needs at least one value")
        axes[key] = [_parameter(table, family, key, v) for v in values]
    table.finish()
    return axes


def _stages(table: Table, key: str, stages: tuple[str, ...]) -> str:
    """A stage, or stages joined by ``+`` (summed per repetition), each among ``stages``."""
    text = table.string(key, max_length=200)
    for stage in text.split("+"):
        if stage not in stages:
            raise table.fail(key, f"= {text!r}: {stage!r} is not among the stages "
                                  f"{', '.join(stages)}")
    return text


def _columns(table: Table, key: str) -> tuple[str, ...]:
    value = table.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, str) and v in COLUMNS
                                              for v in value):
        raise table.fail(key, f"must be a list of results columns ({', '.join(COLUMNS)}), "
                              f"got {value!r}")
    return tuple(value)


def _check(table: Table, stages: tuple[str, ...], family: workloads.Family) -> dict[str, Any]:
    rule = table.choice("rule", tuple(CHECK_ARGUMENTS))
    check: dict[str, Any] = {"rule": rule}
    if table.has("what"):
        check["what"] = table.string("what")
    for arg, (kind, required) in CHECK_ARGUMENTS[rule].items():
        if not table.has(arg):
            if required:
                raise table.fail(arg, f"is required by rule {rule}")
            continue
        if kind == "number":
            check[arg] = table.number(arg)
        elif kind == "boolean":
            check[arg] = table.boolean(arg)
        elif kind == "variant":
            check[arg] = table.choice(arg, tuple(family.variants))
        elif kind == "stage":
            check[arg] = table.choice(arg, STAGES)
        elif kind == "stages":
            check[arg] = _stages(table, arg, stages)
        else:
            check[arg] = table.string(arg, max_length=40)
    table.finish()
    return check


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs; a comma-separated VALUE is a list (it replaces a sweep axis)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set {item!r}: expected KEY=VALUE")
        parts = [_scalar(t.strip()) for t in text.split(",")]
        if any(p == "" for p in parts):
            raise InputError(f"--set {item!r}: an empty value")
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
