"""The ``speed_accuracy`` experiment: what each speed trade costs in accuracy.

One sweep over C, S, the query, dt (as a multiple of the scene's) and the variants; each point
gives the whole-frame time (median of the repetitions, as every experiment) and, once per point,
the error metrics of :mod:`fluidbench.accuracy` on the state the repetitions left behind (an
evolved, disordered state: on the initial lattice every query sees all it needs):

    recall         fraction of true neighbours within h the query returns
    density_error  mean relative density error that the missed neighbours cause
    force_error    relative error of one step's velocity change, GPU against the float64
                   reference over the exact neighbourhood
    dt_error       RMS position difference (in h) after 25 steps against 200 steps of dt / 8
    surface_error  Hausdorff distance (in h) of the mesh at S to the mesh at 2 S (<= 128)

The REPORT.md section (:func:`section`, the report's ``speed_accuracy`` slot) draws time
against each error with the Pareto front marked, tabulates the front, and names the fastest
setting within a few error budgets.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fluidbench import accuracy
from fluidbench.bench import workloads
from fluidbench.bench.markdown import markdown_table
from fluidbench.bench.stats import summary
from fluidbench.scene import Scene

NAME = "speed_accuracy"
METRICS = {
    "recall": ("neighbour recall (1 = every neighbour)", False),
    "density_error": ("mean relative density error", True),
    "force_error": ("relative force error vs exact float64", True),
    "dt_error": ("position divergence dt vs dt/8 (h)", True),
    "surface_error": ("mesh at S vs 2S, Hausdorff (h)", True),
}
#: Error budgets a user might hold, for the advice in REPORT.md (metric: largest error).
BUDGETS = {
    "loose": {"recall": 0.9, "density_error": 0.05, "dt_error": 0.5, "surface_error": 1.0},
    "moderate": {"recall": 0.98, "density_error": 0.01, "dt_error": 0.2, "surface_error": 0.5},
    "tight": {"recall": 0.999, "density_error": 0.001, "dt_error": 0.05, "surface_error": 0.25},
}
DT_STEPS, REFINE = 25, 8

_DT = workloads.Param("dt_scale", int, "time step as a multiple of the (scaled) scene's dt",
                      1, 64)
FAMILY = workloads.Family(
    "accuracy", "whole frames of a scaled scene and the accuracy of that setting",
    {**workloads._SIM, "S": workloads._S, "dt_scale": _DT},
    ("sort", "index", "density", "force", "field", "mesh", "render", "frame"),
    lambda p: 2 * workloads._sort_cost(p["N"]) * (1 + REFINE) + 300 * p["S"] ** 3, "report")


class AccuracyWorkload(workloads.FrameWorkload):
    """Whole frames (timed) at one setting, then its errors (untimed, once)."""

    def __init__(self, params: Mapping[str, Any], values: Mapping[str, Any] | None) -> None:
        base = workloads.scaled_scene(params, values)
        super().__init__(params, {**(values or {}),
                                  "sph.dt": base.sph.dt * int(params["dt_scale"])})

    def info(self) -> dict[str, Any]:
        return {**super().info(), "dt": self.scene.sph.dt, **errors(self.scene, self.sim.state())}


#: The metrics that do not depend on the surface, by :func:`_physics_key`: the points of a
#: sweep that differ only in S reach the same state bit for bit (the surface never touches the
#: particles), so their 225-step dt_error runs once per process, not once per S.
_PHYSICS_ERRORS: dict[str, dict[str, float]] = {}


def _physics_key(scene: Scene, state: Mapping[str, np.ndarray]) -> str:
    """The scene's settings bar ``[surface]`` and the state's exact bits."""
    digest = hashlib.sha256()
    physics = {k: v for k, v in scene.raw.items() if k != "surface"}
    digest.update(json.dumps(physics, sort_keys=True, default=repr).encode())
    for key in ("position", "velocity"):
        array = np.ascontiguousarray(state[key])
        digest.update(f"{key}{array.dtype}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def errors(scene: Scene, state: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The accuracy metrics of ``scene`` at a simulated ``state`` (domain coordinates)."""
    here = accuracy.scene_at(scene, state["position"], state["velocity"])
    local = here.positions - here.domain.lo
    key = _physics_key(scene, state)
    if key not in _PHYSICS_ERRORS:
        neighbours = accuracy.neighbour_accuracy(here)
        stage = accuracy.stage_error(here, exact=True)
        divergence = accuracy.time_step_divergence(here, DT_STEPS * here.sph.dt, REFINE)
        _PHYSICS_ERRORS[key] = {"recall": neighbours.recall,
                                "density_error": neighbours.density_error_mean,
                                "force_error": stage.force, "dt_error": divergence.rms}
    out = dict(_PHYSICS_ERRORS[key])
    if scene.surface is not None:
        samples = scene.surface.samples
        out["surface_error"] = accuracy.simulation_surface_distance(
            here, local, state["density"], samples, min(2 * samples, 128),
            scene.surface.method)
    return {k: float(f"{v:.6g}") for k, v in out.items()}


def setting(values: Mapping[str, Any] | None) -> workloads.Factory:
    """Frames of the scaled scene with ``values`` changed, and their errors."""
    return lambda params: AccuracyWorkload(params, values)


# --------------------------------------------------------------------------- analysis


def points(rows: pd.DataFrame) -> pd.DataFrame:
    """One line per device, variant and point: frame median and the metrics."""

    keep = ["N", "C", "S", "query", "dt", *METRICS]
    table = summary(rows, "frame", [c for c in keep if c in rows.columns])
    table = table.rename(columns={"median": "frame_ms"})
    # a larger dt buys speed per simulated second, not per frame: the speed axis is the
    # compute time one simulated second costs (frames per second of simulation = 1 / dt)
    table["cost"] = table["frame_ms"] / 1000.0 / table["dt"]
    return table


def pareto(table: pd.DataFrame, metric: str) -> pd.DataFrame:
    """The points no other point beats on both cost (per simulated second) and this metric."""
    lower_is_better = METRICS[metric][1]
    data = table.dropna(subset=[metric, "cost"])
    error = data[metric] if lower_is_better else -data[metric]
    order = np.lexsort((error.to_numpy(), data["cost"].to_numpy()))
    front, best = [], math.inf
    for index in order:
        if error.iloc[index] < best:
            front.append(data.index[index])
            best = error.iloc[index]
    return data.loc[front]


def fastest_within(table: pd.DataFrame, budget: Mapping[str, float]) -> pd.Series | None:
    ok = pd.Series(True, index=table.index)
    for metric, limit in budget.items():
        if metric not in table.columns or table[metric].isna().all():
            continue
        lower_is_better = METRICS[metric][1]
        ok &= table[metric] <= limit if lower_is_better else table[metric] >= limit
    chosen = table[ok]
    return None if chosen.empty else chosen.loc[chosen["cost"].idxmin()]


def plot(table: pd.DataFrame, out: Path) -> list[Path]:
    from fluidbench.bench import plots  # matplotlib: loaded by what draws, not by a run

    metrics = [m for m in METRICS if m in table.columns and table[m].notna().any()]
    fig, axes = plots.plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.6),
                                   squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=True):
        for query, group in table.groupby("query"):
            ax.scatter(group["cost"], group[metric], s=14, label=str(query), alpha=0.7)
        front = pareto(table, metric).sort_values("cost")
        ax.step(front["cost"], front[metric], where="post", color="k", lw=1,
                label="Pareto front")
        ax.set_title(METRICS[metric][0], fontsize=9)
        if METRICS[metric][1] and (table[metric] > 0).all():
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    # one label for the shared x axis: one per panel overlapped its neighbours'
    fig.supxlabel("compute s per simulated s (median frame / dt)", fontsize=10)
    return plots.save(fig, out, NAME)


def _setting(row: pd.Series) -> str:
    return (f"{row['variant']}, query {row['query']}, C = {row['C']:g}, S = {row['S']:g}, "
            f"dt = {row['dt']:.3g} s")


def section(ctx: Any) -> str | None:
    """The REPORT.md section (``ctx`` a :class:`fluidbench.bench.report.Context`)."""
    rows = ctx.of(NAME)
    if rows.empty:
        return None
    table = points(rows)
    plot(table, ctx.out / "figures")
    parts = ["## Speed against accuracy",
             f"![speed against accuracy](figures/{NAME}.png)",
             "Each point is one setting of the dam-break scene (C = 0: the scene's own grid); "
             "its cost is the compute time one simulated second takes (the median whole "
             "frame divided by dt, so a larger dt is cheaper although its frames are not), "
             "errors are measured once on the state the repetitions left (see "
             "fluidbench/bench/speed_accuracy.py for each metric)."]
    for metric in METRICS:
        if metric not in table.columns or table[metric].isna().all():
            continue
        front = pareto(table, metric).sort_values("cost")
        body = [[r.device, _setting(r), f"{r.frame_ms:.2f}", f"{r.cost:.3g}", f"{r[metric]:.4g}"]
                for _, r in front.iterrows()]
        parts.append(f"**Pareto front, {METRICS[metric][0]}**\n\n" + markdown_table(
            ["device", "setting", "frame ms", "s per simulated s", metric], body))
    advice = []
    for device, mine in table.groupby("device"):
        for name, budget in BUDGETS.items():
            best = fastest_within(mine, budget)
            limits = ", ".join(f"{k} {'>=' if not METRICS[k][1] else '<='} {v:g}"
                               for k, v in budget.items())
            advice.append(f"- {device}, {name} budget ({limits}): " + (
                f"{_setting(best)} ({best['frame_ms']:.2f} ms a frame, {best['cost']:.3g} s per "
                f"simulated s)" if best is not None
                else "no measured setting meets it"))
    parts.append("**Which setting to pick for an error budget**\n\n" + "\n".join(advice))
    return "\n\n".join(parts)
