"""The CSV schema: one tidy row per measurement (one stage of one repetition of one sweep point).

Files are ``<out>/data/<experiment>.csv``.  Rows are only ever appended: each run of a sweep
carries its own ``run`` id, and a rerun adds a new run beside the old ones instead of deleting
them (``--replace`` is the explicit way to drop a device's rows).  Readers take the newest run
of every point (:func:`newest_runs`) unless asked to pool runs.

Every append rewrites the file under a temporary name and renames it over the old one, under a
lock, so a full disk, a kill or two processes appending at once leave every earlier row whole.
Files from several devices, runs or shards have the same columns and concatenate
(:func:`read`), which validates every row and names the file, line and column of a bad one.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import functools
import io
import math
import os
import re
import secrets
import subprocess
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from fluidbench import outputs
from fluidbench.errors import InputError, OutputError, one_line

#: Column order of every results CSV.  ``N``, ``C``, ``S`` are the sweep's sizes (N the actual
#: particle count, which a scaled scene only approximates); empty where a stage has no such size.
#: ``point`` names the sweep point (its parameters, not its measured values) for --resume;
#: ``run`` the run of the sweep that measured the row.
COLUMNS = (
    "experiment", "variant", "device", "renderer", "N", "C", "S", "stage", "repeat", "ms",
    "clock", "commit", "timestamp", "profile", "scene", "query", "point", "run",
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
#: The stages a pipeline runs, in its order: every stage but the whole frame.
PIPELINE = tuple(s for s in STAGES if s != "frame")

#: Columns that hold counts: empty, or an integer >= 0.
INTEGERS = ("N", "C", "S", "repeat", "triangles", "passes", "threads", "memory", "moved",
            "updated")
#: Columns that hold measured numbers: empty, or a finite number.
NUMBERS = ("ms", "coverage", "h", "neighbours", "area", "dt", "recall", "density_error",
           "force_error", "dt_error", "surface_error", "eps", "dphi", "mesh_distance",
           "front_error", "bound_ratio", "slope_ratio", "hydro_error", "speed", "max_speed",
           "rise")
#: Columns a row must fill.
FILLED = ("experiment", "variant", "device", "stage", "repeat", "point")

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)"


def _records_of(fields: str) -> str:
    return f"(?:{fields})(?:;(?:{fields}))*"


#: The validation's columns that hold a table in one cell (what the report parses back): each
#: checked on reading, so a cell that was edited by hand is a line and column, not a crash
#: half-way through a report.
STRUCTURED = {
    "curve": (_records_of(f"(?:{_NUMBER}) (?:{_NUMBER})"),
              "pairs 'depth pressure' separated by ';', or empty"),
    "fronts": (_records_of(f"(?:{_NUMBER}) (?:{_NUMBER}) (?:{_NUMBER})"),
               "triples 'a T error' separated by ';', or empty"),
    "regions": (_records_of(f"[\\w-]+ (?:{_NUMBER}) (?:{_NUMBER})"),
                "triples 'region slope error' separated by ';', or empty"),
}
#: Longest text a cell may hold (a measured curve is the longest, a few KB).
MAX_TEXT = 1 << 16
#: Longest field the CSV reader takes at all, so that an over-long cell is an error naming
#: its line rather than the csv module's own.
MAX_FIELD = 1 << 24
#: The largest count a cell may hold: every integer up to it is exact in float64.
MAX_INTEGER = 1 << 53

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def safe_name(text: str) -> bool:
    """A name that is one plain file name (experiments name their CSVs)."""
    return bool(_NAME.match(text)) and len(text) <= 100 and ".." not in text


def csv_path(out: Path, experiment: str) -> Path:
    if not safe_name(experiment):
        raise InputError(f"experiment name {experiment!r} is not a plain file name "
                         "(letters, digits, '_', '-', '.')")
    return Path(out) / "data" / f"{experiment}.csv"


@functools.cache
def commit() -> str:
    """The source commit the numbers come from (``+dirty`` with uncommitted changes outside
    ``reports/``, which a run itself rewrites)."""
    root = Path(__file__).resolve().parent.parent.parent
    if not (root / "pyproject.toml").is_file():  # an installed package, not a checkout: the
        return "unknown"  # repository around it (a venv inside another checkout) is not its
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


_last_run = [""]


def new_run_id() -> str:
    """A run id that sorts by time, to the microsecond: ``20261216T141329.123456Z-3fa9c1``
    (the random tail tells apart runs started at once on two machines)."""
    while True:
        run = f"{datetime.now(UTC):%Y%m%dT%H%M%S.%fZ}-{secrets.token_hex(3)}"
        if run[:23] > _last_run[0][:23]:  # a later microsecond than this process's last id
            _last_run[0] = run
            return run


# --------------------------------------------------------------------------- writing


def clean_row(row: Mapping[str, object]) -> dict[str, object]:
    """A row as it may be written: known columns only, and no NaN or inf: a number that is
    not finite is left empty and the ``note`` says which."""
    unknown = set(row) - set(COLUMNS)
    if unknown:
        raise ValueError(f"row has columns outside the schema: {sorted(unknown)}")
    out = dict(row)
    blanked = []
    for key, value in row.items():
        if key in NUMBERS or key in INTEGERS:
            if isinstance(value, float | np.floating) and not math.isfinite(float(value)):
                out[key] = ""
                if key != "ms":  # an empty ms already says "no time"; its note says why
                    blanked.append(key)
    if blanked:
        note = str(out.get("note") or "")
        out["note"] = "; ".join(filter(None, [note, f"not finite: {', '.join(blanked)}"]))
    return out


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """An exclusive lock on the folder of ``path`` while a writer reads and replaces it, so
    appends from several processes (shards, a server taking posts) are serialised."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def _records(path: Path, data: bytes) -> tuple[list[list[str]], list[int]]:
    """The CSV records of ``data`` and the line each starts on (1-based), blank lines left out
    as pandas leaves them out; a field may hold newlines, so a record's line is counted, not
    assumed.  A torn last line is left out first (:func:`_whole_lines`)."""
    data = _whole_lines(path, data)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a results CSV ({exc})") from exc
    reader = csv.reader(io.StringIO(text))
    records, lines, start = [], [], 1
    previous = csv.field_size_limit(MAX_FIELD)
    try:
        for record in reader:
            if record:
                records.append(record)
                lines.append(start)
            start = reader.line_num + 1
    except csv.Error as exc:
        raise InputError(f"{path}: line {reader.line_num}: not a results CSV ({exc})") from exc
    finally:
        csv.field_size_limit(previous)
    return records, lines


def _existing(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows already in ``path`` (a torn last line dropped, short rows filled out
    with empty cells as readers fill them); a row with more fields than the header is an
    error naming its line, not a row to guess about."""
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder")
    if not path.exists() or path.stat().st_size == 0:
        return [], []
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise OutputError(f"cannot read {path}: {exc.strerror}") from exc
    records, lines = _records(path, data)
    if not records:
        return [], []
    header, body = records[0], records[1:]
    width = len(header)
    for row, line in zip(body, lines[1:], strict=True):
        if len(row) > width:
            raise InputError(f"{path}: line {line}: {len(row)} fields, the header has "
                             f"{width}; write to another --out folder")
    return header, [row + [""] * (width - len(row)) for row in body]


def _migrate(path: Path, header: list[str], body: list[list[str]]) -> list[list[str]]:
    """Rows of an older version's file in this version's columns (added columns empty)."""
    if tuple(header) == COLUMNS:
        return body
    missing = [c for c in REQUIRED if c not in header]
    unknown = [c for c in header if c not in COLUMNS]
    if missing or unknown:
        raise InputError(f"{path}: its columns differ from this version's schema "
                         f"({', '.join(missing or unknown)}); write to another --out folder")
    where = [header.index(c) if c in header else -1 for c in COLUMNS]
    return [[row[i] if 0 <= i < len(row) else "" for i in where] for row in body]


def _rewrite(path: Path, body: Iterable[Sequence[object]]) -> None:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows(body)
    outputs.write_text(path, text.getvalue())


def check_target(path: Path) -> None:
    """Before a sweep's first point: ``path`` can take rows (its folder is one, it is no
    folder, and a file there is a results CSV of a schema this version reads, every row of
    it one that ``--resume``, ``plot`` and ``report`` read: new rows behind a bad one would
    be measured into a file nothing reads)."""
    outputs.output_folder(path.parent, "--out")
    header, body = _existing(path)
    if header:
        _migrate(path, header, body[:0])
        read_one(path)


def append(path: Path, rows: Sequence[Mapping[str, object]],
           replace: Callable[[Mapping[str, str]], bool] | None = None) -> int:
    """Append rows (one finished sweep point, or one post) to ``path``: the old rows and the
    new ones go to a temporary file that replaces ``path``, so the file is whole at every
    moment; a file written by an older version is brought to this version's columns.

    ``replace`` marks old rows (a dict of column to cell text) that the new ones take the
    place of (``--replace``): they go in the same rewrite, so an interrupted replacing run
    loses none of the rows it has not yet measured again.  Returns how many were dropped."""
    if not rows:
        return 0
    cleaned = [clean_row(row) for row in rows]
    new = [[_cell(row.get(c, "")) for c in COLUMNS] for row in cleaned]
    with locked(path):
        header, body = _existing(path)
        old = _migrate(path, header, body) if header else []
        dropped = 0
        if replace is not None:
            kept = [row for row in old if not replace(dict(zip(COLUMNS, row, strict=True)))]
            dropped, old = len(old) - len(kept), kept
        _rewrite(path, [*old, *new])
    return dropped


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, float | np.floating):
        return repr(float(value)) if not float(value).is_integer() else str(int(value))
    return str(value)


# --------------------------------------------------------------------------- reading


def _validate(path: Path, frame: pd.DataFrame, lines: Sequence[int] | None = None
              ) -> pd.DataFrame:
    """Every cell checked, the numbers converted: a bad cell is an error naming its line
    (``lines``: the line each row starts on; row k on line k + 2 when not given)."""

    def _bad(index: int, column: str, value: str, expected: str) -> InputError:
        line = lines[index] if lines is not None else index + 2
        return InputError(f"{path}: line {line}, column {column}: {value[:40]!r} is not "
                          f"{expected}")

    out = frame.copy()
    for column in FILLED:
        empty = frame[column] == ""
        if empty.any():
            raise _bad(int(np.argmax(empty.to_numpy())), column, "", "filled in")
    for column in frame.columns:
        if column in INTEGERS or column in NUMBERS:
            # older versions wrote "nan" where a tool took no time: read as empty
            text = frame[column].where(frame[column] != "nan", "")
            value = pd.to_numeric(text.where(text != "", None), errors="coerce")
            given = (text != "").to_numpy()
            bad = given & ~np.isfinite(value.to_numpy(dtype=float, na_value=np.nan))
            if column in INTEGERS:
                v = value.to_numpy(dtype=float, na_value=np.nan)
                with np.errstate(invalid="ignore"):
                    bad |= given & ((v < 0) | (v != np.floor(v)) | (v > MAX_INTEGER))
                expected = (f"an integer 0 .. {MAX_INTEGER}"
                            + ("" if column in FILLED else ", or empty"))
            elif column == "ms":
                with np.errstate(invalid="ignore"):
                    bad |= given & ~(value.to_numpy(dtype=float, na_value=np.nan) > 0)
                expected = "a time in ms > 0, or empty"
            else:
                expected = "a finite number, or empty"
            if bad.any():
                k = int(np.argmax(bad))
                raise _bad(k, column, str(text.iloc[k]), expected)
            if column in INTEGERS and value.notna().all():
                value = value.astype(np.int64)
            out[column] = value
        else:
            text = frame[column]
            long = (text.str.len() > MAX_TEXT).to_numpy()
            if long.any():
                k = int(np.argmax(long))
                raise _bad(k, column, str(text.iloc[k]), f"at most {MAX_TEXT} characters")
            # an empty optional text is missing; any other text, "NA" and "None" included, is
            # itself (a device may be called that)
            out[column] = text.where(text != "", None)
    for column, (pattern, expected) in STRUCTURED.items():
        if column in frame.columns:
            text = frame[column]
            bad = ((text != "") & ~text.str.fullmatch(pattern)).to_numpy(dtype=bool)
            if bad.any():
                k = int(np.argmax(bad))
                raise _bad(k, column, str(text.iloc[k]), expected)
    stage = frame["stage"]
    unknown = ~stage.isin(STAGES).to_numpy()
    if unknown.any():
        k = int(np.argmax(unknown))
        raise _bad(k, "stage", str(stage.iloc[k]), f"one of {', '.join(STAGES)}")
    names = ~frame["experiment"].map(safe_name).to_numpy(dtype=bool)
    if names.any():
        k = int(np.argmax(names))
        raise _bad(k, "experiment", str(frame["experiment"].iloc[k]), "a plain name")
    return out


def _whole_lines(path: Path, data: bytes) -> bytes:
    """The file without a last line cut short (a write killed half-way, by a version that
    did not yet write whole files): a last line without its newline and with fewer fields
    than the header is left out, with a warning; a complete one is kept."""
    if not data or data.endswith(b"\n"):
        return data
    head, _, last = data.rpartition(b"\n")
    previous = csv.field_size_limit(MAX_FIELD)
    try:
        header = next(csv.reader(io.StringIO(
            data[: data.find(b"\n")].decode("utf-8-sig", errors="replace"))), [])
        fields = next(csv.reader(io.StringIO(last.decode(errors="replace"))), [])
    except csv.Error:  # a quote left open, a field past any cell's length: not a whole row
        fields, header = [], [""]
    finally:
        csv.field_size_limit(previous)
    if head and len(fields) < len(header):
        warnings.warn(f"{path}: its last line is cut short (a write that was killed); left "
                      "out", stacklevel=3)
        return head + b"\n"
    return data


def read_one(path: Path | str) -> pd.DataFrame:
    """The rows of one results CSV, every cell validated."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{one_line(str(path))}: no such results CSV")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc.strerror})") from exc
    records, lines = _records(path, data)
    if not records:
        raise InputError(f"{path}: not a results CSV (it is empty)")
    header, body = records[0], records[1:]
    for row, line in zip(body, lines[1:], strict=True):
        if len(row) > len(header):
            raise InputError(f"{path}: line {line}: not a results CSV ({len(row)} fields, "
                             f"the header has {len(header)})")
    if len(set(header)) != len(header):
        raise InputError(f"{path}: not a results CSV (a column named twice in its header)")
    frame = pd.DataFrame([row + [""] * (len(header) - len(row)) for row in body],
                         columns=header, dtype=str)
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        raise InputError(f"{path}: not a results CSV (missing columns {', '.join(missing)})")
    # a CSV from an older version lacks later optional columns: they read as empty
    frame = frame.reindex(columns=[*COLUMNS, *(c for c in frame.columns if c not in COLUMNS)],
                          fill_value="")
    return _validate(path, frame, lines[1:])


def read(paths: Iterable[Path | str]) -> pd.DataFrame:
    """All rows of the given CSVs concatenated (several devices, runs, shards or
    experiments); a file given twice, or a row present in two files, counts once."""
    frames, seen = [], set()
    for path in paths:
        if not Path(path).is_file():
            raise InputError(f"{one_line(str(path))}: no such results CSV")
        key = os.path.realpath(path)
        if key in seen:
            continue
        seen.add(key)
        frames.append(read_one(path))
    if not frames:
        return pd.DataFrame(columns=list(COLUMNS))
    rows = pd.concat(frames, ignore_index=True)
    return rows.loc[~rows.duplicated()].reset_index(drop=True)


#: The rows that make up one measurement of a sweep point.
POINT_KEYS = ["experiment", "device", "variant", "point"]


def newest_runs(rows: pd.DataFrame) -> pd.DataFrame:
    """For every experiment, device, variant and point, the rows of its newest run alone
    (run ids sort by time; rows from before runs had ids count as the oldest)."""
    if rows.empty:
        return rows
    run = rows["run"].fillna("").astype(str)
    keys = [rows[k].astype(str) for k in POINT_KEYS]
    newest = run.groupby(keys).transform("max")
    return rows.loc[run == newest].reset_index(drop=True)


def measured_points(path: Path, device: str, profile: str, repeats: int,
                    stages: Sequence[str]) -> set[str]:
    """Sweep points of ``path`` that one run of this ``profile`` measured completely on
    ``device``: every stage at every repetition 0..repeats-1, each with a time.  What
    ``--resume`` skips; any other point (torn, another profile's, diverged) is measured again."""
    if not path.exists() or path.stat().st_size == 0:
        return set()
    frame = read([path])
    mine = frame[(frame["device"].astype(str) == device)
                 & (frame["profile"].fillna("").astype(str) == profile) & frame["ms"].notna()]
    expected = {(r, s) for r in range(repeats) for s in stages}
    complete = set()
    runs = mine["run"].fillna("").astype(str)
    for (point, _), rows in mine.groupby([mine["point"].astype(str), runs]):
        found = set(zip(rows["repeat"].astype(int), rows["stage"].astype(str), strict=True))
        if found >= expected:
            complete.add(point)
    return complete
