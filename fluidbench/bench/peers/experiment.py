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
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fluidbench.bench import experiment as experiments
from fluidbench.bench import harness, results
from fluidbench.bench.peers import TOOLS, tools_for
from fluidbench.bench.peers.families import SIZE, family_name
from fluidbench.bench.peers.work import WORKS
from fluidbench.errors import InputError
from fluidbench.tables import read_toml

NAME = "peers"
DEFINITION = experiments.EXPERIMENT_DIR / "peers" / "peers.toml"
#: The packages only the ``peers`` extra brings (scipy and scikit-image come with ``dev``).
EXTRA_PACKAGES = ("pysplishsplash", "taichi", "vtkmodules", "mcubes")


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
               "stages": [work], "profiles": table["profiles"],
               "figure": {"x": size, "y": work, "logx": True, "logy": True,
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
