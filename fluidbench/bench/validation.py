"""The ``validation`` experiment: the simulator against known answers.

Variants (each a whole run; its repetition's ``step`` time is the mean per step):

    surge-front   the dam-break scaled to N, without its surface, run to T_END s; its front
                  (the farthest particle plus half a spacing) against Martin & Moyce (1952):
                  ``front_error`` is mean |Z - Z_mm| at their times (Z = z / a,
                  T = t sqrt(2 g / a)), ``bound_ratio`` the largest (z - a) / (2 sqrt(g H) t),
                  which the shallow-water dam break bounds by 1
    column        the column scaled to N, settled by dynamic relaxation and then held
                  (:func:`fluidbench.accuracy.settle_column`); ``slope_ratio`` is the fitted
                  slope of its time-averaged pressure against depth over rho0 g (1 = exact
                  hydrostatics), ``hydro_error`` the mean |p - rho0 g depth| / (rho0 g H)

The measured curve, Z against T or pressure head against depth, is kept in the ``curve``
column as "x y" pairs separated by ";", so the figure is drawn from the CSV alone.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from fluidbench import accuracy
from fluidbench.bench import workloads
from fluidbench.scene import Scene

NAME = "validation"
T_END = 0.3  # s: the dam-break's front reaches the far wall (z = 1 m) at about 0.32 s
RELAX, HOLD, DAMP_EVERY = 0.4, 0.2, 0.01  # s of simulated time for settle_column

workloads.FAMILIES[NAME] = workloads.Family(
    NAME, "the simulator against known answers: a dam-break front and a settled column",
    {"N": workloads._N, "query": workloads._QUERY}, ("step",),
    lambda p: 4000 * workloads._sort_cost(p["N"]) / max(p["N"], 1), "surge-front")


def _scene(name: str, params: Mapping[str, Any]) -> Scene:
    scene = workloads.scaled_scene({"scene": name, "N": params["N"], "C": 0,
                                    "query": params["query"]})
    return scene.without_surface()


def _curve(x: np.ndarray, y: np.ndarray) -> str:
    return ";".join(f"{a:.5g} {b:.5g}" for a, b in zip(x, y, strict=True))


def parse_curve(text: object) -> tuple[np.ndarray, np.ndarray]:
    """The ``curve`` column back as (x, y) arrays."""
    if not isinstance(text, str) or not text:
        return np.empty(0), np.empty(0)
    pairs = np.array([[float(v) for v in pair.split()] for pair in text.split(";")])
    return pairs[:, 0], pairs[:, 1]


class _WholeRun:
    """One repetition is one whole run from the scene's initial state, which makes and
    releases its own simulation; its time is reported per step."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    def setup(self) -> None:
        """Every run starts from the scene's initial state."""

    def close(self) -> None:
        """Each run makes and releases its own simulation."""

    def _describe(self, cells: int, **metrics: Any) -> dict[str, Any]:
        return {"N": self.scene.n, "C": cells, "scene": self.scene.name,
                "query": self.scene.grid.query, "dt": self.scene.sph.dt, **metrics}


def _per_step(start: float, steps: int) -> dict[str, float]:
    return {"step": (time.perf_counter() - start) * 1e3 / max(1, steps)}


class SurgeFrontWorkload(_WholeRun):
    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(_scene("dam-break", params))
        self.front: accuracy.SurgeFront | None = None

    def run(self) -> dict[str, float]:
        start = time.perf_counter()
        self.front = accuracy.run_surge_front(self.scene, T_END)
        return _per_step(start, round(T_END / self.scene.sph.dt))

    def info(self) -> dict[str, Any]:
        front = self.front
        assert front is not None, "info() follows a run()"
        return self._describe(int(self.scene.grid.cells[0]),
                              front_error=round(front.mean_abs_error, 4),
                              bound_ratio=round(front.shallow_water_ratio, 4),
                              curve=_curve(front.T, front.Z))


class ColumnWorkload(_WholeRun):
    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(_scene("column", params))
        self.column: accuracy.SettledColumn | None = None

    def run(self) -> dict[str, float]:
        dt = self.scene.sph.dt
        every = max(1, round(DAMP_EVERY / dt))
        start = time.perf_counter()
        self.column = accuracy.settle_column(
            self.scene, relax_steps=round(RELAX / dt), damp_every=every,
            hold_steps=round(HOLD / dt), sample_every=every)
        return _per_step(start, self.column.relax_steps + self.column.hold_steps)

    def info(self) -> dict[str, Any]:
        column = self.column
        assert column is not None, "info() follows a run()"
        return self._describe(int(self.scene.grid.cells[1]),
                              slope_ratio=round(column.hydrostatic.slope_ratio, 4),
                              hydro_error=round(column.hydrostatic.error, 4),
                              speed=round(column.speed, 5),
                              curve=_curve(column.depth, column.pressure_head))


workloads.register(NAME, "surge-front")(SurgeFrontWorkload)
workloads.register(NAME, "column")(ColumnWorkload)


# --------------------------------------------------------------------------- report


def _runs(rows: pd.DataFrame) -> pd.DataFrame:
    """One line per device, variant and point (the last repetition's metrics)."""
    keep = [c for c in ("device", "variant", "N", "query", "dt", "front_error", "bound_ratio",
                        "slope_ratio", "hydro_error", "speed", "curve") if c in rows.columns]
    return rows[keep].drop_duplicates(subset=["device", "variant", "N", "query"], keep="last")


def plot(runs: pd.DataFrame, out: Any) -> list[Any]:
    from fluidbench.bench import plots

    fig, (front_ax, column_ax) = plots.plt.subplots(1, 2, figsize=(10.5, 4.2))
    mm = accuracy.martin_moyce()
    for a_in, marker in zip(sorted(set(mm["a_in"])), ("o", "s"), strict=False):
        mine = mm["a_in"] == a_in
        front_ax.scatter(mm["T"][mine], mm["Z"][mine], marker=marker, color="k", s=18,
                         zorder=3, label=f"Martin & Moyce 1952, a = {a_in:g} in")
    t_max = 0.0
    for _, run in runs[runs["variant"] == "surge-front"].iterrows():
        t, z = parse_curve(run["curve"])
        t_max = max(t_max, float(t.max()) if t.size else 0.0)
        front_ax.plot(t, z, label=f"{run['device']}, {run['query']}, N = {int(run['N'])}")
    t = np.linspace(0.0, max(t_max, 1.0), 50)
    # z = a + 2 sqrt(g H) t with H = 2a: Z = 1 + 2 T
    front_ax.plot(t, 1.0 + 2.0 * t, "k--", lw=1, label="shallow-water bound 2 sqrt(gH)")
    front_ax.set_xlabel("T = t sqrt(2g / a)")
    front_ax.set_ylabel("Z = z / a")
    front_ax.set_title("dam-break surge front", fontsize=9)
    front_ax.set_ylim(0.9, 3.0)
    front_ax.set_xlim(0.0, max(t_max, 1.0) * 1.05)
    depth_max = 0.0
    for _, run in runs[runs["variant"] == "column"].iterrows():
        depth, head = parse_curve(run["curve"])
        depth_max = max(depth_max, float(depth.max()) if depth.size else 0.0)
        column_ax.plot(depth, head, "o-", ms=3,
                       label=f"{run['device']}, {run['query']}, N = {int(run['N'])}")
    line = np.linspace(0.0, max(depth_max, 0.1), 2)
    column_ax.plot(line, line, "k--", lw=1, label="rho0 g depth")
    column_ax.set_xlabel("depth below the free surface (m)")
    column_ax.set_ylabel("time-averaged pressure / (rho0 g) (m)")
    column_ax.set_title("settled column", fontsize=9)
    for ax in (front_ax, column_ax):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return plots.save(fig, out, f"{NAME}_physics")


def _front_words(run: pd.Series) -> str:
    error, ratio = float(run["front_error"]), float(run["bound_ratio"])
    return (f"mean abs(Z - Z_mm) = {error:.3g} at the Martin & Moyce times; the front's largest "
            f"speed over the shallow-water bound is x{ratio:.2f} "
            + ("(within it)" if ratio <= 1.0 else "(**beyond it**: faster than physics allows)"))


def _column_words(run: pd.Series) -> str:
    slope, error = float(run["slope_ratio"]), float(run["hydro_error"])
    return (f"pressure slope {slope:.3g} x rho0 g (1 = exact), mean abs(p - rho0 g depth) "
            f"{error:.3g} of rho0 g H, mean speed {float(run['speed']):.3g} m/s while held")


def section(ctx: Any) -> str | None:
    """The REPORT.md section "Physics against known answers"."""
    from fluidbench.bench import report

    rows = ctx.of(NAME)
    if rows.empty:
        return None
    runs = _runs(rows)
    plot(runs, ctx.out / "figures")
    body = []
    for _, run in runs.sort_values(["variant", "device", "query", "N"]).iterrows():
        words = _front_words(run) if run["variant"] == "surge-front" else _column_words(run)
        body.append([run["device"], run["variant"], f"{int(run['N'])}", str(run["query"]),
                     f"{float(run['dt']):.3g}", words])
    return "\n\n".join([
        "## Physics against known answers",
        f"![physics against known answers](figures/{NAME}_physics.png)",
        "The dam-break (column a = 0.4 m wide, 2a high) against the surge-front data of "
        "Martin & Moyce (1952, Phil. Trans. R. Soc. A 244, Figure 3, n^2 = 2), and a column "
        "settled by dynamic relaxation (velocities zeroed every 0.01 s for 0.4 s, then "
        "0.2 s free, pressures averaged) against rho0 g depth "
        "(fluidbench/bench/validation.py). No parameter was tuned toward the data.",
        report.markdown_table(["device", "test", "N", "query", "dt (s)", "result"], body)])

