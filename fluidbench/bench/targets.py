"""The performance targets of the variants beyond the report, each judged from the rows of one
reference run: the two sides of a target come from the same CSVs, measured side by side on the
same device, and each target says why it is the bar.

Every target names the experiment and the point it reads; where the run lacks that point
(a profile that does not reach it, a device that was not there) the table says so rather
than fall back on another size.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pandas as pd

from fluidbench.bench.markdown import markdown_table
from fluidbench.bench.results import PIPELINE
from fluidbench.bench.stats import summary
from fluidbench.scene import Scene

MET, NOT_MET, UNMEASURED = "met", "**not met**", "not measured"


@dataclass(frozen=True)
class Outcome:
    device: str
    measured: str
    status: str


def _medians(rows: pd.DataFrame, stage: str, where: Callable[[pd.DataFrame], pd.Series]
             ) -> pd.DataFrame:
    """Median ``stage`` time per device, variant and point of the rows ``where`` selects."""
    columns = ["N", "S", "eps", "dphi", "scene"]
    selected = rows[where(rows)] if not rows.empty else rows
    if selected.empty:
        return pd.DataFrame(columns=["device", "variant", "point", "median", *columns])
    return summary(selected, stage, columns)


def _ratio(table: pd.DataFrame, slow: str, fast: str, limit: float, at: str,
           higher_is_met: bool = True) -> list[Outcome]:
    """Per device: median of ``slow`` over median of ``fast`` against ``limit``."""
    out = []
    for device, mine in table.groupby("device"):
        by = mine.set_index("variant")["median"]
        if slow not in by or fast not in by:
            continue
        ratio = float(by[slow] / by[fast])
        ok = ratio >= limit if higher_is_met else ratio <= limit
        out.append(Outcome(str(device), f"{fast} {by[fast]:.3g} ms, {slow} {by[slow]:.3g} ms "
                           f"({at}): x{ratio:.3g}", MET if ok else NOT_MET))
    return out


def incremental(rows: pd.DataFrame) -> list[Outcome]:
    """A coherent dam-break step at the scene's dt, the largest N measured (the target: 256K)."""
    table = _medians(rows, "sort", lambda r: r["point"].str.contains("dt_scale=1.0 ")
                     & (r["scene"] == "dam-break"))
    if table.empty:
        return []
    largest = table["N"].max()
    out = _ratio(table[table["N"] == largest], "bitonic", "incremental", 3.0,
                 f"N = {int(largest)}")
    # a scaled dam-break holds 250000 particles for 256000 asked (262144 scales past 2^18)
    if largest < 0.95 * 262144:
        out = [Outcome(o.device, o.measured + "; the target's N = 256K is in the full "
                       "profile only", f"{o.status} at N = {int(largest)}") for o in out]
    return out


def counting(rows: pd.DataFrame) -> list[Outcome]:
    table = _medians(rows, "sort", lambda r: r["N"] == 262144)
    return _ratio(table, "bitonic", "counting", 5.0, "N = 262144")


def field_reuse(rows: pd.DataFrame) -> list[Outcome]:
    """The fastest reuse (either form) whose max abs(delta phi) stays below 1 % of iso,
    against the full field."""
    out = []
    table = _medians(rows, "field", lambda r: r["N"].notna())
    for device, mine in table.groupby("device"):
        full = mine[mine["variant"] == "full"]["median"].median()
        reuse = mine[mine["variant"].isin(["reuse", "reuse-compute"])].copy()
        if reuse.empty or pd.isna(full):
            continue
        iso = Scene.load(str(reuse["scene"].iloc[0])).surface.iso
        within = reuse[reuse["dphi"] < 0.01 * iso]
        if within.empty:
            out.append(Outcome(str(device), "no tolerance keeps max dphi below 1 % of iso",
                               NOT_MET))
            continue
        best = within.loc[within["median"].idxmin()]
        ratio = float(full / best["median"])
        out.append(Outcome(str(device), f"{best['variant']} {best['median']:.3g} ms "
                           f"(eps = {best['eps']:.2g},"
                           f" max dphi {best['dphi']:.2g} = {100 * best['dphi'] / iso:.2g} % of "
                           f"iso), full {full:.3g} ms: x{ratio:.3g}",
                           MET if ratio >= 2.0 else NOT_MET))
    return out


def frame(rows: pd.DataFrame) -> list[Outcome]:
    table = _medians(rows, "frame", lambda r: r["N"] == 65536)
    return _ratio(table, "report", "best", 3.0, "64K dam-break, S = 64")


def best_every_stage(rows: pd.DataFrame) -> list[Outcome]:
    """``best`` against the report's method stage by stage, at every frame point both
    measured on a device: the slowest stage of best, relative to the report's.  A stage is
    slower only where best's repetitions are: its first quartile above the report's third
    (a difference inside both runs' spread is no difference, as where a browser's best runs
    the report's very passes)."""
    out = []
    timed = rows[rows["ms"].notna() & rows["variant"].isin(["best", "report"])]
    stages = [s for s in PIPELINE if s in set(timed["stage"])]
    for device, mine in timed.groupby(timed["device"].astype(str)):
        worst: tuple[float, str, bool] | None = None
        slower = False
        for stage in stages:
            table = summary(mine, stage, ["N", "S"]).set_index(["variant", "N", "S"])
            if not {"best", "report"} <= set(table.index.get_level_values("variant")):
                continue
            best, report = table.loc["best"], table.loc["report"]
            for key in best.index.intersection(report.index):
                ratio = float(best.loc[key, "median"] / report.loc[key, "median"])
                apart = bool(best.loc[key, "q1"] > report.loc[key, "q3"])
                slower = slower or apart
                if worst is None or ratio > worst[0]:
                    worst = (ratio, f"{stage} at N = {int(key[0])}, S = {int(key[1])}", apart)
        if worst is not None:
            spread = ("" if worst[0] <= 1.0 else ", beyond both runs' spread" if worst[2]
                      else ", within both runs' spread")
            out.append(Outcome(device, f"best's slowest stage against the report's: "
                               f"x{worst[0]:.3g} of its time ({worst[1]}{spread})",
                               NOT_MET if slower else MET))
    return out


def step_against_splishsplash(rows: pd.DataFrame) -> list[Outcome]:
    table = _medians(rows, "step", lambda r: r["N"] == 65536)
    return _ratio(table, "splishsplash-wcsph", "fluidbench-best", 1.0, "N = 65536")


def compact_against_flying_edges(rows: pd.DataFrame) -> list[Outcome]:
    table = _medians(rows, "mesh", lambda r: r["S"] == 256)
    return _ratio(table, "fluidbench-compact", "vtk-flyingedges", 2.0, "S = 256",
                  higher_is_met=False)


def gpu_million(rows: pd.DataFrame) -> list[Outcome]:
    """1M particles under 3 ms a step on an NVIDIA GPU (peers or update rows)."""
    nvidia = rows[rows["renderer"].fillna("").astype(str).str.contains("NVIDIA", case=False)
                  & (rows["N"] >= 1_000_000)]
    table = _medians(nvidia, "step", lambda r: r["variant"] == "fluidbench-best")
    return [Outcome(str(row["device"]), f"{row['median']:.3g} ms at N = {int(row['N'])}",
                    MET if row["median"] < 3.0 else NOT_MET) for _, row in table.iterrows()]


_NO_ROWS = "no rows for it in this run"

#: (target, why it is the bar, experiment whose rows it reads, the judge, what a run without
#: the rows lacks)
TARGETS: list[tuple[str, str, str, Callable[[pd.DataFrame], list[Outcome]], str]] = [
    ("incremental sort >= 3x faster than full bitonic, coherent dam-break step, N = 256K",
     "the report's own proposal for its bottleneck stage: a step moves few keys between cells, "
     "so a sort that exploits it must cost a third of the full network or it is not worth "
     "keeping the previous order", "incremental_sort", incremental, _NO_ROWS),
    ("counting sort >= 5x faster than bitonic at N = 256K",
     "bitonic sorting needs log2 N (log2 N + 1) / 2 = 171 passes over the keys at 256K, a "
     "counting sort three: a fifth of the time is the least the modern method should buy",
     "sorting", counting, _NO_ROWS),
    ("field reuse >= 2x faster than the full field, max abs(dphi) < 1 % of iso",
     "the report's second proposal: reuse must at least halve the field's cost to pay for its "
     "bookkeeping, and an error of 1 % of iso moves the surface well under a sample spacing",
     "field_reuse", field_reuse, _NO_ROWS),
    ("whole 64K dam-break frame, best variants >= 3x faster than the report's",
     "what an engineer gains by taking the variants over the report's pipeline: x3 turns the "
     "report's 10 frames a second into 30", "frame", frame, _NO_ROWS),
    ("best no slower than the report's method in any stage, every frame point",
     "best is what this device's measurement chose; a stage where it loses to the report's "
     "own pass means the choice is wrong for that stage on this device (slower: best's "
     "repetitions above the report's, first quartile over third)", "frame", best_every_stage,
     _NO_ROWS),
    ("best 64K step no slower than SPlisHSPlasH WCSPH, same machine",
     "SPlisHSPlasH is the reference SPH library (multi-threaded C++ on the CPU): a GPU pipeline "
     "slower than it on the same machine gives no reason to use it", "peers_step",
     step_against_splishsplash, _NO_ROWS + " (the peers extra runs it)"),
    ("compact marching cubes at 256^3 within 2x of VTK Flying Edges",
     "Flying Edges is the fastest widely used surface extractor; within 2x of it on the same "
     "machine, the GPU's extraction is not what holds a frame back", "peers_mesh",
     compact_against_flying_edges, _NO_ROWS + " (the peers extra runs it)"),
    ("1M particles under 3 ms a step on an NVIDIA GPU",
     "the scale of real-time fluids on a desktop GPU: a million particles in a fifth of a "
     "60 Hz frame, leaving the rest for drawing", "peers_step", gpu_million,
     "no NVIDIA GPU among this run's devices (peers, full profile, on one)"),
]


def section(ctx: Any) -> str | None:
    """REPORT.md's "Performance targets" table (``ctx``: the report's context)."""
    body = []
    for target, why, experiment, judge, missing in TARGETS:
        outcomes = judge(ctx.of(experiment))
        if not outcomes:
            body.append([target, why, "-", missing, UNMEASURED])
        for o in outcomes:
            body.append([target, why, o.device, o.measured, o.status])
    if all(row[-1] == UNMEASURED for row in body):
        return None
    return "## Performance targets\n\n" + (
        "Each target judged from this run's CSVs, both sides measured in the same run on the "
        "same device (medians; `fluidbench/bench/targets.py`), with the reason it is the "
        "bar.\n\n") + markdown_table(
        ["target", "why this bar", "device", "measured", "status"], body)
