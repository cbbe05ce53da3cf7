"""The ``peers`` experiment through the harness: ``experiments/peers/peers.toml`` -> three sweeps
(grid, step, mesh) -> rows of ``<out>/data/peers_<work>.csv``.

Each work is one harness experiment (``peers_grid``, ``peers_step``, ``peers_mesh``, also the
names of their workload families) whose variants are the tools of that work, so the harness's
warm-ups, repetitions, ``--resume``, ``--shard`` and CSV schema apply unchanged.  The definition
lives in its own folder because it is not one of the report's figures: ``fluidbench reproduce``
runs it only when the ``peers`` extra is installed (:func:`extra_installed`).

A tool that cannot run (package missing, no CUDA device, its process crashed) still writes its
rows, with an empty ``ms`` and the reason in ``note``, so the report can say why it is absent.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fluidbench.bench import experiment as experiments
from fluidbench.bench import harness, results, workloads
from fluidbench.bench.peers import TOOLS, PeerProcess, PeerUnavailable, start, tools_for
from fluidbench.bench.peers.work import WORKS
from fluidbench.errors import InputError
from fluidbench.limits import MAX_SAMPLES
from fluidbench.tables import read_toml

NAME = "peers"
DEFINITION = experiments.EXPERIMENT_DIR / "peers" / "peers.toml"
#: The packages only the ``peers`` extra brings (scipy and scikit-image come with ``dev``).
EXTRA_PACKAGES = ("pysplishsplash", "taichi", "vtkmodules", "mcubes")
STAGE = {"grid": "grid", "step": "step", "mesh": "mesh"}
SIZE = {"grid": "N", "step": "N", "mesh": "S"}
RUN_TIMEOUT_S = 300.0


def family_name(work: str) -> str:
    return f"peers_{work}"


# --------------------------------------------------------------------------- workload


class PeerWorkload:
    """A harness workload whose repetitions run in the tool's own subprocess.

    When the tool cannot run, or its process dies part-way, the remaining repetitions time
    nothing (``nan``) and :meth:`info` carries the reason as ``note``: a skipped tool is a
    recorded fact, never a failed sweep.
    """

    def __init__(self, tool: str, params: Mapping[str, Any]) -> None:
        self.tool = TOOLS[tool]
        self.params = dict(params)
        self.stage = STAGE[self.tool.work]
        self.note = ""
        self.last_info: dict[str, Any] = {}
        self.peer: PeerProcess | None = None
        try:
            self.peer = start(tool, self.params, timeout=RUN_TIMEOUT_S)
        except PeerUnavailable as exc:
            self.note = str(exc)

    def _lost(self, exc: PeerUnavailable) -> None:
        self.note = str(exc)
        if self.peer is not None:
            self.peer.close()
        self.peer = None

    def setup(self) -> None:
        if self.peer is not None:
            try:
                self.peer.setup()
            except PeerUnavailable as exc:
                self._lost(exc)

    def run(self) -> dict[str, float]:
        if self.peer is not None:
            try:
                return self.peer.run()
            except PeerUnavailable as exc:
                self._lost(exc)
        return {self.stage: math.nan}

    def info(self) -> dict[str, Any]:
        if self.peer is not None:
            try:
                self.last_info = schema_info(self.peer.info())
            except PeerUnavailable as exc:
                self._lost(exc)
        info = dict(self.last_info) or {**self.params, "renderer": f"{self.tool.label} "
                                                                   "(not run)", "clock": "wall"}
        if self.note:
            info["note"] = self.note
        return {k: v for k, v in info.items() if k in results.COLUMNS}

    def close(self) -> None:
        if self.peer is not None:
            self.peer.close()


def schema_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """A peer's info as CSV columns; what has no column of its own joins ``config``."""
    known = {k: v for k, v in info.items() if k in results.COLUMNS}
    rest = [f"{k}={v}" for k, v in info.items() if k not in results.COLUMNS]
    if rest:
        known["config"] = " ".join(filter(None, [str(known.get("config", "")), *rest]))
    return known


def _register_families() -> None:
    sizes = {"N": workloads.Param("N", int, "number of particles (grid points, or the dam-break "
                                           "scaled to about N)", 2, 1 << 26),
             "S": workloads.Param("S", int, "field samples per axis (S^3 samples)", 2,
                                   MAX_SAMPLES)}
    helps = {"grid": "neighbour grid build: fluidbench's sorts against NumPy and scipy",
             "step": "one SPH step of the dam-break: fluidbench against SPlisHSPlasH and Taichi",
             "mesh": "marching cubes of one field: fluidbench against scikit-image, VTK, "
                     "PyMCubes"}
    for work in WORKS:
        size = SIZE[work]
        power = 3 if size == "S" else 1
        tools = tools_for(work)
        family = workloads.Family(
            family_name(work), helps[work], {size: sizes[size]}, (STAGE[work],),
            lambda p, size=size, power=power: float(p[size]) ** power, tools[0].name)
        workloads.FAMILIES[family.name] = family
        for tool in tools:
            workloads.register(family.name, tool.name)(
                lambda params, name=tool.name: PeerWorkload(name, params))


_register_families()


# --------------------------------------------------------------------------- definition


def load(path: Path = DEFINITION) -> dict[str, experiments.Experiment]:
    """The three sweeps of ``peers.toml``, one harness experiment each, keyed by work."""
    raw = read_toml(Path(path), InputError, "peers definition")
    out = {}
    for work in WORKS:
        if work not in raw:
            raise InputError(f"{path}: [{work}] is required (one table per work: "
                             f"{', '.join(WORKS)})")
        table = dict(raw[work])
        size = SIZE[work]
        sub = {"name": family_name(work), "title": table.get("title", work), "section": "peers",
               "claim": raw.get("claim", ""), "workload": family_name(work),
               "variants": table.get("variants", [t.name for t in tools_for(work)]),
               "stages": [STAGE[work]], "profiles": table["profiles"],
               "figure": {"x": size, "y": STAGE[work], "logx": True, "logy": True,
                          "xlabel": table.get("xlabel", size)}}
        out[work] = experiments.parse(sub, f"{path} [{work}]")
    return out


def extra_installed() -> list[str]:
    """The ``peers`` extra's packages that are missing here (empty: all installed)."""
    return [name for name in EXTRA_PACKAGES if importlib.util.find_spec(name) is None]


def run(profile: str = "default", out: Path = Path("reports"),
        overrides: Mapping[str, Any] | None = None, variants: Sequence[str] | None = None,
        device: str | None = None, resume: bool = False, shard: tuple[int, int] = (0, 1),
        progress: bool | None = None, replace: bool = False,
        run_id: str | None = None) -> list[harness.SweepResult]:
    """Every work's sweep into ``<out>/data/peers_<work>.csv``.  ``variants`` may mix works (each
    work measures its own); an override applies to the works that have that parameter."""
    definitions = load()
    unknown = [v for v in variants or () if v not in TOOLS]
    if unknown:
        raise InputError(f"--variants {unknown[0]}: not a peers tool (tools: "
                         f"{', '.join(TOOLS)})")
    known = {k for exp in definitions.values() for k in exp.family.params}
    foreign = [k for k in overrides or {} if k not in known]
    if foreign:
        raise InputError(f"--set {foreign[0]}: not a parameter of experiment peers "
                         f"(its parameters: {', '.join(sorted(known))})")
    done = []
    run_id = run_id or results.new_run_id()  # the three works are one run
    for work, exp in definitions.items():
        mine = [v for v in variants or () if TOOLS[v].work == work]
        if variants and not mine:
            continue
        own = {k: v for k, v in (overrides or {}).items() if k in exp.family.params}
        done.append(harness.run(exp, profile, out, own, mine or None, device, resume, shard,
                                progress, replace, run_id))
    return done
