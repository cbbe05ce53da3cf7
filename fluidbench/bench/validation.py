"""The ``validation`` experiment: the simulator against known answers.

Variants (each a whole run; its repetition's ``step`` time is the mean per step):

    column          the shipped column scaled to N, run REST_TIME s from its initial state with
                    nothing but its own physics (:func:`fluidbench.accuracy.rest_column`):
                    ``speed`` and ``max_speed`` (mean and largest |v| at the end), ``rise``
                    (highest above the initial surface, in spacings), ``slope_ratio`` and
                    ``hydro_error`` of the pressure averaged over the last HOLD s against
                    rho0 g depth, and the same per region (interior, walls, edges/corners)
    column-cfl      the same at the largest dt the CFL bound accepts with particles up to
                    REST_SPEED (lambda h / (c + REST_SPEED))
    pool            a column wider (0.6 m) than tall (0.4 m), otherwise the column's
    column-relaxed  the column settled by dynamic relaxation (velocities zeroed every 0.01 s
                    for 0.4 s) and held 0.2 s (:func:`fluidbench.accuracy.settle_column`):
                    the way a column was measured before it could rest by itself
    surge-front     the ``martin-moyce`` scene (their column of a = 2.25 in, at its own size)
                    scaled to N, run to T = 3; its front (the farthest particle plus half a
                    spacing) against Martin & Moyce (1952): ``front_error`` is the largest
                    |Z / Z_mm - 1| over their times T in 1..3 of the same column size
                    (``fronts`` has every time of both sizes), ``bound_ratio`` the largest
                    (z - a) / (2 sqrt(g H) t), which the shallow-water dam break bounds by 1
    surge-front-small  the same at half the size, their column of a = 1.125 in
    surge-front-no-slip-viscous, surge-front-small-no-slip-viscous
                    the same two with ``wall_condition = "no-slip-viscous"``: the walls'
                    friction water's viscosity alone, the artificial viscosity seeing the
                    free-slip image (the scene's no-slip walls give the artificial viscosity
                    the wall at rest too: up to alpha c h / 10, hundreds to thousands of
                    times water's viscosity at these resolutions)
    splishsplash-column, splishsplash-surge-front, splishsplash-surge-front-small
                    SPlisHSPlasH WCSPH (the ``peers`` extra) on the column and both
                    dam-breaks, from this simulator's initial state, measured the same way

The measured curve, Z against T or pressure head against depth, is kept in the ``curve``
column as "x y" pairs separated by ";", so the figure is drawn from the CSV alone.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from fluidbench import accuracy, kernels
from fluidbench.bench import workloads
from fluidbench.bench.markdown import markdown_table
from fluidbench.bench.peers.families import PeerWorkload
from fluidbench.scene import Scene

NAME = "validation"
REST_TIME, HOLD = 1.0, 0.2  # s: how long a column runs, and over how much its pressure is held
REST_SPEED = 0.05  # m/s: the fastest a particle of a resting column may move
T_MM = (1.0, 3.0)  # the Martin & Moyce times compared (T = t sqrt(2 g / a))
FRONT_SAMPLES = 60  # how many times a dam-break run reads its front, in either code
RELAX, RELAX_HOLD, DAMP_EVERY = 0.4, 0.2, 0.01  # s of simulated time for settle_column
#: the dam-break's walls with the fluid's own friction (the artificial viscosity free-slip)
VISCOUS_WALLS = {"sph.wall_condition": "no-slip-viscous"}
#: the pool: a column wider than tall, of the column's physics and resolution
POOL = {"domain.max": [0.6, 0.6, 0.2], "grid.cells": [15, 15, 5],
        "fluid": [{"min": [0.0, 0.0, 0.0], "max": [0.6, 0.4, 0.2], "spacing": 0.02,
                   "hydrostatic": True}]}

FAMILY = workloads.Family(
    NAME, "the simulator against known answers: resting columns and a dam-break front",
    {"N": workloads._N, "query": workloads._QUERY}, ("step",),
    lambda p: 4000 * workloads._sort_cost(p["N"]) / max(p["N"], 1), "surge-front")


def _scene(name: str, params: Mapping[str, Any], values: Mapping[str, Any] | None = None
           ) -> Scene:
    base = Scene.load(name).with_values(values) if values else Scene.load(name)
    scene = base.scaled(int(params["N"])).with_values({"grid.query": params["query"]})
    return scene.without_surface()


def _curve(x: np.ndarray, y: np.ndarray) -> str:
    return ";".join(f"{a:.5g} {b:.5g}" for a, b in zip(x, y, strict=True))


def parse_curve(text: object) -> tuple[np.ndarray, np.ndarray]:
    """The ``curve`` column back as (x, y) arrays."""
    if not isinstance(text, str) or not text:
        return np.empty(0), np.empty(0)
    pairs = np.array([[float(v) for v in pair.split()] for pair in text.split(";")])
    return pairs[:, 0], pairs[:, 1]


def parse_table(text: object) -> list[list[str]]:
    """The ``regions`` or ``fronts`` column back as rows of fields."""
    if not isinstance(text, str) or not text:
        return []
    return [part.split() for part in text.split(";")]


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


def front_errors(front: accuracy.SurgeFront) -> list[tuple[float, float, float]]:
    """(a_in, T, Z / Z_mm - 1) at every Martin & Moyce time in T_MM the run reached."""
    return accuracy.front_errors(front, T_MM)


def martin_moyce_scene(size: float = 1.0) -> Scene:
    """The ``martin-moyce`` scene with every length (and dt, as sqrt of a length would keep
    the Froude scaling but the CFL bound h / c shrinks with h) times ``size``."""
    base = Scene.load("martin-moyce")
    if size == 1.0:
        return base
    box = base.fluid[0]
    extent = base.domain.extent * size
    return base.with_values({
        "domain.max": (base.domain.lo + extent).tolist(),
        "sph.smoothing_length": base.sph.smoothing_length * size, "sph.dt": base.sph.dt * size,
        "fluid": [{"min": list(box.min), "max": [lo + (hi - lo) * size for lo, hi in
                                                  zip(box.min, box.max, strict=True)],
                   "spacing": box.spacing * size, "hydrostatic": box.hydrostatic}]})


class SurgeFrontWorkload(_WholeRun):
    def __init__(self, params: Mapping[str, Any], size: float = 1.0,
                 values: Mapping[str, Any] | None = None) -> None:
        scene = martin_moyce_scene(size).scaled(int(params["N"]))
        super().__init__(scene.with_values({**(values or {}), "grid.query": params["query"]}))
        box = self.scene.fluid[0]
        a = box.max[0] - box.min[0]
        self.a_in = a / 0.0254
        self.t_end = T_MM[1] / math.sqrt(2.0 * float(np.linalg.norm(self.scene.sph.gravity)) / a)
        self.front: accuracy.SurgeFront | None = None

    def run(self) -> dict[str, float]:
        start = time.perf_counter()
        self.front = accuracy.run_surge_front(self.scene, self.t_end, samples=FRONT_SAMPLES)
        return _per_step(start, round(self.t_end / self.scene.sph.dt))

    def info(self) -> dict[str, Any]:
        front = self.front
        assert front is not None, "info() follows a run()"
        errors = front_errors(front)
        own = [abs(e) for a, _, e in errors if math.isclose(a, self.a_in, rel_tol=1e-3)]
        return self._describe(int(self.scene.grid.cells[0]),
                              front_error=round(max(own), 4) if own else "",
                              bound_ratio=round(front.shallow_water_ratio, 4),
                              fronts=";".join(f"{a:g} {t:g} {e:.4f}" for a, t, e in errors),
                              curve=_curve(front.T, front.Z))


class RestingColumnWorkload(_WholeRun):
    """A column run from its initial state (no relaxation): how still, how hydrostatic."""

    def __init__(self, params: Mapping[str, Any], values: Mapping[str, Any] | None = None,
                 cfl_dt: bool = False) -> None:
        scene = _scene("column", params, values)
        if cfl_dt:
            sph = scene.sph
            scene = scene.with_values({"sph.dt": kernels.cfl_dt(
                sph.smoothing_length, sph.speed_of_sound, REST_SPEED, sph.cfl)})
        super().__init__(scene)
        self.column: accuracy.RestingColumn | None = None

    def run(self) -> dict[str, float]:
        start = time.perf_counter()
        self.column = accuracy.rest_column(self.scene, REST_TIME, HOLD)
        return _per_step(start, round(self.column.time / self.scene.sph.dt))

    def info(self) -> dict[str, Any]:
        column = self.column
        assert column is not None, "info() follows a run()"
        fit = column.hydrostatic
        return self._describe(
            int(self.scene.grid.cells[1]), slope_ratio=round(fit.slope_ratio, 4),
            hydro_error=round(fit.error, 4), speed=round(column.mean_speed, 5),
            max_speed=round(column.peak_speed, 5),
            rise=round(column.rise / self.scene.spacing, 4),
            regions=";".join(f"{name} {r.slope_ratio:.4f} {r.error:.4f}"
                             for name, r in column.regions.items()),
            curve=_curve(column.depth, column.pressure_head))


class RelaxedColumnWorkload(_WholeRun):
    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(_scene("column", params))
        self.column: accuracy.SettledColumn | None = None

    def run(self) -> dict[str, float]:
        dt = self.scene.sph.dt
        every = max(1, round(DAMP_EVERY / dt))
        start = time.perf_counter()
        self.column = accuracy.settle_column(
            self.scene, relax_steps=round(RELAX / dt), damp_every=every,
            hold_steps=round(RELAX_HOLD / dt), sample_every=every)
        return _per_step(start, self.column.relax_steps + self.column.hold_steps)

    def info(self) -> dict[str, Any]:
        column = self.column
        assert column is not None, "info() follows a run()"
        return self._describe(int(self.scene.grid.cells[1]),
                              slope_ratio=round(column.hydrostatic.slope_ratio, 4),
                              hydro_error=round(column.hydrostatic.error, 4),
                              speed=round(column.speed, 5),
                              curve=_curve(column.depth, column.pressure_head))


class SPlisHSPlasHWorkload(PeerWorkload):
    """SPlisHSPlasH WCSPH on the same validation scene, in its own subprocess (the ``peers``
    extra, :class:`fluidbench.bench.peers.splishsplash.SPlisHSPlasHRun`), measured by the same
    metrics.  Where it cannot run, the row has no time and says why in ``note``, as the
    peers experiment's rows do."""

    def __init__(self, scene: Scene, kind: str, duration: float) -> None:
        self.scene, self.kind = scene, kind
        # a front is read as often as this simulator's (every 0.01 s would miss the small
        # column's last Martin & Moyce time); a column every 0.01 s
        sample = duration / FRONT_SAMPLES if kind == "front" else 0.01
        params = {"scene": dict(scene.raw), "kind": kind, "time": duration, "sample": sample,
                  "hold": HOLD, "N": scene.n}
        super().__init__("splishsplash-wcsph", params, timeout=900.0,
                         entry="splishsplash-run")

    def setup(self) -> None:
        """Each run starts from SPlisHSPlasH's initial state (one run a process)."""

    def info(self) -> dict[str, Any]:
        info = {"N": self.scene.n, "scene": self.scene.name, "query": "",
                "dt": self.scene.sph.dt, "renderer": "SPlisHSPlasH WCSPH (not run)",
                **self.latest_info()}
        if self.kind == "front" and "fronts" in info:
            box = self.scene.fluid[0]
            a_in = (box.max[0] - box.min[0]) / 0.0254
            own = [abs(float(e)) for a, _, e in parse_table(info["fronts"])
                   if math.isclose(float(a), a_in, rel_tol=1e-3)]
            info["front_error"] = round(max(own), 4) if own else ""
        return self.row(info)


def column(values: Mapping[str, Any] | None = None, cfl_dt: bool = False) -> workloads.Factory:
    """A resting column (the column scene, with ``values`` changed)."""
    return lambda params: RestingColumnWorkload(params, values, cfl_dt=cfl_dt)


def surge_front(size: float = 1.0, values: Mapping[str, Any] | None = None
                ) -> workloads.Factory:
    """The Martin & Moyce dam-break, its column ``size`` times the shipped one's (the scene
    with ``values`` changed)."""
    return lambda params: SurgeFrontWorkload(params, size, values)


def splishsplash(kind: str, size: float = 1.0) -> workloads.Factory:
    """SPlisHSPlasH on the resting column (``column``) or the surge front (``front``) of the
    column ``size`` times the shipped one's."""
    if kind == "column":
        return lambda params: SPlisHSPlasHWorkload(_scene("column", params), "column",
                                                   REST_TIME)

    def front(params: Mapping[str, Any]) -> SPlisHSPlasHWorkload:
        run = SurgeFrontWorkload(params, size)
        return SPlisHSPlasHWorkload(run.scene, "front", run.t_end)

    return front


COLUMNS = ("column", "column-cfl", "pool", "column-relaxed", "splishsplash-column")
#: the dam-break variants: (name, column in inches) of this simulator's own
OWN_FRONTS = (("surge-front", 2.25), ("surge-front-small", 1.125),
              ("surge-front-no-slip-viscous", 2.25), ("surge-front-small-no-slip-viscous", 1.125))
#: SPlisHSPlasH's on the same two columns
PEER_FRONTS = (("splishsplash-surge-front", 2.25), ("splishsplash-surge-front-small", 1.125))
FRONTS = tuple(name for name, _ in OWN_FRONTS + PEER_FRONTS)


# --------------------------------------------------------------------------- report


def _runs(rows: pd.DataFrame) -> pd.DataFrame:
    """One line per device, variant and point (the last repetition's metrics)."""
    keep = [c for c in ("device", "variant", "N", "query", "dt", "front_error", "bound_ratio",
                        "slope_ratio", "hydro_error", "speed", "max_speed", "rise", "regions",
                        "fronts", "curve", "note") if c in rows.columns]
    return rows[keep].drop_duplicates(subset=["device", "variant", "N", "query"], keep="last")


def convergence(runs: pd.DataFrame, variant: str, metric: str) -> tuple[float, float] | None:
    """The slope p of log(error) against log(N) (error ~ N^p) over a variant's runs of one
    device and query, and the largest N's error; None with fewer than two sizes."""
    mine = runs[(runs["variant"] == variant)].dropna(subset=[metric])
    mine = mine[pd.to_numeric(mine[metric], errors="coerce") > 0]
    if mine["N"].nunique() < 2:
        return None
    n, error = mine["N"].astype(float).to_numpy(), mine[metric].astype(float).to_numpy()
    slope = float(np.polyfit(np.log(n), np.log(error), 1)[0])
    return slope, float(error[np.argmax(n)])


def plot(runs: pd.DataFrame, out: Any) -> list[Any]:
    from fluidbench.bench import plots  # matplotlib: loaded by what draws, not by a run

    fig, (front_ax, column_ax, conv_ax) = plots.plt.subplots(1, 3, figsize=(15, 4.2))
    mm = accuracy.martin_moyce()
    for a_in, marker in zip(sorted(set(mm["a_in"])), ("o", "s"), strict=False):
        mine = mm["a_in"] == a_in
        front_ax.scatter(mm["T"][mine], mm["Z"][mine], marker=marker, color="k", s=18,
                         zorder=3, label=f"Martin & Moyce 1952, a = {a_in:g} in")
    t_max = 0.0
    # the finest run of each variant (the convergence panel has every resolution)
    drawn = runs["curve"].map(lambda c: isinstance(c, str) and bool(c)) \
        if "curve" in runs.columns else False
    fronts = runs[runs["variant"].isin(FRONTS) & drawn].sort_values("N", kind="stable")
    for _, run in fronts.drop_duplicates(["device", "variant"], keep="last").iterrows():
        t, z = parse_curve(run["curve"])
        t_max = max(t_max, float(t.max()) if t.size else 0.0)
        front_ax.plot(t, z, label=f"{run['device']}, {run['variant']}, N = {int(run['N'])}")
    t = np.linspace(0.0, max(t_max, 1.0), 50)
    # z = a + 2 sqrt(g H) t with H = 2a: Z = 1 + 2 T
    front_ax.plot(t, 1.0 + 2.0 * t, "k--", lw=1, label="shallow-water bound 2 sqrt(gH)")
    front_ax.set_xlabel("T = t sqrt(2g / a)")
    front_ax.set_ylabel("Z = z / a")
    front_ax.set_title("dam-break surge front, each variant's finest run (no time shift)",
                       fontsize=9)
    front_ax.set_ylim(0.9, 5.0)
    front_ax.set_xlim(0.0, max(t_max, 1.0) * 1.05)
    depth_max = 0.0
    for _, run in runs[runs["variant"].isin(COLUMNS)].iterrows():
        depth, head = parse_curve(run["curve"])
        depth_max = max(depth_max, float(depth.max()) if depth.size else 0.0)
        column_ax.plot(depth, head, "o-", ms=3,
                       label=f"{run['device']}, {run['variant']}, N = {int(run['N'])}")
    line = np.linspace(0.0, max(depth_max, 0.1), 2)
    column_ax.plot(line, line, "k--", lw=1, label="rho0 g depth")
    column_ax.set_xlabel("depth below the free surface (m)")
    column_ax.set_ylabel("time-averaged pressure / (rho0 g) (m)")
    column_ax.set_title("resting columns", fontsize=9)
    for variant, metric, label in (
            ("column", "hydro_error", "column: mean |p - rho0 g d| / rho0 g H"),
            *((name, "front_error", f"{name} (a = {a:g} in): largest |Z / Z_mm - 1|")
              for name, a in OWN_FRONTS + PEER_FRONTS)):
        mine = runs[runs["variant"] == variant].dropna(subset=[metric]).sort_values("N")
        mine = mine[pd.to_numeric(mine[metric], errors="coerce") > 0]
        if mine.empty:
            continue
        fit = convergence(runs, variant, metric)
        slope = f" (slope {fit[0]:.2f})" if fit else ""
        conv_ax.plot(mine["N"].astype(float), mine[metric].astype(float), "o-",
                     label=label + slope)
    conv_ax.set_xscale("log")
    conv_ax.set_yscale("log")
    # room above the errors (at most about 0.3) for the legend
    conv_ax.set_ylim(2e-3, 20.0)
    conv_ax.set_xlabel("particles N")
    conv_ax.set_ylabel("error")
    conv_ax.set_title("convergence with resolution", fontsize=9)
    for ax in (front_ax, column_ax, conv_ax):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, loc="upper left" if ax is front_ax else
                  "upper right" if ax is conv_ax else "best")
    return plots.save(fig, out, f"{NAME}_physics")


def _front_words(run: pd.Series) -> str:
    ratio = float(run["bound_ratio"])
    errors = ", ".join(f"{float(e):+.1%} at T = {t} (a = {a} in)"
                       for a, t, e in parse_table(run.get("fronts")))
    return (f"Z / Z_mm - 1: {errors or 'no data reached'}; the front's largest speed over "
            f"the shallow-water bound is x{ratio:.2f} "
            + ("(within it)" if ratio <= 1.0 else "(**beyond it**: faster than physics allows)"))


def _column_words(run: pd.Series) -> str:
    slope, error = float(run["slope_ratio"]), float(run["hydro_error"])
    words = (f"pressure slope {slope:.3g} x rho0 g, mean abs(p - rho0 g depth) {error:.2%} of "
             f"rho0 g H")
    regions = parse_table(run.get("regions"))
    if regions:
        words += " (" + ", ".join(f"{name} {float(s):.3f} / {float(e):.2%}"
                                  for name, s, e in regions) + ")"
    words += f"; mean speed {float(run['speed']):.2g} m/s"
    if run["variant"] != "column-relaxed":
        words += (f", fastest {float(run['max_speed']):.2g} m/s, highest "
                  f"{float(run['rise']):+.2f} spacings from the initial surface")
    else:
        words += " while held (after dynamic relaxation)"
    return words


def section(ctx: Any) -> str | None:
    """The REPORT.md section "Physics against known answers"."""
    rows = ctx.of(NAME)
    if rows.empty:
        return None
    runs = _runs(rows)
    plot(runs, ctx.out / "figures")
    body = []
    for _, run in runs.sort_values(["variant", "device", "query", "N"]).iterrows():
        note = run.get("note")
        measured = pd.notna(run.get("bound_ratio")) or pd.notna(run.get("slope_ratio"))
        if not measured:
            words = f"not run: {note}" if isinstance(note, str) and note else "not run"
        else:
            words = _front_words(run) if run["variant"] in FRONTS else _column_words(run)
        query = run["query"] if isinstance(run["query"], str) and run["query"] else "-"
        body.append([run["device"], run["variant"], f"{int(run['N'])}", query,
                     f"{float(run['dt']):.3g}", words])
    rates = []
    for variant, metric, what in (
            ("column", "hydro_error", "the column's pressure error"),
            *((name, "front_error", f"the dam-break front's error ({name}, a = {a:g} in)")
              for name, a in OWN_FRONTS + PEER_FRONTS)):
        fit = convergence(runs, variant, metric)
        if fit is not None:
            trend = "falls" if fit[0] < 0 else "does **not** fall"
            rates.append(f"- {what} {trend} with resolution: error ~ N^{fit[0]:.2f} "
                         f"({fit[1]:.3g} at the largest N)")
    return "\n\n".join([
        "## Physics against known answers",
        f"![physics against known answers](figures/{NAME}_physics.png)",
        "Resting columns run 1 s from their initial state (the hydrostatic lattice) with "
        "nothing but their own physics, at the scene's dt and at the largest dt the CFL bound "
        "accepts (column-cfl), one of them wider than tall (pool); their pressure, averaged "
        "over the last 0.2 s, against rho0 g depth, per region (interior / walls / "
        "edges and corners: slope, mean error). column-relaxed is the earlier measurement, "
        "after dynamic relaxation (velocities zeroed every 0.01 s for 0.4 s), for comparison. "
        "The dam-break (column a wide, 2a high, the martin-moyce scene: their columns of "
        "a = 2.25 and 1.125 in at their own size, water's viscosity, no-slip walls) against "
        "the surge-front data of Martin & Moyce (1952, Phil. Trans. R. Soc. A 244, Figure 3, "
        "n^2 = 2), with no time shift; the largest error is against the same column size "
        "(fluidbench/bench/validation.py). No parameter was tuned toward the data. The "
        "-no-slip-viscous variants run the same two columns with wall_condition = "
        '"no-slip-viscous": the wall at rest in the physical viscosity alone, the artificial '
        "viscosity seeing the free-slip image, so the walls' friction is water's and not the "
        "artificial viscosity's (up to alpha c h / 10). The splishsplash rows are "
        "SPlisHSPlasH 2.19 WCSPH on the same scenes from the same state (this simulator's "
        "lattice and particle mass, the scene's kernels; its Akinci boundary particles where "
        "a flat wall of them completes the outermost layer to rest density, its walls "
        "without friction), its standard viscosity mu / rho0 + "
        "alpha c h / 10, since it has no artificial viscosity (the CSV row's config names "
        "the value).",
        "\n".join(rates) if rates else "(fewer than two resolutions: no convergence rate)",
        markdown_table(["device", "test", "N", "query", "dt (s)", "result"], body)])
