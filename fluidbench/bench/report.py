"""Tables and ``REPORT.md``, regenerated from the results CSVs (any number of devices).

REPORT.md is a list of sections (:data:`SECTIONS`, in the order they appear), each a function of
the loaded results that returns Markdown, or ``None`` when it has nothing to say.  The sections
of the experiments that bring their own analysis (speed against accuracy, the physics, the
performance targets, the peers) are those modules' own ``section`` functions; this module is
the only one that imports them.
"""

from __future__ import annotations

import shlex
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from fluidbench import outputs
from fluidbench.bench import experiment as experiments
from fluidbench.bench import plots, results, speed_accuracy, targets, validation, verdicts
from fluidbench.bench.experiment import Experiment
from fluidbench.bench.markdown import markdown_table
from fluidbench.bench.markdown import ms as _ms
from fluidbench.bench.peers import report as peers_report
from fluidbench.bench.stats import summary
from fluidbench.bench.verdicts import Verdict
from fluidbench.web.record import TUNE

#: The report's own methods, per workload family; the first is the reference every other
#: variant is compared with.
REPORT_VARIANTS = {"sort": ("bitonic",), "index": ("binary-search",), "update": ("vertex",),
                   "field": ("full",), "mesh": ("classic", "geometry"), "frame": ("report",),
                   "coherent_sort": ("bitonic",), "field_reuse": ("full",)}

#: Experiments whose rows the report reads though no experiments/*.toml defines them (the
#: peers experiment's three works, defined in experiments/peers/, and a browser's tuning).
OTHER_EXPERIMENTS = (*peers_report.EXPERIMENTS.values(), TUNE)

STATUS_MARK = {verdicts.HOLDS: "holds", verdicts.PARTLY: "partly holds",
               verdicts.FAILS: "does not hold", verdicts.UNMEASURED: "not measured"}


@dataclass
class Context:
    """Everything a section may use: all rows, the experiments, their verdicts, where to write."""

    rows: pd.DataFrame
    experiments: dict[str, Experiment]
    out: Path
    verdicts: dict[str, list[Verdict]] = field(default_factory=dict)

    def of(self, name: str) -> pd.DataFrame:
        return self.rows[self.rows["experiment"] == name]


Section = Callable[[Context], "str | None"]


def default_csvs(out: Path) -> list[Path]:
    return sorted((Path(out) / "data").glob("*.csv"))


# --------------------------------------------------------------------------- tables


def _profile_notes(exp: Experiment, rows: pd.DataFrame) -> str:
    notes = []
    for profile in sorted(rows["profile"].dropna().astype(str).unique()):
        settings = exp.profiles.get(profile)
        text = f"`{profile}`"
        if settings is not None:
            text += f" ({settings.warmup} warm-up, {settings.repeats} repetitions"
            text += f"; {settings.note})" if settings.note else ")"
        notes.append(text)
    return ", ".join(notes)


def experiment_table(exp: Experiment, rows: pd.DataFrame) -> pd.DataFrame:
    """One line per device, variant and sweep point: median of each stage and of the figure's
    y with its IQR, and what the point measured besides time."""
    spec = exp.figure
    keep = list(dict.fromkeys([spec.x, *spec.series, "N", "C", "S"]))
    table = summary(rows, spec.y, keep)
    if table.empty:
        return table
    for stage in exp.stages:
        if stage != spec.y:
            part = summary(rows, stage, [])[["device", "variant", "point", "median"]]
            table = table.merge(part.rename(columns={"median": f"{stage} ms"}),
                                on=["device", "variant", "point"], how="left")
    measured = ["coverage", "passes", "triangles", "memory"]
    extras = rows.groupby(["device", "variant", "point"])[measured] \
        .first().dropna(axis=1, how="all").reset_index()
    table = table.merge(extras, on=["device", "variant", "point"], how="left")
    return table.sort_values(["device", "variant", *spec.series, spec.x]).reset_index(drop=True)


def write_table(exp: Experiment, rows: pd.DataFrame, out: Path) -> Path:
    table = experiment_table(exp, rows)
    spec = exp.figure
    sizes = [c for c in dict.fromkeys([spec.x, *spec.series, "N", "C", "S"])
             if c in table and table[c].notna().any()]
    stage_cols = [c for c in table.columns if c.endswith(" ms")]
    extra = [c for c in ("coverage", "passes", "triangles", "memory") if c in table]
    header = ["device", "variant", *sizes, f"{spec.y} median ms", "IQR ms", "n", *stage_cols,
              *extra]
    body = [[r["device"], r["variant"], *(r[c] for c in sizes), _ms(r["median"]),
             _ms(r["q3"] - r["q1"]), r["n"], *(_ms(r[c]) for c in stage_cols),
             *(r[c] for c in extra)] for _, r in table.iterrows()]
    text = [f"# {exp.title} (`{exp.name}`)", "",
            f"Report section {exp.section}. Claim: {exp.claim}", "",
            f"Workload `{exp.workload}`: {exp.family.help}; stages timed: "
            f"{', '.join(exp.stages)}.", "",
            f"Profile: {_profile_notes(exp, rows)}. Sizes are capped by each profile: `default` "
            "must finish every experiment within 20 minutes on a 2-core CPU with llvmpipe; "
            "`full` is for GPUs. N is the particle count measured (a scaled scene only "
            "approximates the target N).", "", markdown_table(header, body), ""]
    path = Path(out) / "tables" / f"{exp.name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    outputs.write_text(path, "\n".join(text))
    return path


# --------------------------------------------------------------------------- sections


def devices_section(ctx: Context) -> str:
    rows = ctx.rows[ctx.rows["experiment"].isin(list(ctx.experiments))]
    body = []
    for device, part in rows.groupby(rows["device"].astype(str)):
        body.append([device, *(", ".join(sorted(part[c].dropna().astype(str).unique()))
                               for c in ("renderer", "clock", "commit", "profile")),
                     str(len(part))])
    return "## Devices\n\n" + markdown_table(
        ["device", "renderer", "clock", "commit", "profile", "rows"], body)


def unmeasured_section(ctx: Context) -> str | None:
    """The points a device has rows for but no time, with the reason its rows give (a
    variant WebGL2 cannot run, a point past the browser's cap, a point that failed): every
    point of a sweep is accounted for on every device that was asked to run it."""
    rows = ctx.rows[ctx.rows["experiment"].isin(list(ctx.experiments))]
    timed = rows[rows["ms"].notna()].groupby(["device", "experiment", "variant", "point"]) \
        .size()
    untimed = rows[rows["ms"].isna()]
    if untimed.empty:
        return None
    body = []
    keys = ["device", "experiment", "variant"]
    for (device, name, variant), part in untimed.groupby(keys, sort=True):
        points = part.drop_duplicates("point")
        points = points[[(device, name, variant, p) not in timed.index for p in points["point"]]]
        for note, same in points.groupby(points["note"].fillna("").astype(str)):
            body.append([device, name, variant, str(len(same)), note or "(no note)"])
    if not body:
        return None
    return "\n".join([
        "## Points without a time", "",
        "Sweep points a device was asked for and has no time for, and why, from their rows' "
        "`note` (each stays in the CSV as a row without `ms`).", "",
        markdown_table(["device", "experiment", "variant", "points", "why"], body)])


def device_comparison(rows: pd.DataFrame) -> pd.DataFrame:
    """Every (experiment, variant, stage, sweep point) measured on two or more devices: the
    median ms on each device (one column each), wide, with the sizes kept."""
    rows = rows[rows["ms"].notna()]
    parts = []
    for (name, stage), part in rows.groupby(["experiment", "stage"]):
        table = summary(part, str(stage), ["N", "C", "S"])
        parts.append(table.assign(experiment=name, stage=stage))
    if not parts:
        return pd.DataFrame()
    table = pd.concat(parts, ignore_index=True)
    keys = ["experiment", "variant", "stage", "point"]
    wide = table.pivot_table(index=keys, columns="device", values="median", aggfunc="first")
    wide = wide[wide.notna().sum(axis=1) >= 2]
    if wide.empty:
        return pd.DataFrame()
    sizes = table.groupby(keys)[["N", "C", "S"]].first()
    return wide.join(sizes).reset_index()


def _reference_device(rows: pd.DataFrame, devices: Sequence[str]) -> str:
    """The device the others are compared with: the one with the most rows (the native
    reference run, where the browser's rows come from a cap of the same sweeps)."""
    counts = rows["device"].astype(str).value_counts()
    return max(devices, key=lambda d: (int(counts.get(d, 0)), d))


def devices_compared_section(ctx: Context) -> str | None:
    """Each stage measured on more than one device: time on each, and the ratio to the
    reference device, per experiment, variant and stage (every point in tables/devices.md)."""
    rows = ctx.rows[ctx.rows["experiment"].isin([*ctx.experiments, *OTHER_EXPERIMENTS])]
    wide = device_comparison(rows)
    if wide.empty:
        return None
    devices = [c for c in wide.columns if c not in
               ("experiment", "variant", "stage", "point", "N", "C", "S")]
    ref = _reference_device(rows, devices)
    others = [d for d in devices if d != ref]
    sizes = [c for c in ("N", "C", "S") if wide[c].notna().any()]
    full = [[r["experiment"], r["variant"], r["stage"], *(r[c] for c in sizes),
             *(_ms(r[d]) for d in [ref, *others]),
             *(f"x{r[d] / r[ref]:.3g}" if pd.notna(r[d]) and pd.notna(r[ref]) else ""
               for d in others)] for _, r in wide.iterrows()]
    header = ["experiment", "variant", "stage", *sizes, *(f"{d} ms" for d in [ref, *others]),
              *(f"{d} / {ref}" for d in others)]
    path = ctx.out / "tables" / "devices.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    outputs.write_text(path, "\n".join([
        "# The same stages on several devices", "",
        f"Median ms of every stage and sweep point measured on two or more devices, and each "
        f"device's time over {ref}'s (the reference: the device with the most rows).", "",
        markdown_table(header, full), ""]))
    body = []
    for (name, variant, stage), part in wide.groupby(["experiment", "variant", "stage"]):
        cells = []
        for d in others:
            ratio = (part[d] / part[ref]).dropna()
            cells.append("" if ratio.empty else
                         f"x{ratio.median():.3g} (x{ratio.min():.3g} .. x{ratio.max():.3g}, "
                         f"{len(ratio)} points)")
        body.append([name, variant, stage, *cells])
    return "\n".join([
        "## The same stages on several devices", "",
        f"Each stage measured on more than one device, as that device's time over {ref}'s: the "
        "median ratio over the sweep points both measured, and its range (below 1: faster than "
        f"{ref}). Every point, with its times: [tables/devices.md](tables/devices.md).", "",
        markdown_table(["experiment", "variant", "stage", *(f"{d} / {ref}" for d in others)],
                       body)])


def summary_section(ctx: Context) -> str:
    body = [[f"[{exp.title}](#{exp.name})", exp.section, v.device, f"**{v.verdict}**"]
            for name, exp in ctx.experiments.items() for v in ctx.verdicts.get(name, [])]
    rules = (f"A verdict combines the figure's checks, each decided from the medians by a rule "
             f"in `fluidbench/bench/verdicts.py`: a trend (grows, falls) holds when the rank "
             f"correlation of time with the swept size is at least {verdicts.TREND_RHO} and "
             f"the time changes at least x{verdicts.TREND_RATIO} end to end, and partly holds "
             f"when it has the right sign; a comparison holds at every point, partly at half "
             f"of them. Every measured check holds: reproduced; none holds even partly: not "
             f"reproduced; otherwise partly. Checks that need data not measured (a second "
             f"device, the frame experiment) are listed and left out of the verdict.")
    return "## Verdicts\n\n" + rules + "\n\n" + markdown_table(
        ["figure", "section", "device", "verdict"], body)


def figure_section(ctx: Context, exp: Experiment) -> str:
    rows = ctx.of(exp.name)
    lines = [f'<a id="{exp.name}"></a>', f"## {exp.section} {exp.title} (`{exp.name}`)", "",
             f"> {exp.claim}", "",
             f"![{exp.name}](figures/{exp.name}.png)", "",
             f"Measured: {exp.family.help} (workload `{exp.workload}`). "
             f"Table: [tables/{exp.name}.md](tables/{exp.name}.md). "
             f"Profile: {_profile_notes(exp, rows)}.", ""]
    for verdict in ctx.verdicts.get(exp.name, []):
        lines.append(f"**{verdict.device}: {verdict.verdict}.**")
        lines.append("")
        for check in verdict.checks:
            lines.append(f"- {check.what}: {STATUS_MARK[check.status]}. {check.detail}")
        lines.append("")
    return "\n".join(lines)


def figures_section(ctx: Context) -> str | None:
    parts = [figure_section(ctx, exp) for name, exp in ctx.experiments.items()
             if name != "frame" and not ctx.of(name).empty]
    return "\n".join(parts) if parts else None


def frame_section(ctx: Context) -> str | None:
    rows = ctx.of("frame")
    if rows.empty:
        return None
    table = plots.frame_breakdown(rows)
    stages = [s for s in plots.PIPELINE if s in table.columns]
    frame = summary(rows, "frame", [])[["device", "variant", "point", "median"]]
    table = table.merge(frame.rename(columns={"median": "frame"}),
                        on=["device", "variant", "point"], how="left")
    body = [[r["device"], r["variant"], r["N"], r["S"], *(_ms(r[s]) for s in stages),
             _ms(r[stages].sum()), _ms(r["frame"])] for _, r in table.iterrows()]
    # the timed rows of best alone (the browser's rows carry its cap in config, and where it
    # cannot run best, a note and no time)
    ran = rows[rows["config"].notna() & rows["ms"].notna()
               & rows["variant"].astype(str).str.startswith("best")]
    configs = ran.groupby(ran["device"].astype(str))["config"] \
        .agg(lambda c: ", ".join(sorted(set(c.astype(str)))))
    chosen = ["", "What `best` ran on each device (`fluidbench tune` measures it there; "
              "`default` where no tuning existed):", "",
              markdown_table(["device", "best"], [[d, c] for d, c in configs.items()])] \
        if not configs.empty else []
    return "\n".join([
        "## One whole frame, stage by stage", "",
        "Median time of each stage of one frame (step, field, mesh, render) of the `frame` "
        "experiment; `frame` is the wall clock around the whole frame. `report-f16` and "
        "`report-mediump` are the report's pipeline at half precision (`[gpu] storage = "
        "\"f16\"`, `precision = \"mediump\"`; what each costs in accuracy: the speed and "
        "accuracy section).", "",
        "![frame](figures/frame.png)", "",
        markdown_table(["device", "variant", "N", "S", *(f"{s} ms" for s in stages),
                        "sum ms", "frame ms"], body), *chosen,
        *browser_tuning(ctx.of(TUNE), rows)])


#: What the page's best rows say in config before the combination they ran.
TUNED_HERE = "tuned in this browser: "


def browser_tuning(rows: pd.DataFrame, frame: pd.DataFrame) -> list[str]:
    """A browser's own tuning: each combination's median frame per device, profile and
    point, the one that device's ``best`` rows ran (the fastest when it chose) marked."""
    table = summary(rows, "frame", ["N", "S", "profile", "config"])
    if table.empty:
        return []
    ran = frame[(frame["variant"] == "best") & frame["config"].notna()]
    chosen = {(str(r.device), str(r.profile), str(r.config).split(TUNED_HERE)[-1])
              for r in ran.itertuples() if TUNED_HERE in str(r.config)}
    table = table.assign(at=table["point"].str.replace(r"^variant=\S+ ", "", regex=True))
    body = []
    for _, mine in table.groupby([table["device"].astype(str), "profile", "at"]):
        fastest = mine["median"].min()
        for _, r in mine.sort_values("median").iterrows():
            combination = str(r["config"]).split("; ")[-1]
            marks = ["fastest"] if r["median"] == fastest else []
            if (str(r["device"]), str(r["profile"]), combination) in chosen:
                marks.append("best ran it")
            body.append([r["device"], r["profile"], r["variant"], r["N"], r["S"],
                         _ms(r["median"]), ", ".join(marks)])
    return ["", "### A browser's own tuning", "",
            "The page times whole frames of the frame experiment's first point under every "
            "combination of what WebGL2 runs (both sorts, the bitonic and the incremental, one "
            "implementation of every other stage, both cell-key orders and both field bounds: "
            "the same results to float32 rounding), and its "
            "`best` rows run the fastest of that run (experiment `tune`; the newest run of "
            "each).", "",
            markdown_table(["device", "profile", "sort+keys+bounds", "N", "S", "frame ms", ""],
                           body)]


def could_have_had(ctx: Context) -> str | None:
    """Speed-up of every variant over the report's method of the same stage, per device, at
    each sweep point both measured."""
    body = []
    for name, exp in ctx.experiments.items():
        own = REPORT_VARIANTS.get(exp.workload, ())
        rows = ctx.of(name)
        others = sorted(set(rows["variant"].astype(str)) - set(own))
        if not own or not others:
            continue
        table = summary(rows, exp.figure.y, [exp.figure.x, *exp.figure.series])
        point_params = table["point"].str.replace(r"^variant=\S+ ", "", regex=True)
        table = table.assign(params=point_params)
        base = own[0]
        ref = table[table["variant"] == base].set_index(["device", "params"])["median"]
        for variant in others:
            mine = table[table["variant"] == variant].set_index(["device", "params"])["median"]
            common = mine.index.intersection(ref.index)
            for device in sorted({d for d, _ in common}):
                keys = [k for k in common if k[0] == device]
                speedup = ref.loc[keys] / mine.loc[keys]
                body.append([name, variant, base, device, len(keys),
                             f"x{speedup.min():.3g}", f"x{speedup.median():.3g}",
                             f"x{speedup.max():.3g}"])
    if not body:
        return None
    return "## What the report could have had\n\n" + markdown_table(
        ["experiment", "variant", "against", "device", "points", "min speed-up",
         "median speed-up", "max speed-up"], body)


def against_tools(ctx: Context) -> str | None:
    """Against the tools you know: the ``peers`` experiment (figure, table and the text)."""
    return peers_report.section(ctx.rows, ctx.out)


#: REPORT.md's sections in order.
SECTIONS: tuple[Section, ...] = (
    devices_section, devices_compared_section, unmeasured_section, summary_section,
    figures_section,
    frame_section, could_have_had, targets.section, speed_accuracy.section,
    validation.section, against_tools,
)


# --------------------------------------------------------------------------- build


def load(paths: Sequence[Path], pool: bool = False) -> tuple[pd.DataFrame, dict[str, Experiment]]:
    """The rows of the CSVs, the newest run of every point unless ``pool`` (every run's
    repetitions together), and the known experiments among them."""
    rows = results.read(paths)
    if not pool:
        rows = results.newest_runs(rows)
    known = {exp.name: exp for exp in experiments.load_all()}
    found = set(rows["experiment"].astype(str))
    unknown = sorted(found - set(known) - set(OTHER_EXPERIMENTS))
    if unknown:
        warnings.warn(f"rows of unknown experiments left out: {', '.join(unknown)}",
                      stacklevel=2)
    present = [n for n in known if n in found]
    return rows, {n: known[n] for n in present}


def plot(paths: Sequence[Path], out: Path, pool: bool = False) -> list[Path]:
    """Figures and tables of every experiment found in the CSVs."""
    rows, exps = load(paths, pool)
    written = []
    for name, exp in exps.items():
        mine = rows[rows["experiment"] == name]
        if name == "frame":
            written += plots.plot_frame(mine, Path(out) / "figures")
        else:
            written += plots.plot_experiment(exp, mine, Path(out) / "figures")
        written.append(write_table(exp, mine, out))
    return written


def command(paths: Sequence[Path], out: Path, pool: bool = False) -> str:
    """The command that writes this report again (run where this one was): the CSVs are
    named unless they are the default, ``OUT/data/*.csv``."""
    words = ["fluidbench", "report"]
    given = {Path(p).resolve() for p in paths}
    if given != {p.resolve() for p in default_csvs(Path(out))}:
        words += [str(p) for p in paths]
    if Path(out) != Path("reports"):
        words += ["--out", str(out)]
    if pool:
        words.append("--pool-runs")
    return shlex.join(words)


def build(paths: Sequence[Path], out: Path, pool: bool = False) -> Path:
    """Figures, tables and ``<out>/REPORT.md`` from the given CSVs."""
    Path(out).mkdir(parents=True, exist_ok=True)
    # REPORT.md checked before any figure is drawn: a folder in its place, or a file that
    # cannot be replaced, would otherwise leave new figures beside the old report
    path = outputs.output_file(Path(out) / "REPORT.md")
    plot(paths, out, pool)
    rows, exps = load(paths, pool)
    ctx = Context(rows, exps, Path(out))
    ctx.verdicts = {name: verdicts.judge(exp, rows) for name, exp in exps.items()
                    if exp.checks}
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    runs = "every run of each point pooled" if pool else "the newest run of each point"
    again = command(paths, out, pool)
    head = "\n".join([
        '# Reproducing "Fluid Simulation on Mobile GPU" (Das & Jangley, 2016)', "",
        f"Generated by `fluidbench report` at {stamp} from {len(paths)} results files "
        f"({len(rows)} rows, {runs}). Every number and verdict below is computed from "
        "those CSVs by the rules in `fluidbench/bench/verdicts.py`; regenerate with "
        f"`{again}`" + (" or `make reproduce-figures`" if again == "fluidbench report"
                        else "") + "."])
    if not exps:
        head += "\n\nNo rows of a known experiment: nothing to report yet."
    parts = [head] + [text for fn in SECTIONS if (text := fn(ctx))]
    outputs.write_text(path, "\n\n".join(parts) + "\n")
    return path
