"""The CSV schema: one tidy row per measurement (one stage of one repetition of one sweep point).

Files are ``<out>/data/<experiment>.csv``.  Rows of one sweep point are appended together and
flushed to disk as soon as the point finishes, so an interrupted sweep keeps every finished
point and ``--resume`` can skip them.  Files from several devices or shards have the same
columns and simply concatenate (:func:`read`).
"""

from __future__ import annotations

import csv
import functools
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
)

#: The timed stages in pipeline order, and the whole frame; ``grid`` (sort + index) and ``step``
#: (one whole particle update) are the peers experiment's units of work.
STAGES = ("sort", "index", "density", "force", "field", "mesh", "render", "frame", "grid", "step")


def csv_path(out: Path, experiment: str) -> Path:
    return Path(out) / "data" / f"{experiment}.csv"


@functools.cache
def commit() -> str:
    """The source commit the numbers come from (``+dirty`` with uncommitted changes)."""
    root = Path(__file__).resolve().parent.parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=root,
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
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
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, restval="")
        if new:
            writer.writeheader()
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())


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
        missing = [c for c in COLUMNS if c not in frame.columns]
        if missing:
            raise InputError(f"{path}: not a results CSV (missing columns {', '.join(missing)})")
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.concat(frames, ignore_index=True)


def finished_points(path: Path, device: str) -> set[str]:
    """Sweep points of ``path`` already measured on ``device`` (what --resume skips)."""
    if not path.exists() or path.stat().st_size == 0:
        return set()
    frame = read([path])
    return set(frame.loc[frame["device"].astype(str) == device, "point"].astype(str))
