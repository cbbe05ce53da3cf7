"""The CSV schema: one tidy row per measurement (one stage of one repetition of one sweep point).

Files are ``<out>/data/<experiment>.csv``.  Rows of one sweep point are appended together and
flushed to disk as soon as the point finishes, so an interrupted sweep keeps every finished
point and ``--resume`` can skip them.  Files from several devices or shards have the same
columns and simply concatenate (:func:`read`).
"""

from __future__ import annotations

import csv
import functools
import io
import os
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from fluidbench.errors import InputError

#: Column order of every results CSV.  ``N``, ``C``, ``S`` are the sweep's sizes (N the actual
#: particle count, which a scaled scene only approximates); empty where a stage has no such size.
#: ``point`` names the sweep point (its parameters, not its measured values) for --resume.
COLUMNS = (
    "experiment", "variant", "device", "renderer", "N", "C", "S", "stage", "repeat", "ms",
    "clock", "commit", "timestamp", "profile", "scene", "query", "point",
    "triangles", "passes", "coverage",
    # the peers experiment: what each tool actually computed, and why a tool did not run
    "h", "neighbours", "area", "threads", "config", "note",
    # speed_accuracy and scene_cost: the setting's dt, its errors, the GPU memory it allocated
    "dt", "recall", "density_error", "force_error", "dt_error", "surface_error", "memory",
    # the variants beyond the report: pairs whose key changed (incremental sort), field reuse's
    # tolerance, samples recomputed, max |delta phi| and mesh distance against the full field
    "moved", "eps", "updated", "dphi", "mesh_distance",
    # validation: the dam-break front against Martin & Moyce and the shallow-water bound, the
    # settled column against rho0 g depth, its mean speed, and the measured curve ("x y;...")
    "front_error", "bound_ratio", "slope_ratio", "hydro_error", "speed", "curve",
    # validation's resting column (fastest speed, rise above its surface, per-region fits
    # "region slope error;...") and its fronts' relative errors ("a_in T error;...")
    "max_speed", "rise", "regions", "fronts",
)

#: The columns every results CSV has, whatever version wrote it.
REQUIRED = COLUMNS[:COLUMNS.index("point") + 1]

#: The timed stages in pipeline order, and the whole frame; ``grid`` (sort + index) and ``step``
#: (one whole particle update) are the peers experiment's units of work.
STAGES = ("sort", "index", "density", "force", "field", "mesh", "render", "frame", "grid", "step")


def csv_path(out: Path, experiment: str) -> Path:
    return Path(out) / "data" / f"{experiment}.csv"


@functools.cache
def commit() -> str:
    """The source commit the numbers come from (``+dirty`` with uncommitted changes outside
    ``reports/``, which a run itself rewrites)."""
    root = Path(__file__).resolve().parent.parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":(exclude)reports"],
                               cwd=root, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty.strip() else "")


def timestamp() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def append(path: Path, rows: Sequence[Mapping[str, object]]) -> None:
    """Append rows (one finished sweep point), writing the header to a new file, and flush
    them to disk so that an interruption right after loses nothing."""
    if not rows:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists() or path.stat().st_size == 0
    if not new:
        with path.open(newline="") as f:
            header = next(csv.reader(f), [])
        if tuple(header) != COLUMNS:
            raise InputError(f"{path}: its columns differ from this version's schema "
                             f"({', '.join(COLUMNS)}); write to another --out folder")
    unknown = set().union(*rows) - set(COLUMNS)
    if unknown:
        raise ValueError(f"row has columns outside the schema: {sorted(unknown)}")
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=COLUMNS, restval="")
    if new:
        writer.writeheader()
    writer.writerows(rows)
    with path.open("a+b") as f:
        _drop_torn_line(f)
        # one write of the whole point, so a killed run leaves whole points behind
        f.write(text.getvalue().encode())
        f.flush()
        os.fsync(f.fileno())


def repair(path: Path) -> None:
    """Drop the torn last line a killed run may have left, before the file is read."""
    if path.exists():
        with path.open("r+b") as f:
            _drop_torn_line(f)


def _drop_torn_line(f: io.BufferedRandom) -> None:
    """Cut a last line without its newline: the tail of a run killed mid-write."""
    size = f.seek(0, os.SEEK_END)
    if size == 0:
        return
    f.seek(size - 1)
    if f.read(1) == b"\n":
        return
    f.seek(max(0, size - (1 << 20)))
    tail = f.read()
    f.truncate(size - len(tail) + tail.rfind(b"\n") + 1)
    f.seek(0, os.SEEK_END)


def read(paths: Iterable[Path | str]) -> pd.DataFrame:
    """All rows of the given CSVs concatenated (several devices, shards or experiments)."""
    frames = []
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: no such results CSV")
        try:
            frame = pd.read_csv(path, dtype={"commit": str, "device": str, "variant": str,
                                             "point": str})
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: not a results CSV ({exc})") from exc
        missing = [c for c in REQUIRED if c not in frame.columns]
        if missing:
            raise InputError(f"{path}: not a results CSV (missing columns {', '.join(missing)})")
        # a CSV from an older version lacks later optional columns: they read as empty
        frames.append(frame.reindex(columns=[*COLUMNS, *(c for c in frame.columns
                                                         if c not in COLUMNS)]))
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.concat(frames, ignore_index=True)


def measured_points(path: Path, device: str, repeats: int,
                    stages: Sequence[str]) -> tuple[set[str], set[str]]:
    """Sweep points of ``path`` measured on ``device``: those complete (every stage at every
    repetition 0..repeats-1: what --resume skips) and the rest (a torn write, or another
    profile's repetitions: measured again)."""
    if not path.exists() or path.stat().st_size == 0:
        return set(), set()
    repair(path)
    frame = read([path])
    mine = frame[frame["device"].astype(str) == device]
    expected = {(r, s) for r in range(repeats) for s in stages}
    complete, partial = set(), set()
    for point, rows in mine.groupby(mine["point"].astype(str)):
        found = list(zip(rows["repeat"].astype(int), rows["stage"].astype(str), strict=True))
        (complete if len(found) == len(expected) and set(found) == expected
         else partial).add(point)
    return complete, partial
