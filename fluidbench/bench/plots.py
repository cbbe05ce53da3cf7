"""Figures: one per experiment (median with the interquartile range as a band, one line per
device, variant and series value), and the per-stage breakdown of a whole frame."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # headless: figures are files, never windows

import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from fluidbench import outputs  # noqa: E402
from fluidbench.bench.results import PIPELINE  # noqa: E402
from fluidbench.bench.stats import summary  # noqa: E402

if TYPE_CHECKING:
    from fluidbench.bench.experiment import Experiment

FORMATS = ("png", "svg")


#: Unchanged data give byte-identical files: SVG ids from a fixed salt, no dates stamped in.
plt.rcParams["svg.hashsalt"] = "fluidbench"
_METADATA = {"svg": {"Date": None}, "png": {}}


def save(fig: plt.Figure, out: Path, name: str,
         formats: tuple[str, ...] = FORMATS) -> list[Path]:
    """``<out>/<name>.<format>`` for each format, each written whole (then the figure closed)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        path = out / f"{name}.{fmt}"
        image = io.BytesIO()
        fig.savefig(image, format=fmt, dpi=130, bbox_inches="tight", metadata=_METADATA[fmt])
        outputs.write_bytes(path, image.getvalue())
        paths.append(path)
    plt.close(fig)
    return paths


def plot_experiment(exp: Experiment, rows: pd.DataFrame, out: Path) -> list[Path]:
    """``<out>/<experiment>.png`` and ``.svg`` from the experiment's rows (every device)."""
    spec = exp.figure
    series = ["device", "variant", *spec.series]
    table = summary(rows, spec.y, [spec.x, *spec.series]).dropna(subset=[spec.x])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, line in table.groupby(series, dropna=False):
        line = line.sort_values(spec.x)
        label = " · ".join(str(k) if s in ("device", "variant") else f"{s}={_num(k)}"
                           for s, k in zip(series, key, strict=True))
        (drawn,) = ax.plot(line[spec.x], line["median"], marker="o", ms=3.5, label=label)
        ax.fill_between(line[spec.x], line["q1"], line["q3"], color=drawn.get_color(),
                        alpha=0.2, lw=0)
    if spec.logx:
        ax.set_xscale("log", base=2)
    if spec.logy:
        ax.set_yscale("log")
    ax.set_xlabel(spec.xlabel)
    ax.set_ylabel(spec.ylabel)
    ax.set_title(f"{exp.title}\n(report section {exp.section}; median, band = IQR)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if not table.empty:
        # past a few lines a legend inside the axes hides points: beside them instead
        lines = len(ax.get_lines())
        ax.legend(fontsize=7, **({} if lines <= 6 else
                                 {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0)}))
    return save(fig, out, exp.name)


def _num(value: object) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def frame_breakdown(rows: pd.DataFrame) -> pd.DataFrame:
    """Median ms of each pipeline stage of a whole frame, one row per device and frame point
    that has times (a point a device could not run, a row with a note alone, has no bar)."""
    rows = rows[rows["stage"].isin(PIPELINE) & rows["ms"].notna()]
    medians = rows.groupby(["device", "variant", "point", "stage"])["ms"].median().unstack()
    sizes = rows.groupby(["device", "variant", "point"])[["N", "S"]].first()
    table = medians.reindex(columns=[s for s in PIPELINE if s in medians.columns])
    return table.join(sizes).reset_index()


def plot_frame(rows: pd.DataFrame, out: Path, name: str = "frame") -> list[Path]:
    """The per-stage breakdown of one whole frame as a stacked bar per device (and frame)."""
    table = frame_breakdown(rows)
    stages = [s for s in PIPELINE if s in table.columns]
    labels = [f"{r.device}\n{r.variant}\nN={_num(r.N)}, S={_num(r.S)}"
              for r in table.itertuples()]
    ms = table[stages].fillna(0.0)
    # devices can differ a hundredfold: the shares on the right keep a fast device readable
    panels = {"time per frame (ms, median of each stage)": ms,
              "share of the frame (%)": 100.0 * ms.div(ms.sum(axis=1), axis=0)}
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 2.6 * len(table) + 3), 4.2))
    for ax, (ylabel, values) in zip(axes, panels.items(), strict=True):
        bottom = pd.Series(0.0, index=table.index)
        for stage in stages:
            ax.bar(labels, values[stage], bottom=bottom, label=stage, width=0.6)
            bottom += values[stage]
        ax.set_ylabel(ylabel)
        ax.tick_params(axis="x", labelsize=7)
    fig.suptitle("Where one whole frame goes", fontsize=10)
    fig.subplots_adjust(wspace=0.4)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return save(fig, out, name)
