"""The peers experiment's figure, table and REPORT.md section ("Against the tools you know").

Everything is computed from the rows of ``peers_grid``, ``peers_step`` and ``peers_mesh``, by
these rules:

- fluidbench's time at a size is that of its best variant there (the fastest median among its
  own tools, each of which is a variant a user can pick), and the report's method is shown too;
- ratio = peer median / fluidbench median: above 1 fluidbench is faster;
- fluidbench is *ahead* of a peer at a size when the ratio is at least :data:`AHEAD`, *behind*
  when it is at most 1 / AHEAD, *level* in between (medians of a few repetitions on a shared
  machine are not worth a smaller difference);
- a mesh row counts only when its triangle count and area agree with the reference mesh at the
  same S (:func:`fluidbench.bench.peers.work.same_mesh`): the first of :data:`MESH_REFERENCES`
  that was measured;
- a tool that did not run appears with the note its row carries;
- a mesh row times the extraction of the mesh into memory where the tool has one form for it
  (the peers, fluidbench's ``compact``: GPU buffers, finished); fluidbench's ``classic`` and
  ``geometry`` are timed drawing into a 640x480 frame, the report's stage (:data:`MESH_TIMING`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from fluidbench import outputs  # noqa: E402
from fluidbench.bench.peers import TOOLS  # noqa: E402
from fluidbench.bench.peers.families import SIZE, family_name  # noqa: E402
from fluidbench.bench.peers.work import WORKS, same_mesh  # noqa: E402
from fluidbench.bench.plots import save  # noqa: E402

EXPERIMENTS = {work: family_name(work) for work in WORKS}
TITLES = {"grid": "neighbour grid build", "step": "one SPH step (dam-break)",
          "mesh": "marching cubes"}
REPORT_METHOD = {"grid": "fluidbench-bitonic", "step": "fluidbench-report",
                 "mesh": "fluidbench-classic"}
MESH_REFERENCES = ("fluidbench-classic", "skimage-lorensen", "vtk-flyingedges", "pymcubes")
AHEAD = 1.1
MESH_TIMING = ("Mesh rows time the extraction into memory: the peers' meshes in host memory, "
               "fluidbench-compact's vertices and indices in GPU buffers (the context "
               "finished; its time drawn into a 640x480 frame is `drawn_ms` in the config "
               "column of data/peers_mesh.csv). fluidbench-classic and fluidbench-geometry are "
               "timed drawing into a 640x480 frame, the report's stage: their triangles exist "
               "only on the way to the rasteriser.")


def peer_rows(rows: pd.DataFrame) -> pd.DataFrame:
    return rows[rows["experiment"].astype(str).isin(EXPERIMENTS.values())]


def points(rows: pd.DataFrame) -> pd.DataFrame:
    """One line per device, work, tool and size: the median and IQR of its repetitions and
    what it computed (N, h, neighbours, triangles, area), with the mesh check."""
    rows = peer_rows(rows)
    if rows.empty:
        return pd.DataFrame()
    work_of = {v: k for k, v in EXPERIMENTS.items()}
    rows = rows.assign(work=rows["experiment"].map(work_of))
    rows = rows.assign(size=np.where(rows["work"] == "mesh", rows["S"], rows["N"]))
    keys = ["device", "work", "variant", "point"]
    stats = rows.groupby(keys, dropna=False)["ms"].agg(
        median="median", q1=lambda s: s.quantile(0.25), q3=lambda s: s.quantile(0.75),
        n="count").reset_index()
    first = rows.groupby(keys, dropna=False)[
        ["size", "N", "S", "h", "neighbours", "triangles", "area", "threads", "renderer",
         "config", "note"]].first().reset_index()
    table = stats.merge(first, on=keys)
    table["ours"] = table["variant"].map(lambda v: TOOLS[v].ours if v in TOOLS else False)
    table["mesh_ok"] = _mesh_checks(table)
    return table.sort_values(["device", "work", "size", "variant"]).reset_index(drop=True)


def _mesh_checks(table: pd.DataFrame) -> pd.Series:
    ok = pd.Series(True, index=table.index, dtype=object)
    meshes = table[(table["work"] == "mesh") & table["triangles"].notna()]
    for _, group in meshes.groupby(["device", "size"]):
        present = group.set_index("variant")
        ref = next((r for r in MESH_REFERENCES if r in present.index), None)
        if ref is None:
            continue
        reference = {"triangles": present.loc[ref, "triangles"], "area": present.loc[ref, "area"]}
        for index, row in group.iterrows():
            ok[index] = same_mesh({"triangles": row["triangles"], "area": row["area"]},
                                  reference)
    return ok


def ratios(table: pd.DataFrame) -> pd.DataFrame:
    """Per device, work, size and peer: its median over fluidbench's best and over the
    report's method (ratio > 1: fluidbench faster)."""
    out = []
    valid = table[table["median"].notna() & (table["mesh_ok"] == True)]  # noqa: E712
    for (device, work, size), group in valid.groupby(["device", "work", "size"]):
        ours = group[group["ours"]]
        if ours.empty:
            continue
        best = ours.loc[ours["median"].idxmin()]
        report = ours[ours["variant"] == REPORT_METHOD[work]]
        report_ms = float(report["median"].iloc[0]) if not report.empty else np.nan
        for _, peer in group[~group["ours"]].iterrows():
            out.append({"device": device, "work": work, "size": size, "peer": peer["variant"],
                        "peer_ms": peer["median"], "best": best["variant"],
                        "best_ms": best["median"], "report_ms": report_ms,
                        "vs_best": peer["median"] / best["median"],
                        "vs_report": peer["median"] / report_ms})
    # a run of fluidbench's own variants alone (a GPU machine without the peers) has none
    return pd.DataFrame(out, columns=["device", "work", "size", "peer", "peer_ms", "best",
                                      "best_ms", "report_ms", "vs_best", "vs_report"])


def standing(ratio: float) -> str:
    if ratio >= AHEAD:
        return "ahead"
    if ratio <= 1.0 / AHEAD:
        return "behind"
    return "level"


# --------------------------------------------------------------------------- outputs


def _size(value: float) -> str:
    value = int(value)
    if value >= 1 << 20 and value % (1 << 20) == 0:
        return f"{value >> 20}M"
    if value >= 10000:
        return f"{value / 1000:.0f}K"
    return str(value)


def _ms(value: float) -> str:
    return "" if pd.isna(value) else f"{value:.3g}"


def plot(table: pd.DataFrame, path: Path) -> Path:
    """Time against size, one line per tool (and device), log scales, one panel per work."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    devices = sorted(table["device"].astype(str).unique())
    styles = dict(zip(devices, ["-", "--", ":", "-."] * 4, strict=False))
    for ax, work in zip(axes, WORKS, strict=True):
        part = table[(table["work"] == work) & table["median"].notna()]
        for (device, variant), line in part.groupby(["device", "variant"]):
            line = line.sort_values("size")
            label = variant if len(devices) == 1 else f"{variant} · {device}"
            ax.plot(line["size"], line["median"], styles[str(device)],
                    marker="o" if TOOLS.get(variant) and TOOLS[variant].ours else "s",
                    lw=2.2 if TOOLS.get(variant) and TOOLS[variant].ours else 1.2, ms=4,
                    label=label)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("particles N" if SIZE[work] == "N" else "samples per axis S")
        ax.set_ylabel("median time (ms)")
        ax.set_title(TITLES[work], fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        if not part.empty:
            ax.legend(fontsize=7)
    fig.suptitle("Against the tools you know (fluidbench: circles, peers: squares)",
                 fontsize=11)
    return save(fig, path.parent, path.stem, (path.suffix.lstrip("."),))[0]


def write_table(table: pd.DataFrame, path: Path) -> Path:
    ratio = ratios(table)
    lookup = {(r.device, r.work, r.size, r.peer): r for r in ratio.itertuples()}
    lines = ["# Against the tools you know (`peers`)", "",
             "Median of the repetitions (ms), IQR, and what each tool computed. Ratios are the "
             "peer's time over fluidbench's best variant at the same size and over the "
             "report's method (above 1: fluidbench is faster). A mesh row is compared only "
             "when its triangles and area match the reference mesh. Tools that did not run "
             f"carry the reason. {MESH_TIMING}", ""]
    for work in WORKS:
        part = table[table["work"] == work]
        if part.empty:
            continue
        lines += [f"## {TITLES[work]}", "",
                  "| device | size | tool | median ms | IQR ms | N | h | neighbours | "
                  "triangles | area | threads | vs best | vs report | renderer / note |",
                  "|" + "---|" * 14]
        for r in part.itertuples():
            hit = lookup.get((r.device, r.work, r.size, r.variant))
            what = r.note if isinstance(r.note, str) and r.note else r.renderer
            if r.work == "mesh" and r.mesh_ok is not True and not pd.isna(r.median):
                what = f"{what}; mesh differs from the reference, not compared"
            cells = [r.device, _size(r.size), f"**{r.variant}**" if r.ours else r.variant,
                     _ms(r.median), _ms(r.q3 - r.q1), _num(r.N), _num(r.h, 4),
                     _num(r.neighbours, 4), _num(r.triangles), _num(r.area, 6),
                     _num(r.threads), f"x{hit.vs_best:.3g}" if hit else "",
                     f"x{hit.vs_report:.3g}" if hit and not pd.isna(hit.vs_report) else "",
                     str(what)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    outputs.write_text(path, "\n".join(lines))
    return path


def _num(value: object, digits: int = 0) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return ""
    if isinstance(value, str):
        return value
    if digits:
        return f"{float(value):.{digits}g}"
    return str(int(value)) if float(value).is_integer() else f"{float(value):.4g}"


def summary_lines(table: pd.DataFrame) -> list[str]:
    """Per device and work: each peer, the sizes where fluidbench's best is ahead, level or
    behind it, with the ratios; then the tools that did not run."""
    ratio = ratios(table)
    lines = []
    for device in sorted(table["device"].astype(str).unique()):
        lines += [f"### {device}", ""]
        for work in WORKS:
            mine = ratio[(ratio["device"] == device) & (ratio["work"] == work)]
            if mine.empty:
                continue
            size = SIZE[work]
            lines.append(f"- **{TITLES[work]}**:")
            for peer, part in mine.groupby("peer", sort=False):
                part = part.sort_values("size")
                groups: dict[str, list[str]] = {"ahead": [], "level": [], "behind": []}
                for r in part.itertuples():
                    groups[standing(r.vs_best)].append(
                        f"{size} = {_size(r.size)}: {_ms(r.best_ms)} ms ({r.best}) against "
                        f"{_ms(r.peer_ms)} ms, x{r.vs_best:.2g}")
                said = [f"{word} at {'; '.join(items)}" for word, items in groups.items()
                        if items]
                lines.append(f"  - against {peer}: fluidbench is " + "; ".join(said) + ".")
        missing = table[(table["device"] == device) & table["median"].isna()]
        for variant, part in missing.groupby("variant"):
            note = next((n for n in part["note"] if isinstance(n, str) and n), "no timing")
            lines.append(f"- not run: {variant} ({note})")
        lines.append("")
    return lines


def section(rows: pd.DataFrame, out: Path) -> str | None:
    """REPORT.md's "Against the tools you know", writing ``figures/peers.png`` and
    ``tables/peers.md`` beside it."""
    table = points(rows)
    if table.empty:
        return None
    plot(table, Path(out) / "figures" / "peers.png")
    write_table(table, Path(out) / "tables" / "peers.md")
    return "\n".join([
        "## Against the tools you know", "",
        "The same work in fluidbench and in the tools a reader would pick instead, on the "
        "same machine in the same run (`fluidbench run peers`; every tool in its own "
        "subprocess). Each row records what was computed (N, h, neighbours per particle, "
        "triangles and area), so the comparison can be checked. fluidbench's number at a "
        f"size is its best variant there; *ahead* means a peer needs at least x{AHEAD:g} "
        f"fluidbench's time, *behind* at most 1/{AHEAD:g} of it. {MESH_TIMING}", "",
        "![peers](figures/peers.png)", "",
        "Table with every tool and the ratios: [tables/peers.md](tables/peers.md).", "",
        *summary_lines(table)])
